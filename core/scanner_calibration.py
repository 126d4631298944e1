"""What FabScanPi (core.fabscan) and Horus/Ciclop (core.horus) share: their laser-triangulation
calibration, converted to and from scan.json geometry, and their frame folders.

FabScanPi's scanner code is derived from Horus's, and both store the same calibration:

- camera frame: OpenCV's (x right, y down, z forward), millimetres; intrinsics `camera_matrix`
  [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with pixel centres on integer coordinates, and OpenCV's
  distortion (k1, k2, p1, p2, k3), both for the image after the camera's rotate/flip;
- laser plane i: camera-frame points Xc with dot(normal, Xc) == distance (Horus
  point_cloud_generation.compute_camera_point_cloud: Xc = d / dot(n, x) * x);
- platform: Xc = R Xp + t with R the platform rotation and t the platform translation in mm
  (compute_platform_point_cloud: Xp = R^T Xc - R^T t). Horus platform_extrinsics builds R from the
  pattern circle: origin at the turntable centre on its surface, z up the axis (x towards the
  camera, y to its right);
- the turntable angle: Horus rotates platform points by Rz(-theta) into the object frame, FabScanPi
  by Rz(+angle) (it passes -angle to the same code), so their angles run opposite ways (core.horus,
  core.fabscan convert them).

scan.json's turntable frame is that platform frame, in metres; scan.json pixel centres sit at
(c + 0.5, r + 0.5), so cx = camera_matrix[0][2] + 0.5 and cy = camera_matrix[1][2] + 0.5.
"""

from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .scan_format import Camera, Frame, Laser, Scan, Turntable, save_scan
from .triangulate import project

MM = 1000.0  # millimetres per metre: the scanners' unit -> scan.json's
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".tif", ".tiff")


@dataclass
class Calibration:
    """A scanner's calibration in its own terms: camera frame, millimetres, OpenCV pixels."""

    camera_matrix: np.ndarray  # 3x3
    distortion: np.ndarray  # k1 k2 p1 p2 k3
    planes: dict  # laser index -> (unit normal, distance mm), camera frame
    rotation: np.ndarray  # platform rotation R (Xc = R Xp + t)
    translation: np.ndarray  # platform translation t, mm


# ---------------------------------------------------------------- reading and checking fields

def load_json(path) -> dict:
    path = Path(path)
    if not path.exists():
        raise InputError("file not found", path)
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid JSON ({exc})", path) from None
    if not isinstance(data, dict):
        raise InputError(f"expected a JSON object, found {type(data).__name__}", path)
    return data


def numbers(value, shape, path, field) -> np.ndarray:
    if isinstance(value, (list, tuple)) and len(value) == 0:
        raise InputError("is empty: the scanner is not calibrated; run its calibration first", path, field)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"expected numbers, found {value!r}", path, field) from None
    if arr.shape != tuple(shape):
        raise InputError(f"expected shape {tuple(shape)}, found {arr.shape}", path, field)
    if not np.all(np.isfinite(arr)):
        raise InputError("contains NaN or infinite values", path, field)
    return arr


def camera_matrix(value, path, field) -> np.ndarray:
    k = numbers(value, (3, 3), path, field)
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise InputError(f"focal lengths must be positive pixels, found fx={k[0, 0]}, fy={k[1, 1]}", path, field)
    if not np.allclose(k[2], [0, 0, 1]) or abs(k[1, 0]) > 1e-9:
        raise InputError(f"expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], found {k.tolist()}", path, field)
    if abs(k[0, 1]) > 1e-6 * k[0, 0]:
        raise InputError(f"skew {k[0, 1]} is not supported (scan.json has fx, fy, cx, cy)", path, field)
    return k


def distortion(value, path, field) -> np.ndarray:
    d = np.asarray(value if value is not None else [], dtype=object).ravel()
    if d.size not in (0, 4, 5):
        raise InputError(f"expected 5 numbers (k1 k2 p1 p2 k3), found {d.size}", path, field)
    if d.size == 0:
        return np.zeros(5)
    d = numbers(list(d), (d.size,), path, field)
    return np.pad(d, (0, 5 - d.size))


def rotation(value, path, field) -> np.ndarray:
    """A proper 3x3 rotation; the nearest one (SVD) when the stored one is off by rounding."""
    r = numbers(value, (3, 3), path, field)
    u, _, vt = np.linalg.svd(r)
    nearest = u @ vt
    if np.linalg.det(nearest) < 0 or np.abs(r - nearest).max() > 1e-2:
        raise InputError(f"is not a rotation (orthonormal, det +1): {r.tolist()}", path, field)
    return nearest


def plane(normal, dist, path, normal_field, distance_field) -> tuple[np.ndarray, float]:
    n = numbers(normal, (3,), path, normal_field)
    if not isinstance(dist, (int, float)) or isinstance(dist, bool) or not math.isfinite(dist):
        raise InputError(f"expected a number (mm), found {dist!r}", path, distance_field)
    length = float(np.linalg.norm(n))
    if length < 1e-9:
        raise InputError("normal is zero: this laser is not calibrated; run the laser calibration", path, normal_field)
    if abs(dist) < 1e-9:
        raise InputError("distance is 0: this laser is not calibrated (or its plane passes through the camera)",
                         path, distance_field)
    return n / length, float(dist) / length


def flag(value, path, field) -> bool:
    """A boolean as JSON true/false or FabScanPi's strings "True"/"False"."""
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in ("true", "false"):
        return value.strip().lower() == "true"
    raise InputError(f"expected true or false (or \"True\"/\"False\"), found {value!r}", path, field)


def positive(value, path, field) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise InputError(f"expected a positive number (mm), found {value!r}", path, field)
    return float(value)


# ---------------------------------------------------------------- calibration <-> scan.json geometry

def to_scan_geometry(cal: Calibration, width: int, height: int, radius_mm: float,
                     height_mm: float | None) -> tuple[Camera, list, Turntable]:
    """scan.json camera, lasers (id = the scanner's laser index) and turntable, in metres."""
    rt = cal.rotation.T
    m = np.eye(4)
    m[:3, :3] = rt
    m[:3, 3] = -rt @ cal.translation / MM
    k = cal.camera_matrix
    camera = Camera(int(width), int(height), float(k[0, 0]), float(k[1, 1]), float(k[0, 2]) + 0.5,
                    float(k[1, 2]) + 0.5, tuple(float(x) for x in cal.distortion), m)
    lasers = [Laser(i, rt @ (d * n - cal.translation) / MM, rt @ n) for i, (n, d) in sorted(cal.planes.items())]
    if height_mm is None:
        height_mm = visible_height(camera) * MM
    return camera, lasers, Turntable(radius=radius_mm / MM, height=height_mm / MM)


def from_scan(scan: Scan, order: dict) -> Calibration:
    """The scanner calibration of a scan (metres -> mm); `order` maps scan laser ids to the
    scanner's laser indices."""
    mm = {"m": MM, "cm": 10.0, "mm": 1.0}[scan.units]
    cam = scan.camera
    r = cam.rotation.T  # Xc = R Xp + t
    t = -r @ cam.center * mm
    planes = {}
    for laser in scan.lasers:
        n = r @ laser.normal
        d = float(n @ (r @ (laser.point * mm) + t))
        if d < 0:
            n, d = -n, -d
        planes[order[laser.id]] = (n, d)
    k = np.array([[cam.fx, 0.0, cam.cx - 0.5], [0.0, cam.fy, cam.cy - 0.5], [0.0, 0.0, 1.0]])
    return Calibration(k, np.asarray(cam.distortion, float), planes, r, t)


def visible_height(camera: Camera) -> float:
    """Height above the turntable at which the top image row's centre ray passes the axis: the top
    of what the camera sees there (a bound for scanners whose config gives no height)."""
    from .triangulate import pixel_rays
    d = pixel_rays(np.array([camera.cx]), np.array([0.5]), camera)[0]
    o = camera.center
    # closest point of the ray o + s d to the axis (0, 0, z): minimise |(o + s d)_xy|
    dxy = d[:2] @ d[:2]
    s = -(o[:2] @ d[:2]) / dxy if dxy > 1e-12 else 0.0
    z = float(o[2] + s * d[2])
    if not z > 0:
        raise InputError("the camera does not see above the turntable along its axis; give the turntable height")
    return z


def image_side(scan: Scan, laser: Laser) -> str:
    """'left' or 'right': the half of the image where the laser's stripe on the object appears (the
    sheet's front half, between the axis and the camera)."""
    tt = scan.turntable
    h = np.cross(laser.normal, tt.axis)
    h = h / max(np.linalg.norm(h), 1e-12)
    if h @ (scan.camera.center - tt.center) < 0:
        h = -h
    p = tt.center + tt.axis * tt.height * 0.5 + h * tt.radius * 0.5
    u = project(p[None], scan.camera)[0, 0]
    return "left" if u < scan.camera.cx else "right"


def laser_order(scan: Scan, sides: tuple) -> dict:
    """scan laser id -> scanner laser index, by image side (`sides[i]` is index i's side)."""
    if len(scan.lasers) > len(sides):
        raise InputError(f"{len(scan.lasers)} lasers; the format holds at most {len(sides)}", scan.root, "lasers")
    by_side = {}
    for laser in scan.lasers:
        side = image_side(scan, laser)
        if side in by_side:
            raise InputError(f"lasers {by_side[side]} and {laser.id} both light the {side} half of the image; "
                             "the format has one laser per side", scan.root, "lasers")
        by_side[side] = laser.id
    return {lid: sides.index(side) for side, lid in by_side.items()}


# ---------------------------------------------------------------- frames

def image_size(path) -> tuple[int, int]:
    """(width, height) of an image file from its header."""
    from PIL import Image
    try:
        with Image.open(path) as im:
            return im.size
    except Exception as exc:  # PIL raises several types for unreadable files
        raise InputError(f"cannot read the image ({type(exc).__name__}: {exc})", path) from None


def orientation(frame: Path, raw: tuple, ops: tuple, raw_first: bool = True) -> tuple:
    """The image.orient operations for a scanner's frames: `ops` when the frame has the raw sensor
    size `raw` (w, h), none when it already has the turned size. With a square result (no
    rotation) both sizes agree: `raw_first` says which the scanner stores."""
    size = image_size(frame)
    turned = (raw[1], raw[0]) if "transpose" in ops else tuple(raw)
    if size == tuple(raw) and (raw_first or size != turned):
        return tuple(ops)
    if size == turned:
        return ()
    raise InputError(f"image is {size[0]}x{size[1]}; the calibration is for raw frames of {raw[0]}x{raw[1]} "
                     f"(or {turned[0]}x{turned[1]} after the camera's rotate/flip)", frame)


def numbered_images(folder: Path) -> dict:
    """step number -> file, for image files whose name ends in a number (`scan_012.jpg`, `0012.png`)."""
    out = {}
    for p in sorted(folder.iterdir()):
        m = re.search(r"(\d+)$", p.stem)
        if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and m:
            i = int(m.group(1))
            if i in out:
                raise InputError(f"two frames with number {i}: {out[i].name} and {p.name}", folder)
            out[i] = p
    if len(out) < 3:
        raise InputError(f"expected numbered frames (at least 3 of {', '.join(IMAGE_SUFFIXES)}), found {len(out)}", folder)
    return out


def turntable_scan_frames(per_laser: dict, off: list, root: Path) -> tuple[list, list]:
    """scan.json frames from {laser id: [(file, angle)]} and laser-off [(file, angle)]: angles
    taken modulo 360, a frame repeating an earlier angle (the 360-degree frame) dropped, frames
    sorted by angle, laser by laser (laser k's step i gets index k * steps + i)."""
    def steps(items):
        seen, out = set(), []
        for path, angle in items:
            a = round(float(angle) % 360.0, 9) % 360.0
            if a not in seen:
                seen.add(a)
                out.append((a, path))
        return sorted(out)

    frames, angle_sets = [], {}
    for k, (lid, items) in enumerate(sorted(per_laser.items())):
        s = steps(items)
        angle_sets[lid] = [a for a, _ in s]
        n = len(s)
        frames += [Frame(k * n + i, rel(p, root), a, lid) for i, (a, p) in enumerate(s)]
    ref = next(iter(angle_sets.values()))
    for lid, angles in angle_sets.items():
        if len(angles) != len(ref) or not np.allclose(angles, ref, atol=1e-6):
            raise InputError(f"laser {lid} has frames at other turntable steps than laser {next(iter(angle_sets))}",
                             root.parent)
    laser_off = [Frame(i, rel(p, root), a, None) for i, (a, p) in enumerate(steps(off))]
    return frames, laser_off


def rel(path: Path, root: Path) -> str:
    """A frame's file as scan.json stores it: relative to the scan directory where possible."""
    try:
        return Path(os.path.relpath(Path(path).resolve(), Path(root).resolve())).as_posix()
    except ValueError:  # another drive (Windows)
        return Path(path).resolve().as_posix()


def import_captures(sources, scanner: str, out_dir, config=None) -> list:
    """Captures of one object (each a pose: the object moved between them, or each laser scanned in
    its own pass) as out_dir/scan_00/, scan_01/, ... in the order given; `scanner` 'fabscan' or
    'horus'; `config` one config for all of them (else each capture's own). Refuses an out_dir
    holding more scan_NN/ than this import writes (an earlier import's extra pose would be merged)."""
    import importlib
    from .scan_format import SCAN_JSON
    reader = importlib.import_module(f".{scanner}", __package__)
    sources = [Path(s) for s in sources]
    seen = {}
    for s in sources:
        key = s.resolve()
        if key in seen:
            raise InputError(f"is given twice (as {seen[key]} and {s}); expected each capture once", s)
        seen[key] = s
    out_dir = Path(out_dir)
    stale = sorted(p.parent.name for p in out_dir.glob(f"scan_*/{SCAN_JSON}")
                   if not re.fullmatch(r"scan_\d+", p.parent.name) or int(p.parent.name[5:]) >= len(sources))
    if stale:
        raise InputError(f"already holds {', '.join(stale)} from an earlier run, which would be merged with these "
                         f"{len(sources)} capture(s); expected an empty directory or one with at most "
                         f"{len(sources)} scan_NN/", out_dir, "--out")
    return [reader.import_capture(s, out_dir, config, pose=k) for k, s in enumerate(sources)]


def write_imported(scan: Scan, out_dir) -> Scan:
    """scan.json for an imported capture in out_dir/scan_00/ (the frames stay where they are)."""
    save_scan(scan, scan.root)
    return scan


def write_8bit(path: Path, rgb_linear: np.ndarray, quality: int = 95) -> None:
    """A frame as an 8-bit sRGB PNG or JPEG (JPEG: 4:4:4 chroma, so the red stripe keeps its width)."""
    import imageio.v3 as iio
    from .images import linear_to_srgb
    img = np.round(linear_to_srgb(rgb_linear) * 255).astype(np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() in (".jpg", ".jpeg"):
        iio.imwrite(path, img, quality=quality, subsampling=0)
    else:
        iio.imwrite(path, img, compress_level=1)


def even_turn(scan: Scan) -> tuple[int, dict]:
    """Steps per turn and {laser id: frames by step} of a scan of one even full turn (what both
    formats record); InputError otherwise."""
    by_laser = {l.id: sorted((f for f in scan.frames if f.laser_id == l.id), key=lambda f: f.angle_deg)
                for l in scan.lasers}
    n = len(next(iter(by_laser.values())))
    for lid, frames in by_laser.items():
        want = 360.0 * np.arange(n) / n
        if len(frames) != n or not np.allclose([f.angle_deg for f in frames], want, atol=1e-6):
            raise InputError(f"laser {lid}: the formats record one even full turn (angles 360 i / N, the same for "
                             "every laser); this scan's frames are not", Path(scan.root or ".") / "scan.json", "frames")
    return n, by_laser
