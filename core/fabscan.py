"""FabScanPi captures -> scan.json, and scans -> FabScanPi captures (mariolukas/FabScanPi-Server).

A FabScanPi capture, as the server writes it (FSImage.save_image, FSImageWorker, FSScanProcessor):
- the config, `/etc/fabscanpi/default.config.json` on the Pi: `calibration` (camera_matrix,
  distortion_vector, laser_planes [{normal, distance, deviation}], platform_rotation,
  platform_translation; mm), `laser.numbers`, `camera.resolution` (raw sensor frame),
  `camera.rotate/hflip/vflip` (strings "True"/"False"), `turntable.steps/radius/height` (mm);
- the settings (`default.settings.json`, a copy beside each scan as `<scan>.fab`): `resolution`,
  motor steps per picture, so a turn has N = turntable.steps // resolution pictures;
- with `keep_raw_images`, raw frames `<scans>/<scan>/raw_laser_<l>/<scan>_<NNN>.jpg`, NNN = 0..N
  (N + 1 files: the last, at 360 degrees, repeats the first), one folder per laser.

Raw frames are turned before use (FSImageProcessor.decode_image): `rotate` transposes
(cv2.transpose), then `hflip` mirrors left-right, `vflip` top-bottom; the calibration is for the
turned image (1640x1232 raw -> 1232x1640). Laser 0's stripe is in the right half of the turned
image, laser 1's in the left (FSImageProcessor.mask_image). The import leaves the frames untouched:
scan.json `image.orient` turns each one as it is loaded. The angle of picture j is
360 j / N, and FabScanPi rotates platform points by Rz(+angle) into the object frame, so in
scan.json (turntable turns the object by +angle) picture j is at angle -360 j / N, i.e. step
(N - j) mod N of an even turn.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

from .errors import InputError
from .images import read_frame, unorient_image
from .scan_format import Scan, write_json_atomic
from .scanner_calibration import (MM, Calibration, camera_matrix, distortion, even_turn, flag, from_scan, load_json,
                                  laser_order, numbered_images, orientation, plane, positive, rotation, numbers,
                                  to_scan_geometry, turntable_scan_frames, write_8bit, write_imported)

CONFIG = "default.config.json"
SETTINGS = "default.settings.json"
SIDES = ("right", "left")  # laser index -> half of the turned image its stripe is in
LASER_DIR = re.compile(r"^(raw_)?laser_(\d+|raw)$")


def find_config(src: Path) -> Path:
    candidates = [src / CONFIG] if (src / CONFIG).exists() else sorted(src.glob("*.config.json"))
    if len(candidates) != 1:
        raise InputError(f"expected the scanner's config ({CONFIG}; on the Pi it is /etc/fabscanpi/{CONFIG}) in "
                         f"this folder, found {len(candidates)} *.config.json; copy it here or pass --config", src)
    return candidates[0]


def find_settings(src: Path) -> Path | None:
    found = sorted(src.glob("*.fab")) + sorted(src.glob("*/*.fab")) + sorted(src.glob(SETTINGS))
    return found[0] if found else None


def laser_folders(src: Path) -> dict:
    """laser index -> folder of frames: `raw_laser_<l>` or `laser_<l>` (`raw_laser_raw`: laser 0),
    in src or one folder down (the scan's own folder)."""
    out = {}
    for d in sorted([src, *[p for p in src.iterdir() if p.is_dir()]]):
        for p in sorted(d.iterdir()) if d.is_dir() else ():
            m = LASER_DIR.match(p.name)
            if p.is_dir() and m:
                out.setdefault(0 if m.group(2) == "raw" else int(m.group(2)), p)
    return out


def read_capture(src, scan_dir, config=None) -> Scan:
    """A FabScanPi capture folder (frames + config) as a Scan for scan_dir (its frames referenced
    where they are, relative to scan_dir)."""
    src = Path(src)
    if not src.is_dir():
        raise InputError("capture folder not found", src)
    cfg_path = Path(config) if config else find_config(src)
    data = load_json(cfg_path)

    def get(obj, key, where, default=...):
        name = f"{where}.{key}" if where else key
        if not isinstance(obj, dict):
            raise InputError(f"expected an object, found {obj!r}", cfg_path, where)
        if key not in obj:
            if default is not ...:
                return default
            raise InputError("missing", cfg_path, name)
        return obj[key]

    cal_d = get(data, "calibration", "")
    laser_d = get(data, "laser", "")
    count = get(laser_d, "numbers", "laser")
    if isinstance(count, bool) or not isinstance(count, int) or count not in (1, 2):
        raise InputError(f"expected 1 or 2, found {count!r}", cfg_path, "laser.numbers")
    planes_d = get(cal_d, "laser_planes", "calibration")
    if not isinstance(planes_d, list) or len(planes_d) < count:
        raise InputError(f"expected {count} planes (laser.numbers), found "
                         f"{len(planes_d) if isinstance(planes_d, list) else planes_d!r}", cfg_path, "calibration.laser_planes")
    folders = laser_folders(src)  # a scan made with some of the lasers: their planes only
    planes = {}
    for i in [i for i in range(count) if i in folders]:
        where = f"calibration.laser_planes[{i}]"
        planes[i] = plane(get(planes_d[i], "normal", where), get(planes_d[i], "distance", where), cfg_path,
                          f"{where}.normal", f"{where}.distance")
    cal = Calibration(
        camera_matrix(get(cal_d, "camera_matrix", "calibration"), cfg_path, "calibration.camera_matrix"),
        distortion(get(cal_d, "distortion_vector", "calibration", []), cfg_path, "calibration.distortion_vector"),
        planes,
        rotation(get(cal_d, "platform_rotation", "calibration"), cfg_path, "calibration.platform_rotation"),
        numbers(get(cal_d, "platform_translation", "calibration"), (3,), cfg_path, "calibration.platform_translation"))

    cam_d = get(data, "camera", "")
    res = get(cam_d, "resolution", "camera")
    raw = tuple(int(positive(get(res, k, "camera.resolution"), cfg_path, f"camera.resolution.{k}"))
                for k in ("width", "height"))
    ops = tuple(op for op, key in (("transpose", "rotate"), ("hflip", "hflip"), ("vflip", "vflip"))
                if flag(get(cam_d, key, "camera", "False"), cfg_path, f"camera.{key}"))
    tt_d = get(data, "turntable", "")
    radius = positive(get(tt_d, "radius", "turntable"), cfg_path, "turntable.radius")
    height = get(tt_d, "height", "turntable", None)
    height = None if height is None else positive(height, cfg_path, "turntable.height")

    unknown = sorted(i for i in folders if i >= count)
    if unknown:
        raise InputError(f"frames of laser(s) {unknown} ({', '.join(folders[i].name for i in unknown)}), but "
                         f"laser.numbers = {count} in {cfg_path.name}: expected raw_laser_0"
                         f"{'' if count == 1 else ' and/or raw_laser_1'}", src)
    if not folders:
        raise InputError(f"no frames: expected folders raw_laser_<l> (or laser_<l>), l < laser.numbers = {count} "
                         f"in {cfg_path.name}, holding <scan>_<NNN>.jpg (a scan made with one laser has one folder)",
                         src)
    files = {i: numbered_images(folders[i]) for i in sorted(folders)}
    n, n_source = _pictures_per_turn(src, data, files, cfg_path)
    for i, f in files.items():
        extra = sorted(j for j in f if j > n)
        if extra:
            raise InputError(f"frame numbers {extra[:5]} exceed the {n} pictures of a turn ({n_source})", folders[i])

    first = next(iter(files.values()))
    first = first[min(first)]
    orient = orientation(first, raw, ops, raw_first=True)
    width, height_px = (raw[1], raw[0]) if "transpose" in ops else raw
    camera, lasers, turntable = to_scan_geometry(cal, width, height_px, radius, height)
    scan_dir = Path(scan_dir)
    frames, _ = turntable_scan_frames({i: [(p, -360.0 * j / n) for j, p in sorted(f.items())]
                                       for i, f in files.items()}, [], scan_dir)
    return Scan(camera=camera, lasers=lasers, turntable=turntable, frames=frames, laser_off=[],
                encoding="srgb", units="m", render={}, truth=None, root=scan_dir, orient=orient,
                source={"object": src.name, "scanner": "fabscanpi", "capture": str(src.resolve()), "lasers": sorted(files),
                        "laser_passes": "separate",  # the server scans laser by laser, each a turn of its own
                        "config": str(cfg_path.resolve()), "pictures_per_turn": n, "pictures_per_turn_from": n_source,
                        "orient_from": "camera.rotate/hflip/vflip" if orient else "frames already turned",
                        "turntable_height_from": "turntable.height" if height is not None else
                        "top image row at the axis (the config has no turntable.height)"})


def _pictures_per_turn(src, data, files, cfg_path) -> tuple[int, str]:
    settings = find_settings(src)
    steps = data.get("turntable", {}).get("steps")
    if settings is not None and isinstance(steps, int) and steps > 0:
        res = load_json(settings).get("resolution")
        if isinstance(res, (int, float)) and not isinstance(res, bool) and res > 0:
            return int(steps // res), f"turntable.steps {steps} // resolution {res} in {settings.name}"
    n = max(next(iter(files.values())))
    return n, f"the last frame number, {n} (frames 0..N, N + 1 files for a full turn)"


def import_capture(src, out_dir, config=None, pose: int = 0) -> Scan:
    """Write out_dir/scan_NN/scan.json (NN = `pose`: one capture of several) for a FabScanPi capture;
    return the Scan."""
    return write_imported(read_capture(src, Path(out_dir) / f"scan_{pose:02d}", config), out_dir)


def calibration_block(cal: Calibration, deviations: dict | None = None) -> dict:
    """default.config.json's `calibration` block of a calibration (`deviations`: laser index ->
    the plane fit's deviation, mm, as FabScanPi reports it)."""
    deviations = deviations or {}
    return {
        "weight_matrix": [], "dist_camera_matrix": [],
        "camera_matrix": cal.camera_matrix.tolist(), "distortion_vector": cal.distortion.tolist(),
        "laser_planes": [{"deviation": float(deviations.get(i, 0)), "distance": float(cal.planes[i][1]),
                          "normal": cal.planes[i][0].tolist()} for i in sorted(cal.planes)],
        "platform_translation": cal.translation.tolist(), "platform_rotation": cal.rotation.tolist(),
    }


def export_capture(scan: Scan, out_dir, scan_id: str = "scan", quality: int = 95) -> Path:
    """Write a scan as a FabScanPi capture: out_dir/default.config.json, default.settings.json and
    out_dir/<scan_id>/raw_laser_<l>/<scan_id>_<NNN>.jpg raw frames (camera rotate + hflip, as the
    Pi camera is mounted). Laser-off frames have no FabScanPi counterpart and are not written."""
    out_dir = Path(out_dir)
    n, by_laser = even_turn(scan)
    order = laser_order(scan, SIDES)
    cal = from_scan(scan, order)
    ops = ("transpose", "hflip")
    cam = scan.camera
    mm = {"m": MM, "cm": 10.0, "mm": 1.0}[scan.units]
    resolution = max(1, 6400 // n)
    config = {
        "folders": {"www": "/usr/share/fabscanpi/", "scans": "/home/pi/scans/"},
        "laser": {"interleaved": "False", "numbers": len(scan.lasers), "color": "R (RGB)"},
        "scanner_type": "laserscanner",
        "calibration": calibration_block(cal),
        "turntable": {"steps": n * resolution, "radius": math.ceil(scan.turntable.radius * mm),
                      "height": math.ceil(scan.turntable.height * mm)},
        "camera": {"resolution": {"width": cam.height, "height": cam.width}, "rotate": "True", "hflip": "True",
                   "vflip": "False", "type": "PICAM"},
        "keep_raw_images": "True",
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / CONFIG, config)
    write_json_atomic(out_dir / SETTINGS, {"resolution": resolution, "threshold": 30, "color": "False"})
    for lid, frames in by_laser.items():
        folder = out_dir / scan_id / f"raw_laser_{order[lid]}"
        for j in range(n + 1):
            f = frames[(n - j) % n]
            rgb = read_frame(scan.frame_path(f), cam.width, cam.height, scan.encoding, scan.orient)
            write_8bit(folder / f"{scan_id}_{j:03d}.jpg", unorient_image(rgb, ops), quality)
    return out_dir
