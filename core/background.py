"""Stripe points outside the working cylinder: the scanner's own background, or an object too large.

A real turntable scanner's laser sheet goes on past the object: it lights the scanner's walls, its
housing and its base behind and beside the turntable, and the camera sees those stripes too. Their
points lie outside the working cylinder (turntable.radius, turntable.height) and are dropped with
everything else there; what this module decides is whether they say something about the object
(flag the scan: the object is larger than the turntable, it has been cut) or not (background:
dropped silently, counted in the report).

The physics that tells them apart: the background does not turn with the turntable. A stripe on a
wall lies where the fixed laser sheet meets the fixed wall, at the same place of the turntable frame
(the frame before the turntable's angle is undone) in every frame that sees it, that is over the
whole turn but where the object hides it (or the detector takes the object's brighter stripe in
that image row: on the real FabScanPi bust the upper end of a wall's stripe is found in a third of
the frames). A part of the object reaching past the plate turns with it: it crosses the fixed sheet
only over the angles it spans, and its stripe there changes from frame to frame unless that part
is a surface of revolution about the axis over a quarter turn or more (which the second test
catches: such a part joins the rest of the object). So an outside point is background when
- the turntable frame holds outside stripe points of the same laser at its place (within
  `tolerance_pct` of the working cylinder's size) in at least `static_fraction` of that laser's
  frames (static: it does not turn with the table), and
- in its own frame it is not joined to the stripe on the object inside the cylinder (a chain of
  stripe points on the image, each within `link_rows` rows and `link_px` pixels across of the next,
  reaching an inside point: the stripe is one curve on the image where it runs over one surface,
  however steeply that surface is seen, and it breaks where the surface does): an object overhanging
  the plate edge is continuous with its inside part, even a surface of revolution whose stripe is
  the same at every angle (a bowl wider than the plate).
Points on or below the turntable surface (the plate and the scanner's base around it, below the
floor margin) are the floor, dropped before any of this (core.triangulate.inside_volume).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from .scan_format import Turntable


@dataclass(frozen=True)
class BackgroundSettings:
    """How outside stripe points are split into background and object (module docstring)."""

    static_fraction: float = 0.25  # seen at one turntable-frame place in at least this share of a laser's frames
    tolerance_pct: float = 1.0  # "one place": within this % of the working cylinder's size, max(2 radius, height)
    link_px: float = 3.0  # one frame's stripe points at most this far across (pixels) ...
    link_rows: int = 2  # ... and this many row steps apart are one curve

    def scale(self, turntable: Turntable) -> float:
        return max(2.0 * turntable.radius, turntable.height)


@dataclass
class OutsidePoints:
    """The stripe points outside the working cylinder (and above the floor), as they are found batch
    by batch: turntable-frame position, laser, frame index, and whether the point's stripe joins
    the object's inside points in its frame."""

    settings: BackgroundSettings = field(default_factory=BackgroundSettings)
    parts: list = field(default_factory=list)  # (table points, laser ids, frame indices, joined)

    def add(self, table: np.ndarray, pixels: np.ndarray, frame: np.ndarray, inside_pixels: np.ndarray,
            inside_frame: np.ndarray, laser_id: int, row_step: int = 1) -> None:
        """One batch of one laser (it holds whole frames): the outside points' turntable-frame
        positions, their and the inside points' image positions (u, row) and frame indices.
        `row_step`: the rows between a stripe's points (pixel_skip)."""
        if len(table) == 0:
            return
        joined = joined_to_inside(pixels, frame, inside_pixels, inside_frame, self.settings.link_px,
                                  self.settings.link_rows * row_step)
        self.parts.append((np.asarray(table, float), np.full(len(table), laser_id, np.int16),
                           np.asarray(frame, np.int64), joined))

    def __len__(self) -> int:
        return sum(len(p[0]) for p in self.parts)

    def background(self, frames_per_laser: dict, turntable: Turntable) -> np.ndarray:
        """Which of the outside points (in the order added) are background."""
        if not self.parts:
            return np.zeros(0, bool)
        table, laser, frame, joined = (np.concatenate(c) for c in zip(*self.parts))
        tol = self.settings.tolerance_pct / 100.0 * self.settings.scale(turntable)
        static = np.zeros(len(table), bool)
        for lid in np.unique(laser):
            s = np.flatnonzero(laser == lid)
            n = int(frames_per_laser.get(int(lid), 0))
            if n:
                static[s] = frames_seen(table[s], frame[s], tol) >= self.settings.static_fraction * n
        return static & ~joined


def frames_seen(points: np.ndarray, frame: np.ndarray, tolerance: float) -> np.ndarray:
    """For each point, in how many distinct frames the points lie at its place: within its voxel of
    size `tolerance` or the 26 around it."""
    vox = np.floor(points / tolerance).astype(np.int64)
    keys, inv = np.unique(vox, axis=0, return_inverse=True)
    inv = inv.ravel()
    frames, col = np.unique(frame, return_inverse=True)
    seen = np.zeros((len(keys), len(frames)), bool)
    seen[inv, col.ravel()] = True
    lookup = {tuple(k): i for i, k in enumerate(keys.tolist())}
    around = seen.copy()
    for d in np.array(np.meshgrid(*[[-1, 0, 1]] * 3, indexing="ij")).reshape(3, -1).T:
        if not d.any():
            continue
        for i, k in enumerate((keys + d).tolist()):
            j = lookup.get(tuple(k))
            if j is not None:
                around[i] |= seen[j]
    return around.sum(axis=1)[inv]


def joined_to_inside(pixels: np.ndarray, frame: np.ndarray, inside: np.ndarray, inside_frame: np.ndarray,
                     link_px: float, link_rows: float) -> np.ndarray:
    """Which outside points are joined, through a chain of their frame's outside stripe points, to
    an inside point of the same frame: image positions (u, row), two points of one chain at most
    `link_rows` rows and `link_px` pixels across apart (the stripe is one curve on the image where
    it runs over one surface; it breaks where the surface does)."""
    def scaled(uv, f):
        uv = np.asarray(uv, float).reshape(-1, 2)
        return np.column_stack([uv[:, 0] / link_px, uv[:, 1] / link_rows, np.asarray(f, float) * 1e6])
    p = scaled(pixels, frame)  # frames apart never link (a huge third coordinate)
    n = len(p)
    if len(inside) == 0 or n == 0:
        return np.zeros(n, bool)
    pairs = cKDTree(p).query_pairs(1.0, p=np.inf, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    d, _ = cKDTree(scaled(inside, inside_frame)).query(p, distance_upper_bound=1.0 + 1e-9, p=np.inf)
    return np.isin(label, np.unique(label[np.isfinite(d)]))
