"""Rig and pipeline presets: JSON files in `presets/`, validated here.

A preset has three sections: `capture` (what the renderer does), `rig` (scanner geometry, sized
to the object), `reconstruct` (detector, filters, mesher). Every key is checked against SCHEMA:
unknown keys (typos) and out-of-range values are errors that name the file and the field.
"""

from __future__ import annotations

import json
from pathlib import Path

from .errors import InputError

PRESET_DIR = Path(__file__).resolve().parent.parent / "presets"

# section -> key -> (type, minimum, maximum) or (type, choices)
SCHEMA = {
    "capture": {
        "frames": (int, 1, 100000),
        "resolution_x": (int, 16, 16384),
        "resolution_y": (int, 16, 16384),
        "resolution_percent": (int, 1, 100),
        "engine": (str, ("eevee", "cycles", "raycast")),
        "samples": (int, 1, 4096),
        "laser_off": (bool,),
        "shadow_pool_mb": (int, 16, 1024),  # Eevee's shadow atlas (16, 32, ... 1024 MB; default 16)
        "frame_compression": (str, ("deflate", "none")),
        "poses": (int, 1, 3, ("auto",)),  # scan in 1-3 poses, or "auto" (docs/multipose.md)
        # a realistic camera (core.sensor_effects; every one off by default): docs/realistic.md
        "frame_format": (str, ("tiff16", "png8", "jpeg")),  # 16-bit linear TIFF, 8-bit sRGB PNG or JPEG
        "jpeg_quality": (int, 1, 100),
        "jpeg_subsampling": (str, ("4:4:4", "4:2:2", "4:2:0")),
        "blur_px": (float, 0.0, 20.0),  # defocus: Gaussian sigma, px
        "sensor_full_well_e": (float, 0.0, 1e7),  # electrons at full scale (shot noise); 0: none
        "sensor_read_noise_e": (float, 0.0, 1e5),  # read noise std, electrons
        "sensor_gain": (float, 0.1, 64.0),  # analogue gain
        "speckle_contrast": (float, 0.0, 1.0),  # std / mean of the laser's speckle
        "speckle_grain_px": (float, 0.3, 20.0),  # speckle grain size (sigma), px
        "line_width_jitter_px": (float, 0.0, 20.0),  # extra sigma across the stripe, varying along it, px
        "effects_seed": (int, 0, 2 ** 31 - 1),
        # the analytic renderer's rays per pixel along each axis, averaged as a camera pixel integrates
        # light (1: one ray through the pixel centre; a stripe narrower than a pixel then aliases)
        "raycast_supersample": (int, 1, 8),
        "texture": (str, ("none", "mesh", "checker")),  # the object's albedo: grey, the mesh file's own colours, a 3-D checker
        "texture_period_pct": (float, 0.5, 100.0),  # checker squares, % of the object's longest axis
        "texture_contrast": (float, 0.0, 1.0),  # checker: dark squares' albedo is (1 - this) of the light ones'
        # calibration error: frames rendered with the true rig, scan.json given a wrong one
        "calib_focal_pct": (float, -20.0, 20.0),
        "calib_cx_px": (float, -500.0, 500.0),
        "calib_cy_px": (float, -500.0, 500.0),
        "calib_laser_tilt_deg": (float, -10.0, 10.0),
        "calib_laser_shift_mm": (float, -100.0, 100.0),
        "calib_axis_tilt_deg": (float, -10.0, 10.0),
    },
    "rig": {
        "focal_mm": (float, 1.0, 1000.0),
        "sensor_mm": (float, 1.0, 100.0),
        "laser_angle_deg": (float, 5.0, 80.0),
        "camera_elevation_deg": (float, -30.0, 80.0),
        "margin": (float, 1.0, 5.0),
        "stripe_width_px": (float, 0.5, 50.0),
        "laser_profile_blend": (float, 0.0, 1.0),  # Eevee/Cycles: 0 a hard-edged sheet, 1 smooth across it
        "laser_irradiance": (float, 0.01, 1000.0),
        "ambient": (float, 0.0, 10.0),
        "albedo": (float, 0.01, 1.0),
        "turntable_margin": (float, 1.0, 5.0),
        "laser_color": (list, 3, 0.0, 1.0),  # linear RGB of the laser (the detector weighs channels by it)
        "lasers": (int, 1, 2),  # 2: a second laser on the other side of the camera (raycast engine)
    },
    "reconstruct": {
        "detector": (str, ("subpixel", "report2020")),
        "threshold": (float, 0.0, 255.0),
        "window": (int, 1, 99),
        "min_width": (int, 1, 1000),
        "max_width": (int, 1, 1000),
        "two_sided": (bool,),  # subpixel: reject runs whose peak is an end pixel (a stripe cut by an edge)
        "pixel_skip": (int, 1, 64),
        "image_skip": (int, 1, 64),
        "floor_margin_pct": (float, 0.0, 20.0),
        "outlier_k": (int, 0, 200),
        "outlier_std": (float, 0.1, 100.0),
        "outlier_relative": (bool,),  # density filter relative to each point's spacing along its stripe
        "fill_stripes": (bool,),  # poisson: points along the stripe between samples far apart join its input
        "fill_between": (bool,),  # poisson: points between consecutive frames' stripes where their tangent planes agree; the trim follows them
        "fill_clean_only": (bool,),  # fill_stripes only between samples not from stripe runs cut by an edge
        "cut_flank_drop": (float, 0.0, 1.0),  # multi-pose: drop cut runs rising from under this fraction of their peak
        "cut_at_edge": (bool,),  # a stripe run cut by an edge is located at its last lit pixel, not its centroid
        "cut_cover_pct_L": (float, 0.0, 100.0),  # multi-pose: drop cut-run points with a clean point this near (% L)
        "cluster_min_fraction": (float, 0.0, 0.5),
        "cluster_min_frames": (int, 0, 100000),  # a smaller cluster seen in this many frames is kept (0: off)
        "normal_k": (int, 3, 200),
        "normal_radius": (float, 0.1, 20.0),
        "mesher": (str, ("poisson", "delaunay", "alpha", "ball_pivoting", "grid")),
        "alpha": (float, 0.1, 100.0),
        "grid_max_edge": (float, 0.5, 100.0),
        "statistical_k": (int, 0, 200),
        "statistical_std": (float, 0.1, 100.0),
        "poisson_depth": (int, 4, 12),
        "poisson_trim": (float, 0.5, 50.0),
        "delaunay_alpha": (float, 0.0, 1e9),
        "self_calibration": (bool,),  # two lasers: correct their planes from the gap between their surfaces (default true)
        "registration": (str, ("nominal", "global", "report2020")),  # multi-pose: from the recorded nominal poses, or no prior (report2020: the report's Open3D recipe)
    },
}


def available() -> list[str]:
    return sorted(p.stem for p in PRESET_DIR.glob("*.json"))


def load_preset(name_or_path) -> dict:
    """A preset by name (a file in presets/) or by path, validated; returns its three sections."""
    p = Path(str(name_or_path))
    path = p if p.suffix == ".json" else PRESET_DIR / f"{name_or_path}.json"
    if not path.exists():
        raise InputError(f"no such preset; expected one of {available()} or a path to a .json file", path)
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"not valid JSON (line {exc.lineno}: {exc.msg})", path) from None
    return validate_preset(data, path)


def validate_preset(data: dict, path="<preset>") -> dict:
    if not isinstance(data, dict):
        raise InputError("expected a JSON object", path)
    out = {"name": data.get("name", Path(str(path)).stem), "description": data.get("description", "")}
    extra = set(data) - set(SCHEMA) - {"name", "description"}
    if extra:
        raise InputError(f"unknown section(s) {sorted(extra)}; expected {sorted(SCHEMA)}", path)
    for section, keys in SCHEMA.items():
        given = data.get(section, {})
        if not isinstance(given, dict):
            raise InputError("expected an object", path, section)
        unknown = set(given) - set(keys)
        if unknown:
            raise InputError(f"unknown key(s) {sorted(unknown)}; expected some of {sorted(keys)}", path, section)
        out[section] = {k: _check(v, keys[k], path, f"{section}.{k}") for k, v in given.items()}
    return out


def _check(value, rule, path, name):
    kind = rule[0]
    if kind is bool:
        if not isinstance(value, bool):
            raise InputError(f"expected true or false, found {value!r}", path, name)
        return value
    if kind is list:  # a fixed-length list of numbers in a range (a colour)
        n, lo, hi = rule[1:]
        if (not isinstance(value, (list, tuple)) or len(value) != n
                or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and lo <= x <= hi for x in value)):
            raise InputError(f"expected a list of {n} numbers from {lo} to {hi}, found {value!r}", path, name)
        return [float(x) for x in value]
    if len(rule) == 4 and value in rule[3]:  # a number, or one of a few words (poses: 1-3 or "auto")
        return value
    if kind is str:
        if value not in rule[1]:
            raise InputError(f"expected one of {list(rule[1])}, found {value!r}", path, name)
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (kind is int and not float(value).is_integer()):
        words = f" or one of {list(rule[3])}" if len(rule) == 4 else ""
        raise InputError(f"expected {'an integer' if kind is int else 'a number'}{words}, found {value!r}", path, name)
    lo, hi = rule[1], rule[2]
    if not lo <= value <= hi:
        raise InputError(f"expected {lo} to {hi}, found {value!r}", path, name)
    return kind(value)


def with_overrides(preset: dict, **overrides) -> dict:
    """Copy of preset with `section.key` values replaced (None values are ignored), re-validated."""
    data = {s: dict(preset.get(s, {})) for s in SCHEMA}
    for dotted, value in overrides.items():
        if value is None:
            continue
        section, key = dotted.split(".", 1)
        data[section][key] = value
    merged = validate_preset({**data, "name": preset.get("name"), "description": preset.get("description", "")})
    return merged
