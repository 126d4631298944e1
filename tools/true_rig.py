"""A calibrated scan's frames told their true rig: `python tools/true_rig.py SRC DST [--laser-tilt DEG]`.

SRC is the output of `scan --calibration` or `scan --calibrate` (scan_NN/scan.json holding the
calibrated rig, truth.calibration the rendered one). DST gets, for each pose, a scan.json with the
rendered rig put back (or, with --laser-tilt, the rendered rig with each laser plane tilted by DEG
as the preset key capture.calib_laser_tilt_deg tilts it: a wrong plane) and its frames linked to
SRC's; truth.ply is copied. Then `turntable-scanner reconstruct DST` reconstructs the same frames
with that rig (docs/calibration.md's true-rig rows)."""

from __future__ import annotations

import argparse
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from turntable_scanner.core.scan_format import FRAME_DIR, find_scans, load_scan, save_scan  # noqa: E402
from turntable_scanner.core.sensor_effects import calibration_record, perturb_calibration  # noqa: E402


def true_rig(scan):
    """(camera, lasers, turntable) of truth.calibration, the rig the frames were rendered with."""
    t = scan.truth["calibration"]
    c = t["camera"]
    camera = replace(scan.camera, fx=c["fx"], fy=c["fy"], cx=c["cx"], cy=c["cy"],
                     cam_to_table=np.asarray(c["cam_to_table"], float), distortion=(0.0,) * 5)
    by_id = {la["id"]: la for la in t["lasers"]}
    lasers = [replace(la, point=np.asarray(by_id[la.id]["point"], float), normal=np.asarray(by_id[la.id]["normal"], float))
              for la in scan.lasers]
    turntable = replace(scan.turntable, center=np.asarray(t["turntable"]["center"], float),
                        axis=np.asarray(t["turntable"]["axis"], float))
    return camera, lasers, turntable


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path)
    ap.add_argument("dst", type=Path)
    ap.add_argument("--laser-tilt", type=float, default=0.0, metavar="DEG")
    args = ap.parse_args(argv)
    dirs = find_scans(args.src)
    args.dst.mkdir(parents=True, exist_ok=True)
    for d in dirs:
        scan = load_scan(d)
        camera, lasers, turntable = true_rig(scan)
        error = {"calib_laser_tilt_deg": args.laser_tilt} if args.laser_tilt else {}
        wrong = perturb_calibration(camera, lasers, turntable, error, scan.units)
        out = args.dst / Path(d).name
        truth = {**scan.truth, "calibration": calibration_record(camera, lasers, turntable, error)}
        save_scan(replace(scan, camera=wrong[0], lasers=list(wrong[1]), turntable=wrong[2], truth=truth, root=out), out)
        link = out / FRAME_DIR
        if not link.exists():
            link.symlink_to((Path(d) / FRAME_DIR).resolve(), target_is_directory=True)
    if (args.src / "truth.ply").exists():
        shutil.copy(args.src / "truth.ply", args.dst / "truth.ply")
    print(f"{len(dirs)} pose(s) in {args.dst}: reconstruct with `turntable-scanner reconstruct {args.dst}`")
    return 0


if __name__ == "__main__":
    sys.exit(main())
