"""Measure the two-laser self-calibration (docs/real-scanners.md: Two-laser self-calibration).

A two-laser analytic scan of an object (`blob`: the tests' smooth asymmetric blob,
core.self_calibration.blob; `steps`: an asymmetric block of boxes; or a mesh file scaled to
--height metres) is reconstructed three times: as rendered; with laser 1's plane in
scan.json tilted by --tilt degrees and shifted by --shift-mm (self-calibration on); the same with
it off. Prints a markdown table: each laser's plane against the rendered one after reconstruction,
the median gap between the two lasers' surfaces, accuracy, and the time of the `lasers` stage.

    PYTHONPATH=... python tools/self_calibration_table.py --out /tmp/selfcal [--object blob|steps|FILE[@+Y]]
        [--frames 60] [--resolution 30] [--tilt 0.5] [--shift-mm 1.0]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np


def load(spec: str, height: float):
    from turntable_scanner.core.mesh_io import TriMesh, read_mesh
    from turntable_scanner.core.self_calibration import blob
    if spec == "steps":
        from turntable_scanner.core.procedural import stepped_blocks
        return stepped_blocks()
    if spec == "blob":
        return blob()
    path, _, up = spec.partition("@")
    m = read_mesh(path)
    v = m.vertices
    if up in ("+Y", "Y"):
        v = v[:, [0, 2, 1]] * [1, -1, 1]
    v = v - v.min(axis=0)
    return TriMesh(v * height / np.ptp(v[:, 2]), m.faces)


def main(argv=None) -> int:
    from turntable_scanner.core import self_calibration as sc
    from turntable_scanner.core.pipeline import reconstruct
    from turntable_scanner.core.presets import load_preset, with_overrides
    from turntable_scanner.core.raycast_render import RaycastSettings
    from turntable_scanner.core.scan_format import Laser, load_scan
    from turntable_scanner.core.simulate import simulate_scan
    p = argparse.ArgumentParser()
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--object", default="blob")
    p.add_argument("--height", type=float, default=0.1, help="height in metres a mesh file is scaled to")
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--resolution", type=int, default=30)
    p.add_argument("--tilt", type=float, default=0.5)
    p.add_argument("--shift-mm", type=float, default=1.0)
    p.add_argument("--preset", default="quick")
    a = p.parse_args(argv)
    preset = with_overrides(load_preset(a.preset), **{"capture.frames": a.frames, "capture.resolution_percent": a.resolution,
                                                      "rig.lasers": 2})
    good = a.out / "good"
    if not (good / "scan_00" / "scan.json").exists():
        simulate_scan(load(a.object, a.height), good, preset, RaycastSettings(noise=2 / 255),
                      object_name=Path(a.object).stem, progress_stream=sys.stderr)
    scan = load_scan(good / "scan_00")
    tt = scan.turntable
    from turntable_scanner.core.mesh_io import read_mesh
    ref = tt.center + tt.axis * 0.5 * float(np.ptp(read_mesh(good / "truth.ply").vertices[:, 2]))
    bad = a.out / "bad"
    shutil.rmtree(bad, ignore_errors=True)
    (bad / "scan_00").mkdir(parents=True)
    (bad / "scan_00" / "frames").symlink_to((good / "scan_00" / "frames").resolve())
    shutil.copy(good / "truth.ply", bad / "truth.ply")
    data = json.loads((good / "scan_00" / "scan.json").read_text())
    wrong = sc.perturbed_plane(scan.laser(1), a.tilt, a.shift_mm / 1000.0, ref)
    entry = next(e for e in data["lasers"] if e["id"] == 1)
    entry["point"], entry["normal"] = wrong.point.tolist(), wrong.normal.tolist()
    (bad / "scan_00" / "scan.json").write_text(json.dumps(data))
    rows = []
    for name, src, on in (("as rendered", good, True), (f"laser 1 off by {a.tilt:g} deg, {a.shift_mm:g} mm", bad, True),
                          (f"the same, --no-self-calibration", bad, False)):
        pre = with_overrides(preset, **{"reconstruct.self_calibration": on})
        r = reconstruct(src, pre, out_dir=a.out / f"res_{len(rows)}")
        used = load_scan(src / "scan_00").lasers
        s = (r.get("self_calibration") or [{}])[0]
        if s.get("applied"):
            used = [Laser(q["laser"], np.array(q["after"]["point"]), np.array(q["after"]["normal"])) for q in s["planes"]]
        errs = []
        for la in sorted(used, key=lambda x: x.id):
            tilt, shift = sc.plane_change(scan.laser(la.id), la, ref)
            errs.append(f"{tilt:.3f} / {1000 * abs(shift):.3f}")
        acc = r["accuracy"]
        rows.append([name, s.get("applied"), *errs, f"{r['laser_consistency']['gap_median_mm']:.3f}",
                     f"{acc['forward_pct']:.2f}", f"{acc['backward_pct']:.2f}", f"{acc['forward']['mean_pct_L']:.4f}",
                     f"{acc['fscore_0_5pct']:.2f}", f"{r['timings_s'].get('lasers', 0):.2f}"])
        print(f"{name}: {s.get('reason')}; warning: {s.get('warning')}", file=sys.stderr)
    head = ["scan.json", "self-calibration applied", "laser 0 plane error deg / mm", "laser 1 plane error deg / mm",
            "median gap between the lasers mm", "forward %", "backward %", "mean forward % of L", "F-score 0.5 % of L",
            "lasers stage s"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    for row in rows:
        print("| " + " | ".join(str(c) for c in row) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
