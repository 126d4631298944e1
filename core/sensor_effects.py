"""What a real camera does to a laser frame, applied to a renderer's clean linear frame: one
implementation for the analytic renderer (core.simulate) and Eevee (addon.capture) alike.

Physical order (`apply_effects`):
1. scene light: laser speckle (a multiplicative grain on the laser light) and a line width that
   varies along the stripe. Both act on the laser's light only, estimated from the frame as the
   pixel's excess in the laser colour's channels over the other channels (`split_laser`: exact on
   grey and white objects under grey ambient light; on a coloured object the ambient light's own
   excess in those channels is treated as laser light too). Ambient light is the renderer's
   (preset `rig.ambient`: Eevee's world colour, the analytic renderer's ambient term).
2. optics: defocus blur, a Gaussian of `blur_px` sigma.
3. sensor: the light collected as electrons (`sensor_full_well_e` at full scale) with Poisson shot
   noise (its Gaussian limit above 30 electrons), Gaussian read noise (`sensor_read_noise_e`), analogue gain (`sensor_gain`), clipping.
4. encoding (`write_encoded_frame`): 16-bit linear TIFF (default), 8-bit sRGB PNG, or 8-bit sRGB
   JPEG of a quality and chroma subsampling.

Every random draw is seeded by (`effects_seed`, frame index, laser on/off), so a frame is the same
bytes whichever process renders it (chunks, resume). The line width's variation belongs to the
laser (the same along the line in every frame of that laser). With every effect off the frame is
untouched and written as before (`active` is False).

Calibration error (`perturb_calibration`): the frames are rendered with the true rig and scan.json
records a wrong one (camera intrinsics, laser planes, turntable axis, each by a chosen amount); the
true geometry goes to scan.json `truth.calibration`.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .scan_format import MM_PER_UNIT

FRAME_FORMATS = {"tiff16": ".tif", "png8": ".png", "jpeg": ".jpg"}
JPEG_SUBSAMPLING = {"4:4:4": 0, "4:2:2": 1, "4:2:0": 2}  # Pillow's codes
WIDTH_CORRELATION_FRAC = 0.05  # the line width varies over about 5 % of the image height


@dataclass(frozen=True)
class SensorEffects:
    """The image effects of a preset's capture section (every one off by default)."""

    speckle_contrast: float = 0.0  # std / mean of the speckle factor on the laser light (1: fully developed)
    speckle_grain_px: float = 1.0  # speckle grain size: Gaussian sigma (px) of the field's correlation
    line_width_jitter_px: float = 0.0  # extra Gaussian sigma (px) across the stripe, 0 to this along it
    blur_px: float = 0.0  # defocus: Gaussian sigma in px
    full_well_e: float = 0.0  # electrons at full scale (gain 1); 0: no shot noise
    read_noise_e: float = 0.0  # read noise std in electrons (needs full_well_e)
    gain: float = 1.0  # analogue gain: output = gain * electrons / full well
    frame_format: str = "tiff16"
    jpeg_quality: int = 95
    jpeg_subsampling: str = "4:4:4"
    seed: int = 0

    @property
    def active(self) -> bool:
        """Whether the frames differ from the renderer's (any effect, or an 8-bit format)."""
        return self.image_effects or self.frame_format != "tiff16"

    @property
    def image_effects(self) -> bool:
        return bool(self.speckle_contrast > 0 or self.line_width_jitter_px > 0 or self.blur_px > 0
                    or self.full_well_e > 0 or self.read_noise_e > 0 or self.gain != 1.0)

    @property
    def suffix(self) -> str:
        return FRAME_FORMATS[self.frame_format]

    @property
    def encoding(self) -> str:
        """scan.json image.encoding of the frames written."""
        return "linear" if self.frame_format == "tiff16" else "srgb"

    def record(self) -> dict:
        """What scan.json render.effects records (only effects that are on)."""
        d = asdict(self)
        out = {k: v for k, v in d.items() if v != getattr(SensorEffects, k)}
        if self.frame_format != "jpeg":
            out.pop("jpeg_quality", None)
            out.pop("jpeg_subsampling", None)
        return out


# preset key (capture section) -> SensorEffects field
PRESET_KEYS = {
    "speckle_contrast": "speckle_contrast", "speckle_grain_px": "speckle_grain_px",
    "line_width_jitter_px": "line_width_jitter_px", "blur_px": "blur_px",
    "sensor_full_well_e": "full_well_e", "sensor_read_noise_e": "read_noise_e", "sensor_gain": "gain",
    "frame_format": "frame_format", "jpeg_quality": "jpeg_quality", "jpeg_subsampling": "jpeg_subsampling",
    "effects_seed": "seed",
}


def effects_from_preset(preset: dict) -> SensorEffects:
    """The SensorEffects of a (validated) preset; read noise without a full well is an error."""
    cap = preset.get("capture", {})
    fx = SensorEffects(**{field: cap[key] for key, field in PRESET_KEYS.items() if key in cap})
    if fx.read_noise_e > 0 and fx.full_well_e <= 0:
        raise InputError("read noise is in electrons: set capture.sensor_full_well_e (electrons at full scale, "
                         f"e.g. 7225) too, found {fx.full_well_e!r}", preset.get("name"), "capture.sensor_read_noise_e")
    return fx


def frame_rng(fx: SensorEffects, frame_index: int, laser_on: bool, stream: int = 0) -> np.random.Generator:
    return np.random.default_rng([int(fx.seed), int(frame_index), int(laser_on), stream])


# ---------------------------------------------------------------- effects

def split_laser(img: np.ndarray, laser_color) -> tuple[np.ndarray, np.ndarray]:
    """(laser strength per pixel (H, W), laser colour (3,)): the excess of the laser colour's
    channels (those at least half its largest) over the mean of the others, so that
    img - strength[..., None] * colour is the frame without the laser. A laser with every channel
    lit (white) cannot be told from ambient light: the whole frame counts as laser light."""
    c = np.asarray(laser_color, np.float32)
    c = c / max(float(c.max()), 1e-6)
    on = c >= 0.5
    if on.all():
        s = img.mean(axis=2)
        return s, np.ones(3, np.float32)
    strength = (img[..., on] / c[on]).mean(axis=2) - img[..., ~on].mean(axis=2)
    strength = np.maximum(strength, 0.0)
    return strength.astype(np.float32), c


def speckle_field(shape, contrast: float, grain_px: float, rng: np.random.Generator) -> np.ndarray:
    """A multiplicative speckle factor (mean 1, std `contrast`): fully developed speckle (|complex
    Gaussian field|^2, exponential intensities, grains of `grain_px` sigma), mixed with 1."""
    from scipy.ndimage import gaussian_filter
    re = gaussian_filter(rng.standard_normal(shape, dtype=np.float32), grain_px, mode="wrap")
    im = gaussian_filter(rng.standard_normal(shape, dtype=np.float32), grain_px, mode="wrap")
    inten = re * re + im * im
    inten /= max(float(inten.mean()), 1e-12)
    return ((1.0 - contrast) + contrast * inten).astype(np.float32)


def width_profile(height: int, jitter_px: float, rng: np.random.Generator) -> np.ndarray:
    """Extra blur sigma (px) per image row, smooth along the line, from 0 to `jitter_px`."""
    from scipy.ndimage import gaussian_filter1d
    corr = max(2.0, WIDTH_CORRELATION_FRAC * height)
    pad = int(4 * corr)
    w = gaussian_filter1d(rng.standard_normal(height + 2 * pad), corr)[pad:pad + height]
    lo, hi = w.min(), w.max()
    return (jitter_px * (w - lo) / max(hi - lo, 1e-12)).astype(np.float32)


def widen_rows(strength: np.ndarray, sigma_rows: np.ndarray, levels: int = 6) -> np.ndarray:
    """Each row blurred across (along u) by its own Gaussian sigma: rows interpolate between a few
    blur levels (the stripe's centre stays; its width grows by sqrt(w^2 + sigma^2))."""
    from scipy.ndimage import gaussian_filter1d
    top = float(sigma_rows.max())
    if top <= 0:
        return strength
    grid = np.linspace(0.0, top, levels)
    stack = [strength] + [gaussian_filter1d(strength, s, axis=1, mode="nearest") for s in grid[1:]]
    pos = sigma_rows / top * (levels - 1)
    k = np.minimum(pos.astype(int), levels - 2)
    t = (pos - k)[:, None]
    rows = np.arange(strength.shape[0])
    stack = np.stack(stack)
    return ((1 - t) * stack[k, rows] + t * stack[k + 1, rows]).astype(np.float32)


LASER_FLOOR = 1e-3  # laser light below this (linear) is left as it is: no speckle, no widening


def apply_effects(img: np.ndarray, fx: SensorEffects, frame_index: int, laser_on: bool = True,
                  laser_color=(1.0, 0.0, 0.0), laser_id: int = 0) -> np.ndarray:
    """The frame a camera would record of this clean linear frame (H, W, 3 in [0, 1]): laser
    speckle and width variation, defocus blur, shot and read noise, gain and clipping (linear
    float32; the encoding is write_encoded_frame's)."""
    img = np.asarray(img, np.float32)
    if not fx.image_effects:
        return img
    h, w = img.shape[:2]
    out = img.copy()
    if laser_on and (fx.speckle_contrast > 0 or fx.line_width_jitter_px > 0):
        strength, colour = split_laser(out, laser_color)
        # the laser light's bounding box (with room for the widening): the work is done there only
        rows, cols = np.nonzero(strength > LASER_FLOOR)
        if rows.size:
            m = int(np.ceil(4 * fx.line_width_jitter_px)) + 2
            r0, r1 = rows.min(), rows.max() + 1
            c0, c1 = max(0, cols.min() - m), min(w, cols.max() + 1 + m)
            box = (slice(r0, r1), slice(c0, c1))
            s = strength[box]
            base = out[box] - s[..., None] * colour
            if fx.line_width_jitter_px > 0:  # the laser's own line: seeded per laser, not per frame
                sig = width_profile(h, fx.line_width_jitter_px,
                                    np.random.default_rng([int(fx.seed), 1000 + int(laser_id)]))
                s = widen_rows(s, sig[r0:r1])
            if fx.speckle_contrast > 0:
                s = s * speckle_field(s.shape, fx.speckle_contrast, fx.speckle_grain_px,
                                      frame_rng(fx, frame_index, laser_on, 1))
            out[box] = base + s[..., None] * colour
    if fx.blur_px > 0:
        from scipy.ndimage import gaussian_filter
        out = gaussian_filter(out, (fx.blur_px, fx.blur_px, 0), mode="nearest")
    out = np.maximum(out, 0.0)
    if fx.full_well_e > 0:
        out = (fx.gain / fx.full_well_e) * collect_electrons(out * np.float32(fx.full_well_e), fx.read_noise_e,
                                                             frame_rng(fx, frame_index, laser_on, 2))
    elif fx.gain != 1.0:
        out = fx.gain * out
    return np.clip(out, 0.0, 1.0).astype(np.float32)


POISSON_EXACT_BELOW = 30.0  # electrons: fewer are drawn from the Poisson law, more from its Gaussian limit


def collect_electrons(mean_e: np.ndarray, read_noise_e: float, rng: np.random.Generator) -> np.ndarray:
    """Electrons read out of pixels expecting `mean_e`: shot noise (Poisson; above
    POISSON_EXACT_BELOW electrons its Gaussian limit, mean and variance lam, a tenth of the time)
    plus Gaussian read noise of `read_noise_e` electrons (float32)."""
    lam = np.asarray(mean_e, np.float32)
    z = rng.standard_normal(lam.shape, dtype=np.float32)
    e = lam + np.sqrt(lam + np.float32(read_noise_e ** 2)) * z
    few = (lam < POISSON_EXACT_BELOW) & (lam > 0)  # no light: no shot noise (Poisson(0) is 0)
    e[lam <= 0] = np.float32(read_noise_e) * z[lam <= 0]
    if few.any():
        e[few] = rng.poisson(lam[few]).astype(np.float32) + np.float32(read_noise_e) * z[few]
    return e


def noise_std(fx: SensorEffects, level: float) -> float:
    """The model's noise std (0-1 units of the output) at a linear input level (before gain):
    gain * sqrt(level * full_well + read^2) / full_well."""
    if fx.full_well_e <= 0:
        return 0.0
    return fx.gain * float(np.sqrt(level * fx.full_well_e + fx.read_noise_e ** 2)) / fx.full_well_e


# ---------------------------------------------------------------- encoding

_SRGB8 = None


def srgb8(rgb_linear: np.ndarray) -> np.ndarray:
    """8-bit sRGB of linear [0, 1] values, through a table over 16-bit linear levels (the table's
    step is under 1/20 of an 8-bit step)."""
    global _SRGB8
    if _SRGB8 is None:
        from .images import linear_to_srgb
        _SRGB8 = np.round(linear_to_srgb(np.arange(65536) / 65535.0) * 255).astype(np.uint8)
    idx = np.round(np.clip(np.asarray(rgb_linear, np.float32), 0.0, 1.0) * np.float32(65535)).astype(np.uint16)
    return _SRGB8[idx]


def write_encoded_frame(path: Path, rgb_linear: np.ndarray, fx: SensorEffects, compression: str = "deflate") -> None:
    """Write a linear frame as fx.frame_format says, atomically: 16-bit linear TIFF
    (core.images.write_frame), or 8-bit sRGB PNG / JPEG (imageio, Pillow)."""
    path = Path(path)
    if fx.frame_format == "tiff16":
        from .images import write_frame
        write_frame(path, rgb_linear, compression)
        return
    import imageio.v3 as iio
    img = srgb8(rgb_linear)
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")
    if fx.frame_format == "jpeg":
        iio.imwrite(tmp, img, extension=".jpg", quality=int(fx.jpeg_quality),
                    subsampling=JPEG_SUBSAMPLING[fx.jpeg_subsampling])
    else:
        iio.imwrite(tmp, img, extension=".png", compress_level=1)
    os.replace(tmp, path)


# ---------------------------------------------------------------- calibration error

CALIBRATION_KEYS = ("calib_focal_pct", "calib_cx_px", "calib_cy_px", "calib_laser_tilt_deg",
                    "calib_laser_shift_mm", "calib_axis_tilt_deg")


def calibration_error(preset: dict) -> dict:
    """The preset's calibration error (capture.calib_*, only those not zero)."""
    cap = preset.get("capture", {})
    return {k: float(cap[k]) for k in CALIBRATION_KEYS if cap.get(k, 0)}


def _rotate(v, axis, deg):
    from .triangulate import rotation_about_axis
    return rotation_about_axis(deg, np.asarray(axis, float) / np.linalg.norm(axis)) @ np.asarray(v, float)


def perturb_calibration(camera, lasers, turntable, error: dict, units: str = "m"):
    """(camera, lasers, turntable) as a wrongly calibrated scanner would record them:
    - calib_focal_pct: fx and fy scaled by (1 + pct / 100);
    - calib_cx_px, calib_cy_px: the principal point shifted, in px;
    - calib_laser_tilt_deg: each laser plane turned about its line from the laser towards the
      turntable axis (the sheet leans sideways; the laser's position stays in the plane), laser k
      by (-1)^k times the angle (two lasers lean opposite ways);
    - calib_laser_shift_mm: each plane moved along its normal by this many mm (in `units`);
    - calib_axis_tilt_deg: the turntable axis turned about the turntable frame's X axis (leaning
      towards or away from the camera), about its centre.
    The error {} returns the inputs unchanged."""
    from dataclasses import replace
    if not error:
        return camera, list(lasers), turntable
    if units not in MM_PER_UNIT:
        raise InputError(f"calib_laser_shift_mm needs a length unit of {sorted(MM_PER_UNIT)}, found {units!r}",
                         None, "units")
    f = 1.0 + error.get("calib_focal_pct", 0.0) / 100.0
    camera = replace(camera, fx=camera.fx * f, fy=camera.fy * f, cx=camera.cx + error.get("calib_cx_px", 0.0),
                     cy=camera.cy + error.get("calib_cy_px", 0.0))
    centre = turntable.center + turntable.axis * turntable.height * 0.4  # a point on the axis, mid-object
    out = []
    for k, la in enumerate(lasers):
        normal, point = np.asarray(la.normal, float), np.asarray(la.point, float)
        tilt = error.get("calib_laser_tilt_deg", 0.0) * (-1) ** k
        if tilt:
            d = centre - point
            d = d - (d @ normal) * normal  # in the plane, from the laser towards the axis
            normal = _rotate(normal, d, tilt)
        shift = error.get("calib_laser_shift_mm", 0.0) / MM_PER_UNIT[units]
        out.append(replace(la, point=point + shift * normal, normal=normal / np.linalg.norm(normal)))
    tilt = error.get("calib_axis_tilt_deg", 0.0)
    if tilt:
        turntable = replace(turntable, axis=_rotate(turntable.axis, (1.0, 0.0, 0.0), tilt))
    return camera, out, turntable


def calibration_record(camera, lasers, turntable, error: dict) -> dict:
    """scan.json truth.calibration: the rendered (true) rig and the error asked for."""
    return {
        "error": dict(error),
        "camera": {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
                   "cam_to_table": np.asarray(camera.cam_to_table, float).tolist()},
        "lasers": [{"id": int(la.id), "point": np.asarray(la.point, float).tolist(),
                    "normal": np.asarray(la.normal, float).tolist()} for la in lasers],
        "turntable": {"center": np.asarray(turntable.center, float).tolist(),
                      "axis": np.asarray(turntable.axis, float).tolist()},
    }
