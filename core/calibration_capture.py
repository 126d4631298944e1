"""A calibration capture: a printed chessboard standing on the turntable, the angles it is shot at,
and its frames rendered without Blender, every realistic capture effect of core.sensor_effects
applied: the lit pattern frames by `board_image` (the board is a plane: each pixel on a square's
edge integrated over its area with 89 rays, so a corner is where it projects to within 0.01 px;
the analytic renderer's 3 x 3 supersampling resolves an edge to a third of a pixel and puts the
corners 0.05-0.1 px off, the principal point and focal length with them), the laser frames by the
analytic renderer (core.raycast_render).

The pattern (`ChessboardPattern`) is described as FabScanPi's `calibration.pattern` describes it:
inner corners along a row (`columns`) and a column (`rows`), `square_size`, and `origin_distance`,
the height of its bottom corner row above the plate. In the simulator it is also `offset` from the
axis: a board standing on the axis cuts every laser sheet (which contains the axis) along the axis
itself, the same line at every angle, so its stripes could not tell a plane from a line.

Pattern frame (OpenCV object points): corner (i, j), column i and row j, at (i s, j s, 0); x to the
right, y up the board, z out of its printed face. At turntable angle 0 the board faces the camera
(its face normal along -Y, the camera's azimuth), its printed area centred on the axis sideways,
the bottom row `origin_distance` above the plate, the face `offset` in front of the axis.

The plan (`capture_plan`), as FabScanPi's automatic calibration shoots it: a sweep of turntable
angles with the pattern lit; at each angle facing the camera (|angle| <= `laser_max_deg`), after the
pattern frame, one dark frame per laser with that laser on; then hand-held views for the
intrinsics only: the board held tilted in front of the camera, towards the image's corners and in
its middle (as Horus' camera intrinsics are shot), which pin the focal length and the lens
distortion where the turntable views never reach.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from .errors import InputError
from .mesh_io import TriMesh
from .triangulate import rotation_about_axis

FRAME_DIR = "frames"
BLACK_ALBEDO = 0.04  # printed black
WHITE_ALBEDO = 0.8  # paper, the analytic renderer's grey albedo (the laser reflects by it in full)
LIT_AMBIENT = 0.55  # the pattern lit by the scanner's LEDs (linear radiance of a white square facing the camera)


@dataclass(frozen=True)
class ChessboardPattern:
    """A chessboard of `columns` x `rows` inner corners, squares `square_size` wide (the scan's
    units), its bottom corner row `origin_distance` above the plate and its face `offset` in front
    of the turntable axis; a white border `margin` squares wide around the squares."""

    columns: int = 9
    rows: int = 6
    square_size: float = 0.01
    origin_distance: float = 0.02
    offset: float = 0.01
    margin: float = 0.75

    def check(self) -> "ChessboardPattern":
        if self.columns < 3 or self.rows < 3:
            raise InputError(f"expected at least 3 x 3 inner corners, found {self.columns} x {self.rows}", None,
                             "pattern.columns/rows")
        if not self.square_size > 0:
            raise InputError(f"expected a positive square size, found {self.square_size}", None, "pattern.square_size")
        if self.origin_distance < self.square_size * (1.0 + self.margin):
            raise InputError(f"the bottom corner row is {self.origin_distance:g} above the plate, but a square and "
                             f"the white border below it need {self.square_size * (1 + self.margin):g}: raise "
                             "origin_distance or make the squares smaller", None, "pattern.origin_distance")
        return self

    @property
    def object_points(self) -> np.ndarray:
        """(rows * columns, 3) corners in the pattern frame, row by row from the bottom-left."""
        i, j = np.meshgrid(np.arange(self.columns), np.arange(self.rows))
        return np.stack([i.ravel() * self.square_size, j.ravel() * self.square_size,
                         np.zeros(i.size)], axis=1).astype(np.float64)

    def record(self) -> dict:
        return asdict(self)

    def outline(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1): the board's edges (white border included) in the pattern frame."""
        s, m = self.square_size, self.margin * self.square_size
        return (-s - m, self.columns * s + m, -self.origin_distance, self.rows * s + m)

    def is_white(self, x: np.ndarray, y: np.ndarray, edge: float = 0.0) -> np.ndarray:
        """Whether pattern-frame points (x, y) lie on white paper at least `edge` from any black
        square and inside the board's outline by `edge` (cell (0, 0), left of and below corner
        (0, 0), is black)."""
        s = self.square_size
        x0, x1, y0, y1 = self.outline()
        inside = (x > x0 + edge) & (x < x1 - edge) & (y > y0 + edge) & (y < y1 - edge)
        ok = inside.copy()
        for dx in (-edge, 0.0, edge):
            for dy in (-edge, 0.0, edge):
                ci = np.floor((x + dx) / s).astype(np.int64) + 1  # cell column 0..columns
                cj = np.floor((y + dy) / s).astype(np.int64) + 1
                printed = (ci >= 0) & (ci <= self.columns) & (cj >= 0) & (cj <= self.rows)
                ok &= ~(printed & ((ci + cj) % 2 == 0))
        return ok

    def albedo(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The printed albedo at pattern-frame points (x, y): black squares, white squares and border,
        0 off the board (nothing behind it)."""
        x0, x1, y0, y1 = self.outline()
        inside = (x > x0) & (x < x1) & (y > y0) & (y < y1)
        return np.where(inside, np.where(self.is_white(x, y), WHITE_ALBEDO, BLACK_ALBEDO), 0.0)


TEXELS_PER_SQUARE = 16


def board_texture(pattern: ChessboardPattern, texels: int = TEXELS_PER_SQUARE) -> tuple[np.ndarray, tuple]:
    """The board's print as an image texture: (albedo (ny, nx), bottom row first, and its extent
    (x0, x1, y0, y1) in the pattern frame). Texels are square_size / texels wide and the squares'
    edges fall on texel boundaries, so a texture sampled at the nearest texel prints exact edges;
    it covers the board's outline rounded out to whole texels (white beyond the squares)."""
    s = pattern.square_size
    t = s / int(texels)
    x0, x1, y0, y1 = pattern.outline()
    kx0, kx1 = math.floor((x0 + s) / t + 1e-9), math.ceil((x1 + s) / t - 1e-9)
    ky0, ky1 = math.floor((y0 + s) / t + 1e-9), math.ceil((y1 + s) / t - 1e-9)
    xs = -s + (np.arange(kx0, kx1) + 0.5) * t
    ys = -s + (np.arange(ky0, ky1) + 0.5) * t
    gx, gy = np.meshgrid(xs, ys)
    ox0, ox1, oy0, oy1 = pattern.outline()
    inside = (gx > ox0) & (gx < ox1) & (gy > oy0) & (gy < oy1)
    black = inside & ~pattern.is_white(gx, gy)
    extent = (-s + kx0 * t, -s + kx1 * t, -s + ky0 * t, -s + ky1 * t)
    return np.where(black, BLACK_ALBEDO, WHITE_ALBEDO).astype(np.float32), extent


def pattern_for(radius: float, height: float, columns: int = 9, rows: int = 6, square_size: float | None = None,
                origin_distance: float | None = None) -> ChessboardPattern:
    """A pattern sized to an object of bounding cylinder (radius, height), as the rig is: its
    printed width about 1.5 times the object's bounding sphere radius."""
    bound = math.hypot(radius, height / 2.0)
    s = square_size or 1.5 * bound / (columns + 1)
    margin = 0.75
    od = origin_distance if origin_distance is not None else s * (1.0 + margin) + 0.25 * s
    return ChessboardPattern(columns, rows, float(s), float(od), float(0.25 * bound), margin).check()


def board_pose(pattern: ChessboardPattern, angle_deg: float) -> np.ndarray:
    """4x4 pattern frame -> turntable frame of the board standing on the turntable at `angle_deg`."""
    m = np.eye(4)
    # pattern x -> +X, y -> +Z, z -> -Y (towards the camera at angle 0)
    m[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    m[:3, 3] = (-(pattern.columns - 1) * pattern.square_size / 2.0, -pattern.offset, pattern.origin_distance)
    r = np.eye(4)
    r[:3, :3] = rotation_about_axis(angle_deg, np.array([0.0, 0.0, 1.0]))
    return r @ m


def board_mesh(pattern: ChessboardPattern) -> tuple[TriMesh, np.ndarray]:
    """The board as a flat mesh in the pattern frame (z = 0), one quad per square and border
    piece, and its per-face RGB albedo (black and white squares, white border)."""
    s = pattern.square_size
    x0, x1, y0, y1 = pattern.outline()
    xs = np.concatenate([[x0], (np.arange(pattern.columns + 2) - 1) * s, [x1]])
    ys = np.concatenate([[y0], (np.arange(pattern.rows + 2) - 1) * s, [y1]])
    gx, gy = np.meshgrid(xs, ys)
    verts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    nx = len(xs)
    ci, cj = np.meshgrid(np.arange(nx - 1), np.arange(len(ys) - 1))
    ci, cj = ci.ravel(), cj.ravel()
    a = cj * nx + ci
    b, c, d = a + 1, a + nx + 1, a + nx
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    # cells 1..columns+1 (x) and 1..rows+1 (y) are printed squares; cell (1, 1) is black
    sq_i, sq_j = ci - 1, cj - 1
    printed = (sq_i >= 0) & (sq_i <= pattern.columns) & (sq_j >= 0) & (sq_j <= pattern.rows)
    black = printed & ((sq_i + sq_j) % 2 == 0)
    albedo = np.where(black, BLACK_ALBEDO, WHITE_ALBEDO)
    colors = np.repeat(np.concatenate([albedo, albedo])[:, None], 3, axis=1).astype(np.float32)
    return TriMesh(verts, faces.astype(np.int64)), colors


@dataclass(frozen=True)
class CalibrationFrame:
    index: int
    file: str
    angle_deg: float
    laser_id: int | None = None  # None: the pattern lit; k: dark, laser k on
    # a hand-held view: (x, y, yaw_deg, pitch_deg), the board's centre at normalised image position
    # (x, y) in [-1, 1] (right, down), turned yaw about its vertical and pitch about its horizontal
    held: tuple | None = None

    @property
    def kind(self) -> str:
        if self.laser_id is not None:
            return "laser"
        return "pattern" if self.held is None else "handheld"

    def record(self) -> dict:
        return {"index": self.index, "file": self.file, "angle_deg": self.angle_deg, "laser": self.laser_id,
                "kind": self.kind, **({"held": list(self.held)} if self.held is not None else {})}


# the board held towards the image's corners and in its middle, tilted, 0.6 of the image wide: a
# board that fills more of the image pins the focal length (and with it the depth of every pose)
# better, from its perspective; at 0.45 wide the focal length came out 0.05 % off at 960 x 540 and
# the axis position 0.16 % of L, at 0.6 0.01-0.02 % and 0.04 %
HELD_VIEWS = ((-0.3, -0.3, 25.0, -20.0), (0.3, -0.3, -25.0, -20.0), (-0.3, 0.3, 25.0, 20.0),
              (0.3, 0.3, -25.0, 20.0), (0.0, 0.0, 0.0, 30.0), (0.0, 0.0, 30.0, 0.0))
HELD_FILL = 0.6


@dataclass(frozen=True)
class CapturePlan:
    """How many views: `views` turntable angles evenly over [-sweep_deg, sweep_deg]; laser frames
    at those within laser_max_deg; the hand-held views `held` ((x, y, yaw, pitch) each)."""

    views: int = 13
    sweep_deg: float = 60.0
    laser_max_deg: float = 30.0
    held: tuple = HELD_VIEWS
    held_fill: float = HELD_FILL  # the board's printed width over the image width in a hand-held view
    suffix: str = ".tif"

    def check(self) -> "CapturePlan":
        if self.views < 3:
            raise InputError(f"expected at least 3 turntable views, found {self.views}", None, "--views")
        if not 0 < self.sweep_deg <= 80:
            raise InputError(f"expected a sweep of 0 to 80 degrees either side of the camera, found {self.sweep_deg}",
                             None, "sweep_deg")
        return self


def capture_plan(plan: CapturePlan, laser_ids=(0,)) -> list[CalibrationFrame]:
    """The frames in capture order, named calibration_NNN (FabScanPi's keep_calibration_raw_images)."""
    plan.check()
    frames = []

    def add(angle, laser=None, held=None):
        i = len(frames)
        frames.append(CalibrationFrame(i, f"{FRAME_DIR}/calibration_{i:03d}{plan.suffix}", float(angle), laser,
                                       None if held is None else tuple(float(x) for x in held)))

    for a in np.linspace(-plan.sweep_deg, plan.sweep_deg, plan.views):
        a = round(float(a), 6)
        add(a)
        if abs(a) <= plan.laser_max_deg + 1e-9:
            for lid in laser_ids:
                add(a, laser=lid)
    for held in plan.held:
        add(0.0, held=held)
    return frames


def handheld_pose(pattern: ChessboardPattern, camera, held: tuple, fill: float = HELD_FILL) -> np.ndarray:
    """4x4 pattern frame -> turntable frame of a board held in front of the camera (see
    CalibrationFrame.held): its printed area `fill` of the image wide, facing the camera, then
    turned."""
    x, y, yaw, pitch = held
    width = (pattern.columns + 1) * pattern.square_size
    depth = width * camera.fx / (fill * camera.width)
    ray = np.array([x * camera.cx / camera.fx, y * camera.cy / camera.fy, 1.0])
    centre_c = ray * depth
    # facing the camera: pattern x right (camera x), y up (camera -y), z towards the camera (-z)
    r = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]).T
    r = r @ rotation_about_axis(yaw, np.array([0.0, 1.0, 0.0])) @ rotation_about_axis(pitch, np.array([1.0, 0.0, 0.0]))
    mid = np.array([(pattern.columns - 1) / 2.0, (pattern.rows - 1) / 2.0, 0.0]) * pattern.square_size
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = centre_c - r @ mid
    return np.asarray(camera.cam_to_table) @ m


def frame_pose(pattern: ChessboardPattern, frame: CalibrationFrame, camera, fill: float = HELD_FILL) -> np.ndarray:
    """The board's pose (pattern frame -> turntable frame) in a frame of the plan."""
    if frame.held is not None:
        return handheld_pose(pattern, camera, frame.held, fill)
    return board_pose(pattern, frame.angle_deg)


# sample offsets inside a pixel for its edges: a Fibonacci lattice (89 points), whose projections on
# any direction are all distinct, so an edge of any orientation is resolved to about 1/89 px (a
# regular n x n grid resolves an axis-aligned edge to 1/n px only and aliases the corners by up to
# 1/(2n) px, which biases the calibration)
EDGE_SAMPLES = 89
_FIB = 55


def _edge_offsets(n: int = EDGE_SAMPLES) -> np.ndarray:
    i = np.arange(n)
    return np.stack([(i + 0.5) / n, ((i * _FIB) % n + 0.5) / n], axis=1) - 0.5


def board_image(camera, pose: np.ndarray, pattern: ChessboardPattern, radiance: float,
                samples: int = EDGE_SAMPLES) -> np.ndarray:
    """A lit pattern frame (H, W, 3 linear): the board (pattern frame -> turntable frame `pose`)
    lit evenly, each pixel the mean of its area (Lambertian: radiance x albedo x cos of the view
    angle). The board is a plane, so every ray meets it analytically: pixels whose corners all
    see one colour take their centre's value, the others (the squares' edges) the mean of
    `samples` rays over the pixel (camera.distortion honoured through pixel_rays)."""
    from .triangulate import pixel_rays
    w, h = int(camera.width), int(camera.height)
    p0, ex, ey, n = pose[:3, 3], pose[:3, 0], pose[:3, 1], pose[:3, 2]
    c = np.asarray(camera.center, float)

    def shade(u, v, cos=True):
        d = pixel_rays(u, v, camera)
        dn = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((p0 - c) @ n) / dn
        q = c + d * np.where(t > 0, t, np.nan)[:, None] - p0
        a = np.nan_to_num(pattern.albedo(q @ ex, q @ ey))
        return radiance * a * np.abs(dn) if cos else a

    uc, vc = np.meshgrid(np.arange(w + 1, dtype=float), np.arange(h + 1, dtype=float))
    corner = shade(uc.ravel(), vc.ravel(), cos=False).reshape(h + 1, w + 1)
    quad = np.stack([corner[:-1, :-1], corner[:-1, 1:], corner[1:, :-1], corner[1:, 1:]])
    mixed = quad.min(axis=0) != quad.max(axis=0)
    uu, vv = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    img = shade(uu.ravel(), vv.ravel()).reshape(h, w)
    rows, cols = np.nonzero(mixed)
    if rows.size:
        off = _edge_offsets(samples)
        su = (cols[:, None] + 0.5 + off[None, :, 0]).ravel()
        sv = (rows[:, None] + 0.5 + off[None, :, 1]).ravel()
        img[rows, cols] = shade(su, sv).reshape(rows.size, -1).mean(axis=1)
    return np.repeat(img[..., None], 3, axis=2).astype(np.float32)


def render_capture(out_dir, frames: list, pattern: ChessboardPattern, camera, lasers: list, turntable,
                   effects=None, supersample: int = 3, stripe_sigma_px: float = 1.0, peak: float = 1.5,
                   ambient: float = 0.02, held_fill: float = HELD_FILL, progress=None) -> list[Path]:
    """Render the frames into out_dir (their `file`s): the lit pattern frames by board_image, the
    laser frames by the analytic renderer with the board's albedo its squares; `effects`
    (core.sensor_effects.SensorEffects) as a scan applies them."""
    from .raycast_render import RaycastRenderer, RaycastSettings
    from .scan_format import Scan
    from .sensor_effects import SensorEffects, apply_effects, write_encoded_frame
    from .simulate import RAYCAST_LASER_COLOR
    effects = effects or SensorEffects()
    mesh, colors = board_mesh(pattern)
    settings = RaycastSettings(stripe_sigma_px=stripe_sigma_px, peak=peak, ambient=ambient, albedo=WHITE_ALBEDO,
                               face_colors=colors, supersample=supersample)
    scan = Scan(camera=camera, lasers=list(lasers), turntable=turntable, frames=[])
    renderer = RaycastRenderer(mesh, scan, settings)
    out_dir = Path(out_dir)
    (out_dir / FRAME_DIR).mkdir(parents=True, exist_ok=True)
    paths = []
    for f in frames:
        pose = frame_pose(pattern, f, camera, held_fill)
        posed = TriMesh(mesh.vertices @ pose[:3, :3].T + pose[:3, 3], mesh.faces)
        on = f.laser_id is not None
        lid = f.laser_id if on else lasers[0].id
        if on:
            img, _ = renderer.render(0.0, lid, laser_on=True, frame_index=f.index, mesh=posed, ambient=ambient)
        else:
            img = board_image(camera, pose, pattern, LIT_AMBIENT)
        if effects.image_effects:
            img = apply_effects(img, effects, f.index, on, RAYCAST_LASER_COLOR, lid)
        path = out_dir / f.file
        write_encoded_frame(path, img, replace(effects))
        paths.append(path)
        if progress is not None:
            progress.step()
    return paths
