"""Laser stripe detection: from one frame to sub-pixel stripe centres per image row.

Two detectors, chosen by name in a preset (`reconstruct.detector`):
- `subpixel` (default): every run of pixels above threshold in a row is a candidate stripe; its
  centre is the centre of gravity of (intensity - threshold) over the run. On a saturated stripe the
  run is a flat plateau and the weighted centre stays on its middle, where 3-point peak fits err by
  1-2 px. Runs of the wrong width, or with no neighbour in the adjacent rows, are rejected; so are
  one-sided runs cut by an edge (`two_sided`): a run whose brightest pixel is its first or its last
  (and not both, as on a flat plateau), with next to nothing past it (CUT_FRACTION), rises to an
  edge and stops there: the stripe was cut (by a depth edge or a shadow edge), and its centre of
  gravity lies off the stripe's centre by up to its width (the bird bath on its side, 400 frames
  at 960 x 540: 11 % of the runs, holding 96 % of the points more than 0.5 % of L off the surface).
  Cut runs are kept and flagged (`cut`) unless `two_sided`; with `cut_flank_drop` (applied to the
  poses of a multi-pose merge: cloud_builder.CloudBuilder) those that rise to their peak from under that
  fraction of it are dropped: the visible part is the flank of a
  stripe cut near its centre (on that pose of the bird bath those points lie 0.2 % of L off at the
  median, up to 0.93 %; flagged runs that start higher are off by 0.03-0.08 % at the median).
  Also cut: the two sides of a run split at a deep dip (DIP_FRACTION: two stripes side by side, an
  edge's and the surface's behind it), a flank that stops one pixel short of another stripe, and a
  stripe's last row where it ends inside the image dimmer than the row it continues (lit over part
  of its height: END_ROW_FRACTION), and, told from
  two consecutive frames (fringe_runs, applied by core.cloud_builder), a run lit by the sheet's
  fringe: dimmer by half than the stripe in the same place a frame before or after.
- `report2020`: the 2020 report exactly: 8-bit intensity max(R - 0.5 G - 0.5 B, 0), horizontal
  Gaussian window of length 5, the row's maximum if above the threshold (140) and a local maximum,
  at the pixel centre (no sub-pixel).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from .images import RawFrame, linear_to_srgb

DETECTORS = ("subpixel", "report2020")
# two_sided: an end pixel within this fraction of the run's peak counts as being at the peak (the
# pixels of a saturated plateau differ by sensor noise only)
AT_PEAK = 0.95
# two_sided: a one-sided run is cut by an edge when the pixel past its peak end holds less than this
# fraction of the peak: the profile stops dead, which no stripe of sigma >= 1 px does (from its peak
# it keeps at least exp(-1.5^2 / 2) = 0.32 of it one pixel further); one that fades out (a dim
# stripe at grazing incidence, just above the threshold) is kept
CUT_FRACTION = 0.05
# a stripe's profile across it has one maximum: a run whose intensity falls inside it below this
# fraction of the lower of its maxima on the two sides holds two stripes (where the stripe on an
# edge meets the stripe on the surface behind that edge), and its centre of gravity lies between
# them (the bird bath turned on its side: such runs at its rim lay 0.3-0.9 % of L off the surface)
DIP_FRACTION = 0.5
# from one frame to the next the turntable turns the surface under the sheet, so the stripe moves
# over the image; where the sheet leaves a surface at an edge, the next frame's sheet centre lies
# behind the edge and only its Gaussian tail lights the near side: a whole, two-sided but dimmer
# profile in the same place. A run under this fraction of the peak of a run in the same row, within
# FRINGE_REACH_PX, in the frame before or after is that fringe: its centre is where the surface
# meets the sheet's tail, off the sheet's centre (the skull's side pose: 470 such runs, 0.54 % of L
# off the truth at the median against 0.007 % for the other whole runs), so it is flagged cut
FRINGE_FRACTION = 0.5
FRINGE_REACH_PX = 1.0
# a stripe's last row (where an edge or a shadow ends it along its length) is cut when its peak is
# under this fraction of the peak of the row it continues: lit over part of its height, it is dimmer
# (the analytic bird bath's end rows, 400 frames at 960x540: those at 0.9-1.1 of the row beside lie
# 0.011-0.027 % of L off the truth at the median and 0.16-0.22 at the 99th percentile, as the
# stripe's inner rows do; those under 0.5 of it 0.02-0.05 and 0.63-0.83); one as bright is lit over
# its whole height, and its centre is the stripe's (the micro-shadowed underside of the bird bath's
# foot is dots of such rows)
END_ROW_FRACTION = 0.75


@dataclass(frozen=True)
class StripePoints:
    """Detected stripe centres of one frame: image row index, continuous u (px), confidence 0..1,
    and whether the run was cut by an edge (`cut`: one-sided, its centre possibly biased; the
    `two_sided` option drops those instead), and its peak intensity where the detector has it."""

    rows: np.ndarray
    u: np.ndarray
    confidence: np.ndarray
    cut: np.ndarray | None = None
    peak: np.ndarray | None = None  # each run's brightest intensity (the sub-pixel detector's)

    def __len__(self):
        return int(self.rows.size)

    def cut_flags(self) -> np.ndarray:
        return np.zeros(len(self), bool) if self.cut is None else self.cut

    @staticmethod
    def empty():
        return StripePoints(np.zeros(0, np.int32), np.zeros(0), np.zeros(0))


def laser_weights(color=(1.0, 0.0, 0.0)) -> np.ndarray:
    """Channel weights of the stripe intensity for a laser colour c: w = c - 0.5 (1 - c) (+1 on
    the laser's channels, -0.5 on the others), scaled so that a pure laser of that colour reads its
    own intensity. Red: (1, -0.5, -0.5), the 2020 report's R - 0.5 G - 0.5 B."""
    c = np.asarray(color, dtype=np.float64)
    w = c - 0.5 * (1.0 - c)
    norm = float(c @ w)
    if norm <= 0:
        raise ValueError(f"laser colour {tuple(color)} has no channel to detect it by")
    return w / norm


def stripe_intensity(rgb: np.ndarray, background: np.ndarray | None = None,
                     color=(1.0, 0.0, 0.0)) -> np.ndarray:
    """Laser intensity max(rgb . w, 0) (laser_weights); for a red laser max(R - 0.5 G - 0.5 B, 0)
    (the 2020 report's). Minus a laser-off frame when there is one."""
    if background is not None:
        rgb = np.clip(rgb - background, 0.0, None)
    if np.array_equal(np.asarray(color, dtype=np.float64), (1.0, 0.0, 0.0)):
        return np.maximum(rgb[..., 0] - 0.5 * (rgb[..., 1] + rgb[..., 2]), 0.0)
    return np.maximum(rgb @ laser_weights(color).astype(rgb.dtype), 0.0)


def stripe_pixels(frame: RawFrame, threshold: float, background: RawFrame | None = None,
                  row_step: int = 1, color=(1.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """The pixels whose stripe intensity exceeds threshold: (flat indices, intensities, (h, w)) of
    the image rows row_step apart, without converting the whole frame.

    The intensity is at most (sum of the positive weights) x the largest of the laser's own
    channels (minus the background's), so comparing those stored channels finds every candidate;
    only the candidates are converted to linear light, and their values are exactly
    stripe_intensity's on the converted frame.
    """
    px = frame.pixels[::row_step] if row_step > 1 else frame.pixels
    h, w = px.shape[:2]
    weights = laser_weights(color)
    channels = np.flatnonzero(weights > 0)
    # candidates: a laser channel's stored value (minus the background's, for linear frames) above
    # the threshold's, less a margin for rounding; the exact test follows on the few candidates
    integer = px.dtype.kind in "ui"
    limit = frame.stored_value(threshold / float(weights[channels].sum()))
    limit = int(np.floor(limit)) - 1 if integer else limit * (1 - 1e-6)
    bpx = None
    if background is not None:
        bpx = background.pixels[::row_step] if row_step > 1 else background.pixels
    mask = None
    for ch in channels:
        value = np.ascontiguousarray(px[..., ch])  # one strided gather, then contiguous compares (2x faster)
        if bpx is not None and frame.encoding == "linear":
            value = np.subtract(value, bpx[..., ch], dtype=np.int32 if integer else np.float32)
        mask = value > limit if mask is None else mask | (value > limit)
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return idx, np.zeros(0, np.float32), (h, w)
    rows, cols = np.divmod(idx, w)
    back = None if bpx is None else background.linear(bpx[rows, cols, :3])
    val = stripe_intensity(frame.linear(px[rows, cols, :3]), back, color)
    keep = val > threshold
    return idx[keep], val[keep], (h, w)


def pixel_intensity(frame: RawFrame, flat: np.ndarray, background: RawFrame | None = None, row_step: int = 1,
                    color=(1.0, 0.0, 0.0)) -> np.ndarray:
    """stripe_intensity of a few pixels of a stored frame (flat indices into its rows row_step apart)."""
    px = frame.pixels[::row_step] if row_step > 1 else frame.pixels
    rows, cols = np.divmod(np.asarray(flat), px.shape[1])
    back = None
    if background is not None:
        bpx = background.pixels[::row_step] if row_step > 1 else background.pixels
        back = background.linear(bpx[rows, cols, :3])
    return stripe_intensity(frame.linear(px[rows, cols, :3]), back, color)


def detect_subpixel(intensity: np.ndarray, threshold: float = 0.08, min_width: int = 1,
                    max_width: int = 30, row_step: int = 1, max_jump: float = 3.0,
                    min_support: int = 1, two_sided: bool = False) -> StripePoints:
    """Plateau-centred centre of gravity of every above-threshold run in each row.

    threshold is on the linear intensity scale (0..1). A run is kept when its width is within
    [min_width, max_width], its profile is two-sided if `two_sided` (not the peak at one end only:
    the stripe falls off on both sides, not cut by an edge), and at least `min_support` of the rows
    `row_step` above and below hold a run whose pixels come within `max_jump` px of this run's
    (continuity: a stripe running steeply across the image, as inside a vase's neck seen through its
    opening, moves by about its run's width from row to row; an isolated speck has no run near it).
    """
    img = intensity[::row_step] if row_step > 1 else intensity
    flat = np.ascontiguousarray(img).ravel()
    idx = np.flatnonzero(flat > threshold)
    return subpixel_runs(idx, flat[idx], img.shape, threshold, min_width, max_width, row_step, max_jump, min_support,
                         two_sided, lambda i: flat[i])


def subpixel_runs(idx: np.ndarray, val: np.ndarray, shape: tuple[int, int], threshold: float,
                  min_width: int = 1, max_width: int = 30, row_step: int = 1, max_jump: float = 3.0,
                  min_support: int = 1, two_sided: bool = False, intensity_at=None,
                  cut_at_edge: bool = False, flank_drop: float = 0.0) -> StripePoints:
    """detect_subpixel on the above-threshold pixels only: sorted flat indices into an image of
    `shape` (rows row_step apart) and their intensities. `intensity_at(flat indices)` gives the
    intensity of other pixels, for the two-sided test (the pixel past a one-sided run's peak end);
    without it, every one-sided run counts as cut. `flank_drop` > 0: a cut run that rises to its
    peak from under this fraction of it is dropped (see `cut_flank_drop`)."""
    h, w = shape
    if idx.size == 0:
        return StripePoints.empty()
    val = np.asarray(val).astype(np.float64)
    idx, val, split = _split_at_dips(idx, val, w)
    row, col = np.divmod(idx, w)
    # a run starts where the next above-threshold pixel is not the right neighbour in the same row
    new = np.ones(idx.size, bool)
    new[1:] = (np.diff(idx) != 1) | (np.diff(row) != 0)
    starts = np.flatnonzero(new)
    wgt = val - threshold
    s0 = np.add.reduceat(wgt, starts)
    s1 = np.add.reduceat(wgt * col, starts)
    peak = np.maximum.reduceat(val, starts)
    width = np.diff(np.append(starts, idx.size))
    centre = s1 / s0 + 0.5  # pixel index -> continuous u of the pixel centre
    keep = (width >= min_width) & (width <= max_width)
    # a run beside a dip taken out holds light of the other stripe in its flank, and one of the
    # two is usually a stripe cut by the edge: cut
    cut = _among(idx[starts] - 1, split) | _among(idx[starts + width - 1] + 1, split)
    if keep.any():  # one-sided (the peak at one end of the run only) and cut there by an edge
        ends = starts + width - 1
        at_start, at_end = val[starts] >= AT_PEAK * peak, val[ends] >= AT_PEAK * peak
        one = np.flatnonzero(keep & (at_start != at_end))
        if one.size:
            past = np.where(at_end[one], idx[ends[one]] + 1, idx[starts[one]] - 1)  # the pixel past the peak end
            pc = np.where(at_end[one], col[ends[one]] + 1, col[starts[one]] - 1)
            inside = (pc >= 0) & (pc < w)
            outside = np.zeros(one.size)
            if intensity_at is not None and inside.any():
                outside[inside] = intensity_at(past[inside])
            # cut: nothing past the peak end, or another stripe right past it (a dip between the two,
            # a pixel under the threshold or one taken out by _split_at_dips)
            pc2 = np.where(at_end[one], pc + 1, pc - 1)
            beside = _among(np.where(at_end[one], past + 1, past - 1), idx) & (pc2 >= 0) & (pc2 < w)
            c1 = one[(outside < CUT_FRACTION * peak[one]) | beside | _among(past, split)]
            cut[c1] = True
            if flank_drop > 0:  # the flank of a stripe cut near its centre: its centre of gravity is off
                far = np.where(at_end[c1], val[starts[c1]], val[ends[c1]])  # the run's other end
                keep[c1[far < flank_drop * peak[c1]]] = False
            if cut_at_edge:  # the stripe's centre lies at or past the edge that cut it: put it on the edge
                centre[c1] = np.where(at_end[c1], col[ends[c1]] + 1.0, col[starts[c1]])
    if two_sided:
        keep &= ~cut
    rows, u, peak, width, cut = row[starts][keep], centre[keep], peak[keep], width[keep], cut[keep]
    if rows.size and min_support > 0 and h > 1:
        support, beside = _continuity(rows, u, width, w, max_jump, peak)
        # a stripe's last row where it ends in the image (an edge or a shadow cuts it along its
        # length), lit over part of its height only: its centre is off (the bust's side pose: 95th
        # percentile 0.28-0.35 % of L off the truth against 0.06-0.09 % inside), and it is dimmer
        # than the row it continues (END_ROW_FRACTION); one as bright is lit whole; a run with no
        # row beside it (kept with min_support 0) has nothing to be compared with (not where the
        # image cuts it)
        end = (support < 2) & (rows > 0) & (rows < h - 1) & ((support == 0) | (peak < END_ROW_FRACTION * beside))
        cut = cut | end
        rows_keep = support >= min_support
        rows, u, peak, cut = rows[rows_keep], u[rows_keep], peak[rows_keep], cut[rows_keep]
    confidence = np.clip((peak - threshold) / max(threshold, 1e-6), 0.0, 1.0)
    return StripePoints((rows * row_step).astype(np.int32), u, confidence, cut, peak)


def fringe_runs(a: StripePoints, b: StripePoints) -> tuple[np.ndarray, np.ndarray]:
    """The runs of two consecutive frames (of one laser) that are the sheet's fringe
    (FRINGE_FRACTION): masks over a's runs and b's. Without peaks (the report's detector), none."""
    if a.peak is None or b.peak is None or not len(a) or not len(b):
        return np.zeros(len(a), bool), np.zeros(len(b), bool)
    return _dimmer_than_beside(a, b), _dimmer_than_beside(b, a)


def _dimmer_than_beside(a: StripePoints, b: StripePoints) -> np.ndarray:
    """Per run of a: a run of b in the same row within FRINGE_REACH_PX peaks above its peak /
    FRINGE_FRACTION."""
    stride = float(max(a.u.max(), b.u.max())) + 4 * FRINGE_REACH_PX + 8  # one row's keys never reach the next row's
    kb = b.rows * stride + b.u
    order = np.argsort(kb, kind="stable")
    kb = kb[order]
    ka = a.rows * stride + a.u
    i = np.searchsorted(kb, ka)
    out = np.zeros(len(a), bool)
    for j in (np.clip(i - 1, 0, len(kb) - 1), np.clip(i, 0, len(kb) - 1)):
        near = np.abs(kb[j] - ka) <= FRINGE_REACH_PX
        out |= near & (a.peak < FRINGE_FRACTION * b.peak[order[j]])
    return out


def _among(x: np.ndarray, values: np.ndarray) -> np.ndarray:
    """np.isin(x, values) for sorted values (flat pixel indices): a binary search each."""
    if values.size == 0:
        return np.zeros(np.shape(x), bool)
    pos = np.searchsorted(values, x)
    return values[np.minimum(pos, values.size - 1)] == x


def _split_at_dips(idx: np.ndarray, val: np.ndarray, w: int):
    """Above-threshold pixels (sorted flat indices, intensities) without the dips that split a run
    into two stripes (DIP_FRACTION of the lower maximum on either side, within the run), and the
    flat indices of the dips taken out."""
    row = idx // w
    new = np.ones(idx.size, bool)
    new[1:] = (np.diff(idx) != 1) | (np.diff(row) != 0)
    run = np.cumsum(new) - 1
    big = float(val.max()) + 1.0
    left = np.maximum.accumulate(val + run * big) - run * big  # running maximum within each run
    rrun = run[::-1].max() - run[::-1]
    right = (np.maximum.accumulate(val[::-1] + rrun * big) - rrun * big)[::-1]
    ends = np.append(new[1:], True)
    inner = ~new & ~ends
    left_excl, right_excl = np.roll(left, 1), np.roll(right, -1)  # the maxima strictly before / after
    prev, nxt = np.roll(val, 1), np.roll(val, -1)
    dip = inner & (val <= prev) & (val <= nxt) & (val < DIP_FRACTION * np.minimum(left_excl, right_excl))
    if not dip.any():
        return idx, val, idx[:0]
    return idx[~dip], val[~dip], idx[dip]


def _continuity(rows, u, width, w, max_jump, peak):
    """Per run, how many of the two adjacent rows (0, 1 or 2) hold a run whose pixels come within
    max_jump px of its own: centres at most max_jump + (width_a - 1)/2 + (width_b - 1)/2 apart
    (rows sorted, then u). A stripe running steeply across the image (inside a vase's neck seen
    through its opening) moves by about a run's width from row to row; an isolated speck has no run
    near it (0); a stripe's last row has one (1). Returns (support, beside): beside is the
    brightest `peak` among those neighbours (0 where none)."""
    half = 0.5 * (np.asarray(width, float) - 1)
    reach = max_jump + half + half.max()  # the farthest any neighbour can be
    stride = w + 4 * reach.max() + 8  # one row's keys never reach the next row's
    keys = rows * stride + u
    support = np.zeros(rows.size, int)
    beside = np.zeros(rows.size)
    for dr in (-1, 1):
        lo = np.searchsorted(keys, (rows + dr) * stride + u - reach, side="left")
        hi = np.searchsorted(keys, (rows + dr) * stride + u + reach, side="right")
        n = hi - lo
        if not n.any():
            continue
        who = np.repeat(np.arange(rows.size), n)  # every (run, candidate neighbour) pair
        other = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n) + np.repeat(lo, n)
        near = np.abs(u[who] - u[other]) <= max_jump + half[who] + half[other]
        support += np.bincount(who[near], minlength=rows.size) > 0
        np.maximum.at(beside, who[near], peak[other[near]])
    return support, beside


def detect_report2020(intensity: np.ndarray, threshold: float = 140.0, window: int = 5,
                      row_step: int = 4, encoding_8bit: bool = True) -> StripePoints:
    """The 2020 report's detector: one integer-column peak per row, on an 8-bit intensity scale."""
    img = intensity[::row_step] if row_step > 1 else intensity
    if encoding_8bit:
        # their frames were 8-bit display-referred PNGs; reproduce that scale
        img = np.round(255.0 * linear_to_srgb(np.clip(img, 0.0, 1.0)))
    sigma = max((window - 1) / 4.0, 1e-3)  # window length 5 -> sigma 1, truncated at 2 sigma
    smooth = gaussian_filter1d(img, sigma=sigma, axis=1, truncate=(window - 1) / (2 * sigma), mode="nearest")
    col = np.argmax(smooth, axis=1)
    rows = np.arange(smooth.shape[0])
    val = smooth[rows, col]
    left = smooth[rows, np.maximum(col - 1, 0)]
    right = smooth[rows, np.minimum(col + 1, smooth.shape[1] - 1)]
    keep = (val > threshold) & (val >= left) & (val >= right)
    return StripePoints((rows[keep] * row_step).astype(np.int32), col[keep] + 0.5,
                        np.clip(val[keep] / 255.0, 0.0, 1.0))


def detect_frame(frame: RawFrame, settings: dict, background: RawFrame | None = None,
                 color=(1.0, 0.0, 0.0)) -> StripePoints:
    """Stripe centres of a frame as stored, for a laser of `color`, by the detector a preset names.
    The sub-pixel detector converts only the pixels above its threshold (a few ms a frame); the
    report's detector filters whole rows, so it converts the whole frame, as it did."""
    name = settings.get("detector", "subpixel")
    if name == "subpixel":
        step = int(settings.get("pixel_skip", 1))
        threshold = float(settings.get("threshold", 0.08))
        idx, val, shape = stripe_pixels(frame, threshold, background, step, color)
        return subpixel_runs(idx, val, shape, threshold, min_width=int(settings.get("min_width", 1)),
                             max_width=int(settings.get("max_width", 30)), row_step=step,
                             two_sided=bool(settings.get("two_sided", False)),
                             cut_at_edge=bool(settings.get("cut_at_edge", False)),
                             flank_drop=float(settings.get("cut_flank_drop", 0.0)),
                             intensity_at=lambda i: pixel_intensity(frame, i, background, step, color))
    back = None if background is None else background.linear()
    return detect(stripe_intensity(frame.linear(), back, color), settings)


def detect(intensity: np.ndarray, settings: dict) -> StripePoints:
    """Run the detector a preset names, with its parameters, on an intensity image."""
    name = settings.get("detector", "subpixel")
    step = int(settings.get("pixel_skip", 1))
    if name == "subpixel":
        return detect_subpixel(intensity, threshold=float(settings.get("threshold", 0.08)),
                               min_width=int(settings.get("min_width", 1)),
                               max_width=int(settings.get("max_width", 30)), row_step=step,
                               two_sided=bool(settings.get("two_sided", False)))
    if name == "report2020":
        return detect_report2020(intensity, threshold=float(settings.get("threshold", 140.0)),
                                 window=int(settings.get("window", 5)), row_step=step)
    raise ValueError(f"unknown detector {name!r}; expected one of {DETECTORS}")
