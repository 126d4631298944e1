"""The one colour scale of every heat map: distance to the other surface, 0 to 2 % of L.

Blender's heat-map material and colour attribute (addon/result_import.py), its legend in the 3D
view (addon/overlay.py), the rendered heatmap.png (addon/result_render.py) and every picture of
report.html (core/report.py) colour a distance with these stops, so a colour means the same
distance everywhere: blue = on the other surface, red = at or beyond the accuracy threshold (2 % of
the ground truth's longest axis L; a reconstruction vertex that far off counts against forward
accuracy, a truth vertex that far from the result is "missed").

The stops are linear RGB, as Blender's ColorRamp node interpolates them; a web page or a PNG gets
the same colours encoded as sRGB (`srgb_colors`), as Blender's "Standard" view transform shows them.
"""

from __future__ import annotations

import numpy as np

from .evaluate import ACCURACY_FRACTION

#: The scale's top in % of L: distances at or above it are red (the accuracy threshold).
RAMP_TOP_PCT = 100.0 * ACCURACY_FRACTION
#: The stops (position 0..1 of RAMP_TOP_PCT, linear RGB): blue, cyan, green, yellow, red.
RAMP = (
    (0.00, (0.0, 0.0, 1.0)),
    (0.25, (0.0, 1.0, 1.0)),
    (0.50, (0.0, 1.0, 0.0)),
    (0.75, (1.0, 1.0, 0.0)),
    (1.00, (1.0, 0.0, 0.0)),
)
#: What the colours mean, in words (report.html states it once, beside its legend).
MEANING = ("distance to the other surface, 0 (blue) to 2 % of L (red) and beyond: on the reconstruction "
           "its error, on the ground truth how far the result is from it (red: missed)")


def ramp_colors(t) -> np.ndarray:
    """RGBA (N, 4) float32, linear, of the ramp at t in 0..1 (clamped), linearly interpolated like
    Blender's ColorRamp node in its LINEAR mode."""
    t = np.clip(np.asarray(t, dtype=np.float64), 0.0, 1.0)
    pos = np.array([p for p, _ in RAMP])
    rgb = np.array([c for _, c in RAMP])
    out = np.ones(t.shape + (4,), np.float32)
    for k in range(3):
        out[..., k] = np.interp(t, pos, rgb[:, k])
    return out


def error_colors(err_pct_L) -> np.ndarray:
    """Linear RGBA of a distance given in % of L: 0 = blue .. RAMP_TOP_PCT and above = red."""
    return ramp_colors(np.asarray(err_pct_L, dtype=np.float64) / RAMP_TOP_PCT)


def srgb_encode(linear) -> np.ndarray:
    """Linear RGB in 0..1 to sRGB-encoded values in 0..1 (the sRGB transfer function)."""
    c = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)


def srgb_colors(err_pct_L) -> np.ndarray:
    """uint8 sRGB (N, 3) of distances in % of L: the colours Blender shows, for pictures and pages."""
    return np.round(255 * srgb_encode(error_colors(err_pct_L)[..., :3])).astype(np.uint8)


def css_color(rgb8) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb8)


def web_stops(n: int = 17) -> list[tuple[float, str]]:
    """(position 0..1, CSS colour) along the scale, n samples: a plotly colour scale or a CSS
    gradient. Sampled finely, since the linear interpolation between stops is not linear in sRGB."""
    t = np.linspace(0.0, 1.0, n)
    return [(float(x), css_color(c)) for x, c in zip(t, srgb_colors(t * RAMP_TOP_PCT))]


def css_gradient(n: int = 17) -> str:
    return "linear-gradient(to right," + ",".join(f"{c} {100 * x:.1f}%" for x, c in web_stops(n)) + ")"
