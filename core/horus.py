"""Horus/Ciclop captures -> scan.json, and scans -> Horus captures (bqlabs/horus, Ciclop scanner).

Horus keeps its calibration in its settings file (`~/.horus/settings.json`; on Windows beside
the program), which "Save calibration" also writes on its own: JSON
`{"calibration_settings": {"camera_matrix": {"value": ...}, ...}, ...}` (util/profile.py):
- `camera_matrix` (3x3 px), `distortion_vector` (k1 k2 p1 p2 k3), for the image after the camera's
  `camera_rotate/hflip/vflip` (driver/camera.py: cv2.transpose, flip 1, flip 0), raw size
  `camera_width` x `camera_height` (1280x960 turned to 960x1280 by default);
- `distance_left`/`normal_left`, `distance_right`/`normal_right`: laser planes 0 (left) and 1
  (right) in the camera frame, mm;
- `rotation_matrix`, `translation_vector` (mm): the platform (Xc = R Xp + t);
- `profile_settings.motor_step_scanning` (degrees per step), `use_laser`, `use_roi`,
  `roi_diameter`/`roi_height`; `machine_settings.machine_diameter`/`machine_height` (mm).

Horus turns the platform by theta = step x motor_step per picture and rotates platform points by
Rz(-theta) into the object frame (point_cloud_generation.py): scan.json's angle is theta itself.

Horus does not save its captures (ciclop_scan.py keeps texture, laser-off and one image per laser
per step in memory), so a capture folder for this importer is: the settings (or calibration) JSON,
and numbered frames `laser_left/`, `laser_right/` (or `laser_0/`, `laser_1/`), optionally
`no_laser/` (lasers off, laser exposure: subtracted before detection) and `texture/` (not used),
`<NNNN>.png` (or .jpg), NNNN the motor step from 0, as Horus's camera delivers them (turned).
"""

from __future__ import annotations

import math
from pathlib import Path

from .errors import InputError
from .images import read_frame
from .scan_format import Scan, write_json_atomic
from .scanner_calibration import (MM, Calibration, camera_matrix, distortion, even_turn, flag, from_scan, load_json,
                                  laser_order, numbered_images, numbers, orientation, plane, positive, rotation,
                                  to_scan_geometry, turntable_scan_frames, write_8bit, write_imported)

SIDES = ("left", "right")  # laser index -> half of the image its stripe is in
LASER_DIRS = {0: ("laser_left", "laser_0"), 1: ("laser_right", "laser_1")}
OFF_DIRS = ("no_laser", "laser_off")
CAL = "calibration_settings"
# Horus's own defaults (util/profile.py) for the keys a calibration-only file leaves out
DEFAULTS = {"camera_width": 1280, "camera_height": 960, "camera_rotate": True, "camera_hflip": True,
            "camera_vflip": False, "machine_diameter": 200, "machine_height": 200, "use_roi": False}


def find_settings(src: Path) -> Path:
    for name in ("settings.json", "calibration.json"):
        if (src / name).exists():
            return src / name
    found = [p for p in sorted(src.glob("*.json")) if CAL in load_json(p)]
    if len(found) != 1:
        raise InputError(f"expected Horus's settings.json (~/.horus/settings.json) or a saved calibration "
                         f"(a JSON file with '{CAL}') in this folder, found {len(found)}; copy it here or pass --config", src)
    return found[0]


def read_capture(src, scan_dir, config=None) -> Scan:
    """A Horus capture folder (numbered frames + settings JSON) as a Scan for scan_dir."""
    src = Path(src)
    if not src.is_dir():
        raise InputError("capture folder not found", src)
    path = Path(config) if config else find_settings(src)
    data = load_json(path)

    def value(section, key, default=...):
        sec = data.get(section)
        if not isinstance(sec, dict) or key not in sec:
            if default is not ...:
                return default
            raise InputError("missing", path, f"{section}.{key}")
        entry = sec[key]
        if not isinstance(entry, dict) or "value" not in entry:
            raise InputError(f"expected {{\"value\": ...}} (Horus's setting format), found {entry!r}", path, f"{section}.{key}")
        return entry["value"]

    folders = {i: next((src / d for d in names if (src / d).is_dir()), None) for i, names in LASER_DIRS.items()}
    folders = {i: d for i, d in folders.items() if d is not None}
    if not folders:
        raise InputError("no laser frames: expected folders laser_left/ and/or laser_right/ (or laser_0/, laser_1/) "
                         "of numbered images", src)
    planes = {}
    for i, side in ((0, "left"), (1, "right")):
        if i in folders:
            planes[i] = plane(value(CAL, f"normal_{side}"), value(CAL, f"distance_{side}"), path,
                              f"{CAL}.normal_{side}.value", f"{CAL}.distance_{side}.value")
    cal = Calibration(
        camera_matrix(value(CAL, "camera_matrix"), path, f"{CAL}.camera_matrix.value"),
        distortion(value(CAL, "distortion_vector", []), path, f"{CAL}.distortion_vector.value"),
        planes,
        rotation(value(CAL, "rotation_matrix"), path, f"{CAL}.rotation_matrix.value"),
        numbers(value(CAL, "translation_vector"), (3,), path, f"{CAL}.translation_vector.value"))
    raw = tuple(int(positive(value(CAL, k, DEFAULTS[k]), path, f"{CAL}.{k}.value")) for k in ("camera_width", "camera_height"))
    ops = tuple(op for op, key in (("transpose", "camera_rotate"), ("hflip", "camera_hflip"), ("vflip", "camera_vflip"))
                if flag(value(CAL, key, DEFAULTS[key]), path, f"{CAL}.{key}.value"))
    if flag(value("profile_settings", "use_roi", DEFAULTS["use_roi"]), path, "profile_settings.use_roi.value"):
        diameter = positive(value("profile_settings", "roi_diameter"), path, "profile_settings.roi_diameter.value")
        height = positive(value("profile_settings", "roi_height"), path, "profile_settings.roi_height.value")
    else:
        diameter = positive(value("machine_settings", "machine_diameter", DEFAULTS["machine_diameter"]), path,
                            "machine_settings.machine_diameter.value")
        height = positive(value("machine_settings", "machine_height", DEFAULTS["machine_height"]), path,
                          "machine_settings.machine_height.value")

    files = {i: numbered_images(d) for i, d in folders.items()}
    off_dir = next((src / d for d in OFF_DIRS if (src / d).is_dir()), None)
    off = numbered_images(off_dir) if off_dir else {}
    count = len(next(iter(files.values())))
    step = value("profile_settings", "motor_step_scanning", None)
    if step is None:
        step, step_from = 360.0 / count, f"360 / {count} frames (no profile_settings.motor_step_scanning)"
    else:
        if isinstance(step, bool) or not isinstance(step, (int, float)) or step == 0 or not math.isfinite(step):
            raise InputError(f"expected a non-zero number of degrees, found {step!r}", path,
                             "profile_settings.motor_step_scanning.value")
        step_from = "profile_settings.motor_step_scanning"
    first = next(iter(files.values()))
    orient = orientation(first[min(first)], raw, ops, raw_first=False)
    width, height_px = (raw[1], raw[0]) if "transpose" in ops else raw
    camera, lasers, turntable = to_scan_geometry(cal, width, height_px, diameter / 2.0, height)
    scan_dir = Path(scan_dir)
    frames, laser_off = turntable_scan_frames({i: [(p, j * step) for j, p in sorted(f.items())] for i, f in files.items()},
                                              [(p, j * step) for j, p in sorted(off.items())], scan_dir)
    return Scan(camera=camera, lasers=lasers, turntable=turntable, frames=frames, laser_off=laser_off,
                encoding="srgb", units="m", render={}, truth=None, root=scan_dir, orient=orient,
                source={"object": src.name, "scanner": "horus", "capture": str(src.resolve()), "lasers": sorted(files),
                        "config": str(path.resolve()), "motor_step_deg": float(step), "motor_step_from": step_from,
                        "orient_from": f"{CAL}.camera_rotate/hflip/vflip" if orient else "frames already turned"})


def import_capture(src, out_dir, config=None, pose: int = 0) -> Scan:
    """Write out_dir/scan_NN/scan.json (NN = `pose`: one capture of several) for a Horus capture;
    return the Scan."""
    return write_imported(read_capture(src, Path(out_dir) / f"scan_{pose:02d}", config), out_dir)


def calibration_settings(cal: Calibration, raw_width: int, raw_height: int, rotate_hflip_vflip=(False, False, False)) -> dict:
    """settings.json's `calibration_settings` of a calibration, for raw frames of raw_width x
    raw_height turned by the camera's rotate, hflip and vflip."""
    rotate, hflip, vflip = rotate_hflip_vflip
    cs = {"camera_matrix": cal.camera_matrix.tolist(), "distortion_vector": cal.distortion.tolist(),
          "use_distortion": True, "rotation_matrix": cal.rotation.tolist(),
          "translation_vector": cal.translation.tolist(), "camera_width": int(raw_width),
          "camera_height": int(raw_height), "camera_rotate": bool(rotate), "camera_hflip": bool(hflip),
          "camera_vflip": bool(vflip)}
    for i, side in enumerate(SIDES):
        n_, d = cal.planes.get(i, ([0.0, 0.0, 0.0], 0.0))
        cs[f"normal_{side}"], cs[f"distance_{side}"] = list(map(float, n_)), float(d)
    return {k: {"value": v} for k, v in cs.items()}


def export_capture(scan: Scan, out_dir) -> Path:
    """Write a scan as a Horus capture: out_dir/settings.json (calibration, motor step, machine
    size) and 8-bit sRGB PNG frames laser_left/, laser_right/, no_laser/ (laser-off frames), turned
    as Horus's camera delivers them (rotate + hflip of a raw frame of height x width)."""
    out_dir = Path(out_dir)
    n, by_laser = even_turn(scan)
    order = laser_order(scan, SIDES)
    cal = from_scan(scan, order)
    cam = scan.camera
    mm = {"m": MM, "cm": 10.0, "mm": 1.0}[scan.units]
    used = sorted(order.values())
    settings = {
        "settings_version": 1,
        CAL: calibration_settings(cal, cam.height, cam.width, (True, True, False)),
        "profile_settings": {"motor_step_scanning": {"value": 360.0 / n},
                             "use_laser": {"value": "Both" if len(used) == 2 else SIDES[used[0]].capitalize()},
                             "use_roi": {"value": False}},
        "machine_settings": {"machine_shape": {"value": "Circular"},
                             "machine_diameter": {"value": math.ceil(2 * scan.turntable.radius * mm)},
                             "machine_height": {"value": math.ceil(scan.turntable.height * mm)}},
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / "settings.json", settings)
    jobs = [(LASER_DIRS[order[lid]][0], frames) for lid, frames in by_laser.items()]
    if scan.laser_off:
        jobs.append((OFF_DIRS[0], sorted(scan.laser_off, key=lambda f: f.angle_deg)))
    for folder, frames in jobs:
        for i, f in enumerate(frames):
            rgb = read_frame(scan.frame_path(f), cam.width, cam.height, scan.encoding, scan.orient)
            write_8bit(out_dir / folder / f"{i:04d}.png", rgb)
    return out_dir
