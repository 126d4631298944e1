"""Real calibration captures: a FabScanPi calibration as its server keeps it with
`keep_calibration_raw_images` (FSCalibrationActor: `calibration_NNN.jpg`, numbered in capture
order, raw sensor orientation), calibrated here (core.calibration) and set beside the scanner's
own calibration.

The sequence (FSCalibrationActor.on_auto_calibration_trigger): the camera pass, then the scanner
pass, each a quarter turn away and a half turn back in motor steps, with the pattern lit by the
LEDs at every position; in the scanner pass, at the positions where the pattern faces the camera,
the LEDs off and one frame per laser with that laser on, after that position's pattern frame.
Nothing in a file's name says which kind it is, nor at what angle it was taken, so:

- pattern frames and laser frames are told apart by what they show: a lit frame is bright in
  every channel (white paper under white LEDs), a laser frame dark but for a red line. The
  frames' brightness (the green channel's 99th percentile) falls into two groups, split where the
  gap between them is widest; a dark frame is a laser frame only within one frame per laser after
  a pattern frame (else a pattern frame the board is turned away in);
- a laser frame's laser is the half of the (turned) image its line is in (laser 0 right, laser 1
  left: core.fabscan.SIDES, FSImageProcessor's masks), falling back to its place after the pattern
  frame;
- the angles come from the poses (core.calibration.estimate's angles_from_poses), each laser
  frame at the angle of the pattern frame before it.

The pattern (`calibration.pattern`: columns, rows, square_size and origin_distance in mm), the
camera's orientation (`camera.rotate/hflip/vflip`, raw `camera.resolution`) and the scanner's
own calibration come from its `default.config.json` (core.fabscan's conventions).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .calibration_capture import CalibrationFrame, ChessboardPattern
from .errors import InputError
from .scan_format import Turntable

FRAME_NAME = re.compile(r"^calibration_(\d+)$")


@dataclass
class FabscanCalibrationCapture:
    root: Path  # the folder of the frames
    frames: list  # CalibrationFrame, files relative to root, capture order, angles unknown (NaN)
    pattern: ChessboardPattern  # metres
    orient: tuple
    width: int  # the turned image
    height: int
    lasers: int
    turntable: Turntable  # metres
    config: dict
    config_path: Path
    own: object | None  # core.scanner_calibration.Calibration: the scanner's own, or None
    brightness: list = field(default_factory=list)  # per frame, the statistic the kinds were told by
    split: float | None = None


def find_frames(src: Path) -> list:
    """calibration_NNN.* in src or a folder below it (the server's calib_test/), by number."""
    from .scanner_calibration import IMAGE_SUFFIXES
    for d in [src, *sorted(p for p in src.iterdir() if p.is_dir())]:
        found = {}
        for p in d.iterdir():
            m = FRAME_NAME.match(p.stem)
            if p.is_file() and m and p.suffix.lower() in IMAGE_SUFFIXES:
                n = int(m.group(1))
                if n in found:
                    raise InputError(f"two frames numbered {n}: {found[n].name} and {p.name}", d)
                found[n] = p
        if found:
            return [found[n] for n in sorted(found)]
    raise InputError("no calibration frames: expected calibration_NNN.jpg (FabScanPi's keep_calibration_raw_images, "
                     "in the scans folder's calib_test/) here or one folder down", src)


def _pattern(cfg: dict, path: Path) -> ChessboardPattern:
    from .scanner_calibration import MM, positive
    pat = (cfg.get("calibration") or {}).get("pattern")
    if not isinstance(pat, dict):
        raise InputError("missing: the calibration pattern (columns, rows, square_size, origin_distance in mm)", path,
                         "calibration.pattern")
    vals = {}
    for key in ("columns", "rows", "square_size", "origin_distance"):
        if key not in pat:
            raise InputError("missing", path, f"calibration.pattern.{key}")
        vals[key] = positive(pat[key], path, f"calibration.pattern.{key}")
    for key in ("columns", "rows"):
        if vals[key] != int(vals[key]) or vals[key] < 3:
            raise InputError(f"expected a whole number of inner corners, at least 3, found {pat[key]!r}", path,
                             f"calibration.pattern.{key}")
    s = vals["square_size"] / MM
    # the white border is not in the config: a narrow one (stripe points beyond it are not used)
    return ChessboardPattern(int(vals["columns"]), int(vals["rows"]), s, vals["origin_distance"] / MM, 0.0, margin=0.5)


def _own_calibration(cal_d: dict, path: Path):
    """The scanner's own calibration (None where it holds none: a fresh config's zeros)."""
    from .scanner_calibration import Calibration, camera_matrix, distortion, numbers, plane, rotation
    try:
        k = camera_matrix(cal_d.get("camera_matrix"), path, "calibration.camera_matrix")
        planes = {i: plane(p.get("normal"), p.get("distance"), path, f"calibration.laser_planes[{i}].normal",
                           f"calibration.laser_planes[{i}].distance")
                  for i, p in enumerate(cal_d.get("laser_planes") or []) if isinstance(p, dict)}
        return Calibration(k, distortion(cal_d.get("distortion_vector", []), path, "calibration.distortion_vector"),
                           planes, rotation(cal_d.get("platform_rotation"), path, "calibration.platform_rotation"),
                           numbers(cal_d.get("platform_translation"), (3,), path, "calibration.platform_translation"))
    except InputError:
        return None


def _brightness(img8: np.ndarray) -> float:
    """The green channel's 99th percentile: lit paper in a pattern frame (the board covers a few per
    cent of the image even when turned away), the ambient in a laser frame (its red line has
    little green, and covers a fraction of a per cent)."""
    return float(np.percentile(img8[::4, ::4, 1], 99))


def _split(values: list) -> float | None:
    """The threshold between two groups of values (the widest gap, on a log scale), or None when
    they are one group (no gap over a factor of 2)."""
    v = np.sort(np.log(np.maximum(np.asarray(values, float), 1.0)))
    if len(v) < 2:
        return None
    gaps = np.diff(v)
    i = int(np.argmax(gaps))
    return float(math.exp((v[i] + v[i + 1]) / 2.0)) if gaps[i] > math.log(2.0) else None


def _laser_side(img8: np.ndarray) -> str | None:
    """'right' or 'left': the half of the image a laser frame's red line is in (None: no line)."""
    rgb = img8.astype(np.int16)
    excess = rgb[..., 0] - np.maximum(rgb[..., 1], rgb[..., 2])
    if excess.max() < 40:
        return None
    cols = np.nonzero(excess > 0.5 * excess.max())[1]
    return "right" if np.median(cols) >= img8.shape[1] / 2.0 else "left"


def read_fabscan_calibration(src, config=None) -> FabscanCalibrationCapture:
    """A FabScanPi calibration capture: its frames told apart and ordered, the pattern, the
    camera's orientation and the scanner's own calibration from its config."""
    import imageio.v3 as iio
    from .fabscan import SIDES, find_config
    from .images import orient_image
    from .scanner_calibration import MM, flag, load_json, orientation, positive
    src = Path(src)
    if not src.is_dir():
        raise InputError("calibration capture folder not found", src)
    cfg_path = Path(config) if config else find_config(src)
    cfg = load_json(cfg_path)
    files = find_frames(src)
    root = files[0].parent
    pattern = _pattern(cfg, cfg_path)
    cam_d = cfg.get("camera") or {}
    res = cam_d.get("resolution") or {}
    raw = tuple(int(positive(res.get(k), cfg_path, f"camera.resolution.{k}")) for k in ("width", "height"))
    ops = tuple(op for op, key in (("transpose", "rotate"), ("hflip", "hflip"), ("vflip", "vflip"))
                if flag(cam_d.get(key, "False"), cfg_path, f"camera.{key}"))
    orient = orientation(files[0], raw, ops, raw_first=True)
    width, height = (raw[1], raw[0]) if "transpose" in ops else raw
    lasers = (cfg.get("laser") or {}).get("numbers", 1)
    if isinstance(lasers, bool) or lasers not in (1, 2):
        raise InputError(f"expected 1 or 2, found {lasers!r}", cfg_path, "laser.numbers")
    tt_d = cfg.get("turntable") or {}
    turntable = Turntable(radius=positive(tt_d.get("radius", 70), cfg_path, "turntable.radius") / MM,
                          height=positive(tt_d.get("height", 155), cfg_path, "turntable.height") / MM)
    images = [orient_image(iio.imread(p)[..., :3], orient) for p in files]
    stats = [_brightness(im) for im in images]
    split = _split(stats)
    frames, since_pattern = [], 0
    for i, (p, im, b) in enumerate(zip(files, images, stats)):
        rel = str(p.relative_to(root))
        # a laser frame follows a pattern frame, one per laser: a dark frame elsewhere is a pattern
        # frame the board hardly shows in (turned away)
        if split is None or b > split or i == 0 or since_pattern >= lasers:
            frames.append(CalibrationFrame(i, rel, math.nan))
            since_pattern = 0
            continue
        side = _laser_side(im) if lasers == 2 else "right"
        lid = SIDES.index(side) if side is not None else min(since_pattern, lasers - 1)
        frames.append(CalibrationFrame(i, rel, math.nan, laser_id=lid))
        since_pattern += 1
    if not any(f.laser_id is None for f in frames):
        raise InputError("every frame is dark: no pattern frame lit by the LEDs among them", root)
    return FabscanCalibrationCapture(root, frames, pattern, orient, int(width), int(height), int(lasers), turntable,
                                     cfg, cfg_path, _own_calibration(cfg.get("calibration") or {}, cfg_path),
                                     stats, split)


def _angle(a: np.ndarray, b: np.ndarray, unsigned: bool = False) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, abs(c) if unsigned else max(-1.0, c))))


def compare(own, mine) -> dict:
    """Each parameter of two FabScanPi calibrations (core.scanner_calibration.Calibration, mm,
    OpenCV pixels) and the difference: the intrinsics, the lens, each laser plane (the angle
    between the normals, the distance), the platform (its axis, R's third column, and its
    centre, t)."""
    k0, k1 = own.camera_matrix, mine.camera_matrix
    out = {"camera": {name: {"scanner": float(k0[i, j]), "calibrated": float(k1[i, j]),
                             "difference": float(k1[i, j] - k0[i, j])}
                      for name, (i, j) in (("fx", (0, 0)), ("fy", (1, 1)), ("cx", (0, 2)), ("cy", (1, 2)))},
           "distortion": {"scanner": [float(x) for x in own.distortion],
                          "calibrated": [float(x) for x in mine.distortion]}}
    for name in ("fx", "fy"):
        c = out["camera"][name]
        c["difference_pct"] = 100.0 * c["difference"] / c["scanner"] if c["scanner"] else None
    out["laser_planes"] = [{"laser": i, "normal_deg": _angle(own.planes[i][0], mine.planes[i][0], unsigned=True),
                            "distance_scanner_mm": float(own.planes[i][1]), "distance_mm": float(mine.planes[i][1]),
                            "distance_difference_mm": float(mine.planes[i][1] - own.planes[i][1])}
                           for i in sorted(set(own.planes) & set(mine.planes))]
    out["platform"] = {"axis_deg": _angle(own.rotation[:, 2], mine.rotation[:, 2]),
                       "translation_scanner_mm": own.translation.tolist(),
                       "translation_mm": mine.translation.tolist(),
                       "translation_difference_mm": float(np.linalg.norm(mine.translation - own.translation))}
    return out


def calibrate_fabscan(src, out_dir, config=None, corners: str = "subpix", lens: str = "k1k2", progress=None):
    """Calibrate from a FabScanPi calibration capture into out_dir: calibration.json (with the
    frames as told apart, and the comparison with the scanner's own calibration where the config
    holds one), calibration.html, settings.json, and default.config.json: the scanner's config
    with this calibration as its `calibration` block. Returns (calibration.json's data, the
    CalibrationResult, the capture)."""
    from .calibration import estimate
    from .calibration_output import fabscan_config, scanner_calibration, write_calibration
    from .fabscan import SIDES
    from .scan_format import write_json_atomic
    cap = read_fabscan_calibration(src, config)
    lids = sorted({f.laser_id for f in cap.frames if f.laser_id is not None}) or list(range(cap.lasers))
    result = estimate(cap.root, cap.frames, cap.pattern, cap.width, cap.height, lids, cap.turntable, "srgb",
                      units="m", corners=corners, lens=lens, progress=progress, orient=cap.orient,
                      angles_from_poses=True)
    lit = [f for f in cap.frames if f.laser_id is None]
    source = {"scanner": "fabscanpi", "capture": str(cap.root.resolve()), "config": str(cap.config_path.resolve()),
              "frames": {"pattern": len(lit), "laser": len(cap.frames) - len(lit),
                         "pattern_found": len(result.views), "brightness_split": cap.split},
              "corners": corners, "lens": lens}
    data = write_calibration(out_dir, result, cap.pattern, result.frames, cap.width, cap.height, "srgb", "m",
                             source=source, frames_root=cap.root)
    if cap.own is not None:
        mine, _ = scanner_calibration(result.camera, result.lasers, result.turntable, SIDES, "m")
        data["comparison"] = compare(cap.own, mine)
        write_json_atomic(Path(out_dir) / "calibration.json", data)
    config_out = dict(cap.config)
    config_out["calibration"] = {**(cap.config.get("calibration") or {}),
                                 **fabscan_config(result, cap.pattern)["calibration"]}
    write_json_atomic(Path(out_dir) / "default.config.json", config_out)
    return data, result, cap
