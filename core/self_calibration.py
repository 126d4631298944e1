"""Two-laser self-calibration: a small correction of the laser planes, from the scan itself.

Two lasers of one turntable pass light the same surface, each object point once per turn by each
laser, at turntable angles about the angle between the two sheets apart. With a wrong plane a laser
places its points along the camera rays, off the surface; the two lasers' surfaces then lie apart
("mesh inside mesh"). The correction minimises the gap between the laser-0 and the laser-1 cloud
over both planes' parameters, re-triangulating the detected stripe pixels with the corrected
planes (the pixels are recovered exactly by projecting each point back into the frame that saw it).

What is observable. The camera and the turntable axis are held fixed; each plane gets three
parameters (two tilts of its normal about a reference point on the sheet, one shift along the
normal): six in all. (Lasers scanned in passes of their own add the second pass' start angle and
the axis' position across itself: SelfCalibrationSettings.)
- Only errors that change the two lasers' surfaces differently show in the gap. The one change of
  the rig that leaves every image the same is a scaling about the camera centre, which moves the
  planes AND the turntable axis; with the axis fixed, a plane error cannot pose as it.
- A common error of both planes is still seen, through the turntable: a point is seen by laser 0
  at angle a and by laser 1 at angle b, and each laser's error is turned back by its own angle into
  the object frame. A scale error e of both plane distances, for example, moves laser i's points
  by e ((X - c) + R(-angle_i)(c - camera)) (c on the axis): the first term is common (a consistent,
  scaled object), the second differs between the lasers by about e x the camera distance x
  2 sin((a - b) / 2), the same order as a relative error of that size.
- So the axis is not estimated: its position and the planes' common distance trade against each
  other (the scaling above), and freeing both would leave a direction the gap cannot fix. The
  turntable axis comes from the scanner's pattern calibration and is kept as the reference.
- Degenerate cases: a surface of revolution about the axis (every stripe the same profile) or flat
  faces (a stripe on a plane is a straight line, and a plane's rotation about that line moves none
  of its points) constrain fewer parameters; the least-squares fit then changes those little (a
  Huber loss, steps from zero), and the gap decides whether the result is applied.

The correction is applied only when it clearly reduces the gap (the caller measures the median gap
before and after with cleanup.laser_consistency) and stays small; a correction beyond the warning
size says the calibration is wrong (recalibrate), beyond the limit it is not trusted at all.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from . import cloud as cloudmod
from .scan_format import MM_PER_UNIT, Laser, Scan
from .triangulate import pixel_rays, project, to_object_frame

MIN_POINTS = 500  # per laser: fewer, and there is no self-calibration
MAX_POINTS = 10_000  # per laser, a fixed sample, for speed
NEIGHBOURS = 16  # the other laser's surface at a point: a quadratic fitted to this many points (pairs)
MAX_WEIGHT_NORM = 1.0  # a fit whose value amplifies the points' noise more than this (extrapolation) is left out
APPLY_RATIO = 0.75  # applied when the median gap after is at most this fraction of the gap before
WARN_TILT_DEG, WARN_SHIFT_MM = 0.2, 0.5  # a larger correction: the calibration is wrong, recalibrate
MAX_TILT_DEG, MAX_SHIFT_MM = 3.0, 5.0  # a larger estimate is not trusted (not applied)
MAX_AXIS_SHIFT_MM = 5.0  # the turntable axis' move: a larger estimate is not trusted
OUTER_ITERATIONS = 10  # correspondences recomputed with the corrected clouds
MAX_STAGES = 8  # of the correspondences' reach, coarse to fine
HELD = 1e4  # the pull that holds a stage's fixed parameters, times the weak one
PRIOR = 1e-3  # the pull towards no correction (estimate)


@dataclass(frozen=True)
class SelfCalibrationSettings:
    """What the fit may estimate and from how far (the stage's settings; the defaults are the
    reconstruction's).

    `start_angle`: also estimate the second laser's turntable start angle (laser 1's frames turned by
    one common offset): a FabScanPi scans each laser in its own pass, and the turntable does not
    start each pass where the last one did, so the passes disagree by a turn about the axis besides
    their planes (the real FabScanPi bust: 28 and 14 degrees). `axis_shift`: and the turntable
    axis' position across itself (two parameters): points of frames turned about a misplaced axis
    are offset by (I - R(-angle)) x the error, which differs between passes at other angles (the
    bust: 0.9 and 2 mm; with the planes alone the fit ran to its bounds). Along the camera's view
    the axis' shift trades against the planes' common distance (the module docstring); the weak
    pull holds that direction. Three candidates are fitted, each coarse to fine: the planes (the
    turn and the axis held), the turn and the axis (the planes held), and that one followed by the
    planes; the one with the smallest gap within the limits is kept (all nine parameters at once ran
    to their bounds on the real bust: shrinking or flattening the clouds closes a gap too).
    `coarse_pct_L`: the capture range, coarse to fine: before the plane fit, the second laser's cloud
    is aligned to the first's by point-to-plane ICP with these correspondence distances (% of the
    object's size L); the turn about the axis it finds starts the fit, and the fit's own
    correspondences then reach from a few times the gap left down to its sampling scale."""

    start_angle: bool = False
    axis_shift: bool = False
    coarse_pct_L: tuple = (15.0, 8.0, 4.0, 2.0, 1.0)
    max_start_angle_deg: float = 45.0  # a larger turn is not a start angle's error (a moved object): not trusted

    @staticmethod
    def for_scan(scan: Scan) -> "SelfCalibrationSettings":
        """A scan whose lasers were scanned in passes of their own (scan.json source.laser_passes
        "separate": a FabScanPi's) has each laser's turntable start angle, and an error of the
        turntable axis' position shows between its passes: both estimated. One pass of all lasers
        (the simulator's, Horus's interleaved lasers): the planes only."""
        separate = (scan.source or {}).get("laser_passes") == "separate"
        return SelfCalibrationSettings(start_angle=separate, axis_shift=separate)


@dataclass
class PlaneFit:
    """One laser's plane before and after, and the correction between them."""

    laser_id: int
    before: Laser
    after: Laser
    tilt_deg: float  # angle between the normals
    shift: float  # signed distance of the corrected plane from the old one at the reference point (scan units)

    def as_dict(self, units: str) -> dict:
        mm = MM_PER_UNIT.get(units)
        return {"laser": self.laser_id, "tilt_deg": self.tilt_deg, "shift": self.shift,
                "shift_mm": self.shift * mm if mm else None,
                "before": {"point": self.before.point.tolist(), "normal": self.before.normal.tolist()},
                "after": {"point": self.after.point.tolist(), "normal": self.after.normal.tolist()}}


@dataclass
class Estimate:
    planes: list = field(default_factory=list)  # PlaneFit per laser
    cost_before: float = 0.0  # median |gap| of the fit's correspondences (scan units)
    cost_after: float = 0.0
    pairs: int = 0
    note: str | None = None  # why there is no estimate
    start_angle_deg: dict = field(default_factory=dict)  # laser id -> its frames' turntable start angle offset
    coarse: dict | None = None  # the coarse alignment: its turn about the axis, the gap before and after
    axis_shift: np.ndarray | None = None  # the turntable axis moved across itself by this (scan units)

    def lasers(self) -> list:
        return [p.after for p in self.planes]


def stripe_pixels(points: np.ndarray, angle_deg: np.ndarray, scan: Scan) -> tuple[np.ndarray, np.ndarray]:
    """(u, v) of object-frame points seen at turntable angles `angle_deg`: the stripe pixels they
    were triangulated from (project is the exact inverse of the triangulation's ray)."""
    table = to_object_frame(points, -np.asarray(angle_deg, float), scan.turntable)  # turn forward again
    uv = project(table, scan.camera)
    return uv[:, 0], uv[:, 1]


class Rays:
    """Camera rays of stripe pixels, in the turntable frame (for the plane intersection) and in the
    object frame (where the points are): points for any plane in one vectorised step."""

    def __init__(self, u, v, angle_deg, scan: Scan):
        cam, tt = scan.camera, scan.turntable
        self.dirs = pixel_rays(u, v, cam)
        self.angle = np.asarray(angle_deg, float)
        self.origin_obj = to_object_frame(np.broadcast_to(cam.center, self.dirs.shape), self.angle, tt)
        ends = to_object_frame(cam.center + self.dirs, self.angle, tt)
        self.dirs_obj = ends - self.origin_obj
        self.center = cam.center

    def points(self, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
        t = ((point - self.center) @ normal) / (self.dirs @ normal)
        return self.origin_obj + self.dirs_obj * t[:, None]


def tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


class PlaneModel:
    """A laser plane moved by (a, b, s): normal n0 + a e1 + b e2 (normalised, so a, b are tilts in
    radians to first order) through the reference point q0 + s n0."""

    def __init__(self, laser: Laser, reference: np.ndarray):
        n0 = np.asarray(laser.normal, float) / np.linalg.norm(laser.normal)
        self.laser, self.n0 = laser, n0
        self.q0 = reference - ((reference - laser.point) @ n0) * n0  # the reference point, on the plane
        self.e1, self.e2 = tangent_basis(n0)

    def plane(self, p) -> tuple[np.ndarray, np.ndarray]:
        a, b, s = p
        n = self.n0 + a * self.e1 + b * self.e2
        n = n / np.linalg.norm(n)
        return self.q0 + s * self.n0, n

    def laser_at(self, p) -> Laser:
        point, normal = self.plane(p)
        la = self.laser
        return Laser(la.id, point, normal, la.color, la.wavelength_nm)


def plane_change(before: Laser, after: Laser, reference: np.ndarray) -> tuple[float, float]:
    """(angle between the normals in degrees, signed shift of the plane along the old normal at the
    reference point projected on the old plane)."""
    n0 = before.normal / np.linalg.norm(before.normal)
    n1 = after.normal / np.linalg.norm(after.normal)
    if n1 @ n0 < 0:
        n1 = -n1
    tilt = float(np.degrees(np.arccos(np.clip(n0 @ n1, -1.0, 1.0))))
    q = reference - ((reference - before.point) @ n0) * n0
    # where the new plane crosses the old normal line through q
    t = ((after.point - q) @ n1) / (n0 @ n1)
    return tilt, float(t)


def perturbed_plane(laser: Laser, tilt_deg: float, shift: float, reference: np.ndarray, axis=None) -> Laser:
    """The laser's plane tilted by tilt_deg about an in-plane axis through the reference point
    (projected on the plane; default axis: half way between the horizontal in-plane direction and
    the vertical, so the sheet both leaves the vertical and turns about it), then shifted along its
    new normal by `shift`: a calibration error of known size (tests, tools/self_calibration_table.py)."""
    from .triangulate import rotation_about_axis
    n0 = np.asarray(laser.normal, float) / np.linalg.norm(laser.normal)
    if axis is None:
        horizontal = np.cross(n0, [0.0, 0.0, 1.0])
        axis = horizontal / np.linalg.norm(horizontal) + np.array([0.0, 0.0, 1.0])
    axis = np.asarray(axis, float) - (np.asarray(axis, float) @ n0) * n0
    n = rotation_about_axis(tilt_deg, axis / np.linalg.norm(axis)) @ n0
    q = reference - ((reference - laser.point) @ n0) * n0
    return Laser(laser.id, q + shift * n, n, laser.color, laser.wavelength_nm)


def _sample(n: int, cap: int, seed: int) -> np.ndarray:
    if n <= cap:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, cap, replace=False))


def turn_about_axis(points: np.ndarray, angle_deg: float, scan: Scan) -> np.ndarray:
    """Object-frame points of frames whose turntable angle was `angle_deg` larger than recorded (a
    start angle offset): turned by -angle_deg about the turntable axis."""
    return to_object_frame(points, angle_deg, scan.turntable) if angle_deg else np.asarray(points, float)


def coarse_turn(points: list, normals: list, scan: Scan, size: float, settings: SelfCalibrationSettings) -> dict:
    """The second cloud aligned to the first by point-to-plane ICP (core.registration.icp, from no
    turn), correspondences from settings.coarse_pct_L of `size` down: the turn about the turntable
    axis it makes (start_angle_deg, the offset of the second laser's frames, in to_object_frame's
    sense), and the median gaps before and after (nearest point's tangent plane, within the coarsest
    distance)."""
    from .registration import icp
    axis = np.asarray(scan.turntable.axis, float) / np.linalg.norm(scan.turntable.axis)
    centre = np.asarray(scan.turntable.center, float)
    src, tgt = points[1] - centre, points[0] - centre
    tree = cKDTree(tgt)
    m = np.eye(4)
    for pct in settings.coarse_pct_L:
        m = icp(src, tgt, normals[0], m, pct / 100.0 * size, tree=tree, src_n=normals[1])
    w = rotation_vector(m[:3, :3])
    turn = -float(np.degrees(w @ axis))  # laser 1's points turned by -turn: its frames' angles + turn

    def gap(q):
        return median_tangent_gap(q, tgt, normals[0], settings.coarse_pct_L[0] / 100.0 * size, tree)
    turned = turn_about_axis(points[1], turn, scan) - centre
    return {"start_angle_deg": turn, "gap_before": gap(src), "gap_rigid": gap(src @ m[:3, :3].T + m[:3, 3]),
            "gap_turned": gap(turned), "rigid_turn_deg": float(np.degrees(np.linalg.norm(w))),
            "rigid_shift": float(np.linalg.norm(m[:3, 3]))}


def median_tangent_gap(src: np.ndarray, tgt: np.ndarray, tgt_normals: np.ndarray, reach: float,
                       tree: cKDTree | None = None) -> float:
    """Median distance of src points to the tangent plane of their nearest tgt point within reach
    (inf when none is)."""
    d, j = (tree or cKDTree(tgt)).query(src, distance_upper_bound=reach)
    ok = np.isfinite(d)
    return float(np.median(np.abs(np.einsum("ij,ij->i", src[ok] - tgt[j[ok]], tgt_normals[j[ok]])))) if ok.any() else np.inf


def rotation_vector(r: np.ndarray) -> np.ndarray:
    """Axis x angle (radians) of a rotation matrix."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(r).as_rotvec()


def estimate(points: np.ndarray, normals: np.ndarray, laser_id: np.ndarray, angle_deg: np.ndarray, scan: Scan,
             spacing: float, trusted: np.ndarray | None = None, seed: int = 0,
             settings: SelfCalibrationSettings = SelfCalibrationSettings()) -> Estimate:
    """The plane correction of a two-laser pass from its cleaned cloud (object frame, oriented
    normals, the laser and the turntable angle of each point; `trusted`: points to fit, e.g. not
    from stripe runs cut by an edge). `spacing`: the cloud's sampling scale, which bounds the
    correspondences at the end (a point farther than a few scales from the other laser's surface is
    not on it); they start from the gap the coarse alignment leaves (SelfCalibrationSettings)."""
    from scipy.optimize import least_squares
    ids = [int(i) for i in np.unique(laser_id)]
    if len(ids) != 2:
        return Estimate(note=f"needs two lasers' points in one pass, found laser(s) {ids}")
    ok = np.ones(len(points), bool) if trusted is None else np.asarray(trusted, bool)
    sel = [np.flatnonzero((laser_id == i) & ok) for i in ids]
    if min(len(s) for s in sel) < MIN_POINTS:
        return Estimate(note=f"too few points per laser ({[len(s) for s in sel]}, at least {MIN_POINTS})")
    sel = [s[_sample(len(s), MAX_POINTS, seed + k)] for k, s in enumerate(sel)]
    size = float(np.ptp(points, axis=0).max())
    coarse, turn0 = None, 0.0
    if settings.start_angle:
        coarse = coarse_turn([points[s] for s in sel], [normals[s] for s in sel], scan, size, settings)
        # a turn that is a start angle's, where the alignment found one (a symmetric object's slides)
        if abs(coarse["start_angle_deg"]) <= settings.max_start_angle_deg and coarse["gap_rigid"] < coarse["gap_before"]:
            turn0 = coarse["start_angle_deg"]
    rays, models = [], []
    tt = scan.turntable
    axis = np.asarray(tt.axis, float) / np.linalg.norm(tt.axis)
    for i, s in zip(ids, sel):
        u, v = stripe_pixels(points[s], angle_deg[s], scan)
        rays.append(Rays(u, v, angle_deg[s], scan))
        # the reference point: where the plane crosses the turntable axis at the laser's mean height
        h = float(np.median((points[s] - tt.center) @ tt.axis))
        models.append(PlaneModel(scan.laser(i), tt.center + h * tt.axis))
    n_par = 6 + bool(settings.start_angle) + 2 * bool(settings.axis_shift)
    turn_i = 6 if settings.start_angle else None  # the second laser's start angle (radians)
    shift_i = n_par - 2 if settings.axis_shift else None  # the axis moved across itself (scan units)
    e_axis = np.stack(tangent_basis(axis))
    turned_angle = [np.radians(r.angle) for r in rays]

    def turn_of(p):
        return float(np.degrees(p[turn_i])) if turn_i is not None else 0.0

    def axis_moves(p, k):
        """(I - R(-angle)) e for the two directions e across the axis, per point of laser k: what
        moving the axis by e does to its object-frame points (c + e kept, X - c - e turned)."""
        a = turned_angle[k] + (np.radians(turn_of(p)) if k == 1 else 0.0)
        out = []
        for e in e_axis:
            rot = to_object_frame(np.broadcast_to(tt.center + e, (len(a), 3)), np.degrees(a), tt) - tt.center
            out.append(e - rot)
        return np.stack(out, axis=1)  # (points, 2, 3)

    def clouds(p):
        cl = [r.points(*m.plane(p[3 * k:3 * k + 3])) for k, (r, m) in enumerate(zip(rays, models))]
        if turn_i is not None:
            cl[1] = turn_about_axis(cl[1], turn_of(p), scan)
        if shift_i is not None:
            cl = [c + np.einsum("j,njc->nc", p[shift_i:shift_i + 2], axis_moves(p, k)) for k, c in enumerate(cl)]
        return cl

    along_axis = 1.0  # set below: how much the search stretches distances along the axis
    reach = 2.0 * spacing  # set per stage: how far the correspondences reach

    def stretched(x):
        return x + (along_axis - 1.0) * np.outer(x @ axis, axis)

    def pairs(cl):
        """(k: the cloud the residual point is in, its index, the other cloud's neighbours, their
        weights, normal). The other laser's surface at a point is a quadratic fitted to its
        NEIGHBOURS nearest points, searched with distances along the axis stretched so they come
        from several stripes (each stripe runs about along the axis; nearest neighbours alone lie
        on one); the fit's value at the point is a weighted mean of the neighbours (weights from the
        fit's pseudo-inverse, summing to 1), so the residual stays linear in the points. A tangent
        plane alone errs by the curvature x (distance to the next stripe)^2 / 2: 0.1 mm at 4 mm
        from a stripe on a 80 mm radius. Each laser's normals come from its own points (the two
        surfaces apart, a normal from both would lean across the gap)."""
        eyes = [r.origin_obj for r in rays]
        if turn_i is not None:
            eyes[1] = turn_about_axis(eyes[1], turn_of(p_now), scan)
        own = [cloudmod.oriented_normals(c, e, k=16, radius=1.5 * spacing) for c, e in zip(cl, eyes)]
        out = []
        for k in (0, 1):
            other = cl[1 - k]
            # the nearest point within reach, then its neighbours within the sampling scale
            d0, _ = cKDTree(other).query(cl[k], distance_upper_bound=reach)
            d, j = cKDTree(stretched(other)).query(stretched(cl[k]), k=NEIGHBOURS,
                                                   distance_upper_bound=(reach + 2.0 * spacing) * along_axis, workers=-1)
            full = np.isfinite(d).all(axis=1) & np.isfinite(d0)
            idx, nbr = np.flatnonzero(full), j[full]
            n = own[1 - k][nbr].mean(axis=1)
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            w, good = quadratic_weights(other[nbr] - cl[k][idx][:, None, :], n, reach + 2.0 * spacing)
            out.append((k, idx[good], nbr[good], w[good], n[good]))
        return out

    def gaps(p, links):
        cl = clouds(p)
        return np.concatenate([np.einsum("ij,ij->i", cl[k][i] - (w[:, None, :] @ cl[1 - k][nbr])[:, 0, :], n)
                               for k, i, nbr, w, n in links])

    def residuals(p, links, weight, target):
        # and a pull: a weak one towards no correction (the coarse alignment's turn), which holds
        # what the gap cannot see (a symmetric object's free directions) and shrinks the observable
        # parameters by well under 1 %; a strong one holds a stage's fixed parameters where they are
        return np.concatenate([gaps(p, links), weight * (p - target) / x_scale])

    def jacobian(p, links, weight, target):
        """d residuals / d p: each point moves along its ray with its own laser's three parameters
        (derivatives of the ray parameter by forward differences, a cheap ray-plane step each);
        the second laser's points turn about the axis with its start angle."""
        cl = clouds(p)
        deriv = []  # per laser: (points, n_par params, 3 coordinates)
        for k, (r, m) in enumerate(zip(rays, models)):
            q = p[3 * k:3 * k + 3]

            def on_plane(x):  # the laser's points for plane parameters x, turned (the axis' move adds a constant)
                pts = r.points(*m.plane(x))
                return turn_about_axis(pts, turn_of(p), scan) if k == 1 and turn_i is not None else pts
            base = on_plane(q)
            cols = []
            for j in range(3):
                h = np.zeros(3)
                h[j] = 1e-6 * x_scale[3 * k + j]
                cols.append((on_plane(q + h) - base) / h[j])
            full = np.zeros((len(cl[k]), n_par, 3))
            full[:, 3 * k:3 * k + 3] = np.stack(cols, axis=1)
            if k == 1 and turn_i is not None:  # d/dt of the turn by -t about the axis: -axis x (X - c)
                full[:, turn_i] = -np.cross(axis, cl[k] - tt.center)
            if shift_i is not None:
                full[:, shift_i:shift_i + 2] = axis_moves(p, k)
            deriv.append(full)
        rows = []
        for k, i, nbr, w, n in links:
            own_d = (deriv[k][i] @ n[:, :, None])[..., 0]
            mixed = (w[:, None, :] @ deriv[1 - k][nbr].reshape(len(i), w.shape[1], 3 * n_par))[:, 0, :]
            other_d = (mixed.reshape(len(i), n_par, 3) @ n[:, :, None])[..., 0]
            rows.append(own_d - other_d)
        return np.concatenate([*rows, np.diag(weight / x_scale)])

    along = min(cloudmod.mean_spacing(points[s]) for s in sel)
    # the fit's sample (MAX_POINTS a laser) of a dense scan is sparser than its stripes: the scale of
    # the neighbourhoods is the sample's
    spacing = max(spacing, along)
    along_axis = max(1.0, spacing / max(along, 1e-12))
    p_prior = np.zeros(n_par)
    if turn_i is not None:
        p_prior[turn_i] = np.radians(turn0)
    p = p_now = p_prior.copy()
    # parameter scales: a tilt of 1 mrad moves points about 1 mrad x the object's size, a shift
    # moves them by itself, a turn of 1 mrad about the axis moves them about 1 mrad x the radius
    x_scale = np.concatenate([np.tile([1e-3, 1e-3, 1e-3 * size], 2), [1e-3] * (turn_i is not None),
                              [1e-3 * size] * (2 * (shift_i is not None))])
    # the search, coarse to fine: from a few times the median gap the coarse alignment left down
    # to the sampling scale, halving
    finest = 2.0 * spacing
    start = 3.0 * (max(coarse["gap_turned"], coarse["gap_before"]) if coarse else
                   median_tangent_gap(points[sel[1]], points[sel[0]], normals[sel[0]], 0.05 * size))
    reach = max(finest, start) if np.isfinite(start) else finest
    links = pairs(clouds(p))
    n_pairs = sum(len(i) for _, i, _, _, _ in links)
    if n_pairs < MIN_POINTS:
        return Estimate(note=f"the two lasers' clouds overlap at only {n_pairs} points (at least {MIN_POINTS}), "
                             f"within {reach * MM_PER_UNIT.get(scan.units, 1.0):.3g} mm"
                             + (f" after the coarse alignment (a turn of {turn0:.2f} deg about the axis)" if coarse else ""),
                        coarse=coarse)
    zero = np.zeros(n_par)  # the gap before any correction, also the coarse alignment's turn
    before = float(np.median(np.abs(gaps(zero, pairs(clouds(zero)) if turn0 else links))))
    # the pull: a unit step (1 mrad) costs as much as a gap of PRIOR x the spacing along a stripe at every pair
    weight = PRIOR * along * np.sqrt(n_pairs)
    lo = np.concatenate([np.tile([-2 * np.radians(MAX_TILT_DEG)] * 2 + [-2 * MAX_SHIFT_MM / MM_PER_UNIT.get(scan.units, 1000.0)], 2),
                         [-np.radians(2 * settings.max_start_angle_deg)] * (turn_i is not None),
                         [-2 * MAX_AXIS_SHIFT_MM / MM_PER_UNIT.get(scan.units, 1000.0)] * (2 * (shift_i is not None))])
    bounds = (lo, -lo)
    def solve(p, free, reach_from):
        """Least squares over the `free` parameters (the others held where they are), its
        correspondences' reach coarse to fine: from reach_from, halved each stage down to `finest`.
        Returns (p, links)."""
        nonlocal reach, p_now
        wvec = weight * np.where(free, 1.0, HELD)
        target = np.where(free, p_prior, p)
        reach = max(finest, reach_from)
        for _stage in range(MAX_STAGES):
            last = reach <= finest
            links = pairs(clouds(p))
            for _ in range(OUTER_ITERATIONS):
                fit = least_squares(residuals, np.clip(p, lo, -lo), jac=jacobian, args=(links, wvec, target),
                                    loss="huber", f_scale=max(along, 0.0 if last else reach / 4.0, 1e-12),
                                    x_scale=x_scale, method="trf", bounds=bounds)
                step = np.abs(fit.x - p) / x_scale
                p = p_now = fit.x
                links = pairs(clouds(p))
                if step.max() < 1e-3:
                    break
            if last:
                break
            reach = max(finest, reach / 2.0)
        return p, links

    planes = np.arange(n_par) < 6
    mm = MM_PER_UNIT.get(scan.units, 1000.0)

    def trusted_gap(p):
        """(within the limits, the median gap between the clouds: nearest point's tangent plane,
        both ways, within 5 % of L) of a candidate."""
        cl = clouds(p)
        tilts = [plane_change(m.laser, m.laser_at(p[3 * k:3 * k + 3]), m.q0)[0] for k, m in enumerate(models)]
        within = max(tilts) <= MAX_TILT_DEG and np.abs(p[[2, 5]]).max() * mm <= MAX_SHIFT_MM and (
            shift_i is None or np.linalg.norm(p[shift_i:shift_i + 2]) * mm <= MAX_AXIS_SHIFT_MM)
        g = np.median([median_tangent_gap(cl[k], cl[1 - k], normals[sel[1 - k]], 0.05 * size) for k in (0, 1)])
        return bool(within), float(g)

    # the planes (the turn and the axis held where they start)
    candidates = [solve(p, planes, start)]
    if n_par > 6:  # and, for passes of their own: the turn and the axis (the planes held), then the planes
        rigid = solve(p, ~planes, start)
        candidates += [rigid, solve(rigid[0], planes, finest)]
    judged = [trusted_gap(c[0]) for c in candidates]
    best = min(range(len(candidates)), key=lambda i: (not judged[i][0], judged[i][1]))
    p, links = candidates[best]
    after = float(np.median(np.abs(gaps(p, links))))
    fits = []
    for k, m in enumerate(models):
        new = m.laser_at(p[3 * k:3 * k + 3])
        tilt, shift = plane_change(m.laser, new, m.q0)
        fits.append(PlaneFit(m.laser.id, m.laser, new, tilt, shift))
    turns = {ids[1]: turn_of(p)} if turn_i is not None else {}
    moved = (e_axis.T @ p[shift_i:shift_i + 2]) if shift_i is not None else None
    return Estimate(fits, before, after, int(sum(len(i) for _, i, _, _, _ in links)), start_angle_deg=turns,
                    coarse=coarse, axis_shift=moved)


def quadratic_weights(rel: np.ndarray, normals: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Weights (n, K) giving, as a weighted mean of K neighbours (`rel`: their positions relative to
    the query point, (n, K, 3)), the value at the query point of the quadratic height field over the
    tangent plane of `normals` fitted to them; and which fits are sound (well-conditioned, not
    amplifying noise beyond MAX_WEIGHT_NORM: an extrapolation past the neighbours)."""
    t1 = np.cross(normals, np.array([0.0, 0.0, 1.0]))
    weak = np.linalg.norm(t1, axis=1) < 1e-3
    t1[weak] = np.cross(normals[weak], np.array([1.0, 0.0, 0.0]))
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normals, t1)
    u = np.einsum("nkj,nj->nk", rel, t1) / scale
    v = np.einsum("nkj,nj->nk", rel, t2) / scale
    a = np.stack([np.ones_like(u), u, v, u * u, u * v, v * v], axis=2)  # (n, K, 6)
    ata = a.transpose(0, 2, 1) @ a
    ev = np.linalg.eigvalsh(ata)  # ascending
    sound = ev[:, 0] > 1e-6 * ev[:, -1]  # (a condition number of a below 1000)
    w = np.zeros(u.shape)
    if sound.any():  # least-squares value at the query point: e0^T (A^T A)^-1 A^T h
        e0 = np.zeros((int(sound.sum()), 6, 1))
        e0[:, 0, 0] = 1.0
        w[sound] = (a[sound] @ np.linalg.solve(ata[sound], e0))[..., 0]
    sound &= np.sum(w * w, axis=1) <= MAX_WEIGHT_NORM
    return w, sound


def judge(est: Estimate, gap_before: float, gap_after: float, units: str) -> tuple[bool, str, str | None]:
    """(apply, why, warning) for an estimate and the median surface gaps it gives (scan units)."""
    mm = MM_PER_UNIT.get(units, 1000.0)
    tilt = max(p.tilt_deg for p in est.planes)
    shift_mm = max(abs(p.shift) for p in est.planes) * mm
    size = f"largest correction {tilt:.3f} deg tilt, {shift_mm:.3f} mm shift"
    axis_mm = float(np.linalg.norm(est.axis_shift)) * mm if est.axis_shift is not None else 0.0
    passes = "".join(f"; laser {k}'s pass started {v:.2f} deg further" for k, v in est.start_angle_deg.items())
    passes += f"; turntable axis moved {axis_mm:.3f} mm" if est.axis_shift is not None else ""
    size += passes
    if axis_mm > MAX_AXIS_SHIFT_MM:
        return False, f"not applied: {size}: the axis' move exceeds {MAX_AXIS_SHIFT_MM:g} mm", (
            f"the two-laser self-calibration asks for a {size}, more than it trusts ({MAX_AXIS_SHIFT_MM:g} mm): the "
            "turntable calibration is wrong; recalibrate the scanner")
    if tilt > MAX_TILT_DEG or shift_mm > MAX_SHIFT_MM:
        return False, f"not applied: {size} exceeds {MAX_TILT_DEG:g} deg / {MAX_SHIFT_MM:g} mm", (
            f"the two-laser self-calibration asks for a {size}, more than it trusts ({MAX_TILT_DEG:g} deg, "
            f"{MAX_SHIFT_MM:g} mm): the laser calibration is wrong; recalibrate the lasers")
    if not gap_after <= APPLY_RATIO * gap_before:
        return False, (f"not applied: the median gap between the lasers' surfaces goes from {gap_before * mm:.4g} to "
                       f"{gap_after * mm:.4g} mm, not below {APPLY_RATIO:g} x (the planes already agree)"), None
    warning = None
    if tilt > WARN_TILT_DEG or shift_mm > WARN_SHIFT_MM or axis_mm > WARN_SHIFT_MM:
        warning = (f"the two-laser self-calibration corrected the laser planes by up to {tilt:.3f} deg and "
                   f"{shift_mm:.3f} mm{passes} (median gap {gap_before * mm:.4g} -> {gap_after * mm:.4g} mm): the "
                   "scanner's calibration is off; recalibrate the lasers and the turntable")
    return True, f"applied: {size}; median gap {gap_before * mm:.4g} -> {gap_after * mm:.4g} mm", warning


def retriangulate(points: np.ndarray, laser_id: np.ndarray, angle_deg: np.ndarray, scan: Scan, lasers: list,
                  start_angle_deg: dict | None = None, axis_shift: np.ndarray | None = None) -> np.ndarray:
    """The cloud's points triangulated again from their stripe pixels with other laser planes, a
    laser's frames at `start_angle_deg` (laser id -> offset) more than recorded, and the turntable
    axis moved across itself by `axis_shift` (an Estimate's corrections)."""
    out = np.array(points, float, copy=True)
    start_angle_deg = start_angle_deg or {}
    for laser in lasers:
        s = np.flatnonzero(laser_id == laser.id)
        if len(s):
            u, v = stripe_pixels(points[s], angle_deg[s], scan)
            out[s] = turn_about_axis(Rays(u, v, angle_deg[s], scan).points(laser.point, laser.normal),
                                     start_angle_deg.get(laser.id, 0.0), scan)
            if axis_shift is not None:
                total = np.asarray(angle_deg[s], float) + start_angle_deg.get(laser.id, 0.0)
                c = np.asarray(scan.turntable.center, float)
                out[s] += axis_shift - (to_object_frame(np.broadcast_to(c + axis_shift, (len(s), 3)), total,
                                                        scan.turntable) - c)
    return out


def turned_viewpoints(viewpoints: np.ndarray, laser_id: np.ndarray, start_angle_deg: dict, scan: Scan) -> np.ndarray:
    """The points' viewpoints (the camera in the object frame) with their lasers' start angles."""
    out = np.array(viewpoints, float, copy=True)
    for lid, turn in (start_angle_deg or {}).items():
        s = laser_id == lid
        out[s] = turn_about_axis(out[s], turn, scan)
    return out


def blob(radius: float = 0.08, resolution: int = 40):
    """A smooth, asymmetric, convex-ish test object (no surface of revolution, no flat faces: every
    plane parameter shows in the gap): a sphere whose radius varies with direction."""
    import open3d as o3d
    from .mesh_io import TriMesh
    m = TriMesh.from_open3d(o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=resolution))
    d = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    x, y, z = d.T
    r = radius * (1.0 + 0.18 * x * y + 0.12 * z * x + 0.1 * (x ** 2 - 0.6 * z ** 2) + 0.08 * y ** 3)
    return TriMesh(d * r[:, None], m.faces)
