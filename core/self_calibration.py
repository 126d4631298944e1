"""Two-laser self-calibration: a small correction of the laser planes, from the scan itself.

Two lasers of one turntable pass light the same surface, each object point once per turn by each
laser, at turntable angles about the angle between the two sheets apart. With a wrong plane a laser
places its points along the camera rays, off the surface; the two lasers' surfaces then lie apart
("mesh inside mesh"). The correction minimises the gap between the laser-0 and the laser-1 cloud
over both planes' parameters, re-triangulating the detected stripe pixels with the corrected
planes (the pixels are recovered exactly by projecting each point back into the frame that saw it).

What is observable. The camera and the turntable axis are held fixed; each plane gets three
parameters (two tilts of its normal about a reference point on the sheet, one shift along the
normal): six in all.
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
OUTER_ITERATIONS = 10  # correspondences recomputed with the corrected clouds
PRIOR = 1e-3  # the pull towards no correction (estimate)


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


def estimate(points: np.ndarray, normals: np.ndarray, laser_id: np.ndarray, angle_deg: np.ndarray, scan: Scan,
             spacing: float, trusted: np.ndarray | None = None, seed: int = 0) -> Estimate:
    """The plane correction of a two-laser pass from its cleaned cloud (object frame, oriented
    normals, the laser and the turntable angle of each point; `trusted`: points to fit, e.g. not
    from stripe runs cut by an edge). `spacing`: the cloud's sampling scale, which bounds the
    correspondences (a point farther than a few scales from the other laser's surface is not on it)."""
    from scipy.optimize import least_squares
    ids = [int(i) for i in np.unique(laser_id)]
    if len(ids) != 2:
        return Estimate(note=f"needs two lasers' points in one pass, found laser(s) {ids}")
    ok = np.ones(len(points), bool) if trusted is None else np.asarray(trusted, bool)
    sel = [np.flatnonzero((laser_id == i) & ok) for i in ids]
    if min(len(s) for s in sel) < MIN_POINTS:
        return Estimate(note=f"too few points per laser ({[len(s) for s in sel]}, at least {MIN_POINTS})")
    sel = [s[_sample(len(s), MAX_POINTS, seed + k)] for k, s in enumerate(sel)]
    rays, models = [], []
    for i, s in zip(ids, sel):
        u, v = stripe_pixels(points[s], angle_deg[s], scan)
        rays.append(Rays(u, v, angle_deg[s], scan))
        # the reference point: where the plane crosses the turntable axis at the laser's mean height
        tt = scan.turntable
        h = float(np.median((points[s] - tt.center) @ tt.axis))
        models.append(PlaneModel(scan.laser(i), tt.center + h * tt.axis))
    reach = 2.0 * spacing  # the other laser's stripes are at most a frame step away

    def clouds(p):
        return [r.points(*m.plane(p[3 * k:3 * k + 3])) for k, (r, m) in enumerate(zip(rays, models))]

    axis = np.asarray(scan.turntable.axis, float) / np.linalg.norm(scan.turntable.axis)
    along_axis = 1.0  # set below: how much the search stretches distances along the axis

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
        own = [cloudmod.oriented_normals(c, r.origin_obj, k=16, radius=1.5 * spacing) for c, r in zip(cl, rays)]
        out = []
        for k in (0, 1):
            other = cl[1 - k]
            d, j = cKDTree(stretched(other)).query(stretched(cl[k]), k=NEIGHBOURS, distance_upper_bound=reach * along_axis,
                                                   workers=-1)
            full = np.isfinite(d).all(axis=1)
            idx, nbr = np.flatnonzero(full), j[full]
            n = own[1 - k][nbr].mean(axis=1)
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            w, good = quadratic_weights(other[nbr] - cl[k][idx][:, None, :], n, reach)
            out.append((k, idx[good], nbr[good], w[good], n[good]))
        return out

    def gaps(p, links):
        cl = clouds(p)
        return np.concatenate([np.einsum("ij,ij->i", cl[k][i] - (w[:, None, :] @ cl[1 - k][nbr])[:, 0, :], n)
                               for k, i, nbr, w, n in links])

    def residuals(p, links, weight):
        # and a weak pull towards no correction, which holds what the gap cannot see (a symmetric
        # object's free directions) and shrinks the observable parameters by well under 1 %
        return np.concatenate([gaps(p, links), weight * p / x_scale])

    def jacobian(p, links, weight):
        """d residuals / d p: each point moves along its ray with its own laser's three parameters
        (derivatives of the ray parameter by forward differences, a cheap ray-plane step each)."""
        cl = clouds(p)
        deriv = []  # per laser: (points, 3 params, 3 coordinates)
        for k, (r, m) in enumerate(zip(rays, models)):
            q = p[3 * k:3 * k + 3]
            cols = []
            for j in range(3):
                h = np.zeros(3)
                h[j] = 1e-6 * x_scale[3 * k + j]
                cols.append((r.points(*m.plane(q + h)) - cl[k]) / h[j])
            deriv.append(np.stack(cols, axis=1))
        rows = []
        for k, i, nbr, w, n in links:
            jac = np.zeros((len(i), 6))
            jac[:, 3 * k:3 * k + 3] = (deriv[k][i] @ n[:, :, None])[..., 0]
            mixed = (w[:, None, :] @ deriv[1 - k][nbr].reshape(len(i), w.shape[1], 9))[:, 0, :].reshape(len(i), 3, 3)
            jac[:, 3 * (1 - k):3 * (1 - k) + 3] = -(mixed @ n[:, :, None])[..., 0]
            rows.append(jac)
        return np.concatenate([*rows, np.diag(weight / x_scale)])

    along = min(cloudmod.mean_spacing(points[s]) for s in sel)
    along_axis = max(1.0, spacing / max(along, 1e-12))
    p = np.zeros(6)
    links = pairs(clouds(p))
    n_pairs = sum(len(i) for _, i, _, _, _ in links)
    if n_pairs < MIN_POINTS:
        return Estimate(note=f"the two lasers' clouds overlap at only {n_pairs} points (at least {MIN_POINTS})")
    before = float(np.median(np.abs(gaps(p, links))))
    # parameter scales: a tilt of 1 mrad moves points about 1 mrad x the object's size, a shift
    # moves them by itself: the solver's steps are taken in these units
    size = float(np.ptp(points, axis=0).max())
    x_scale = np.tile([1e-3, 1e-3, 1e-3 * size], 2)
    # the pull: a unit step (1 mrad) costs as much as a gap of PRIOR x the spacing along a stripe at every pair
    weight = PRIOR * along * np.sqrt(n_pairs)
    for _ in range(OUTER_ITERATIONS):
        fit = least_squares(residuals, p, jac=jacobian, args=(links, weight), loss="huber", f_scale=max(along, 1e-12),
                            x_scale=x_scale, method="trf")
        step = np.abs(fit.x - p) / x_scale
        p = fit.x
        links = pairs(clouds(p))
        if step.max() < 1e-3:
            break
    after = float(np.median(np.abs(gaps(p, links))))
    fits = []
    for k, m in enumerate(models):
        new = m.laser_at(p[3 * k:3 * k + 3])
        tilt, shift = plane_change(m.laser, new, m.q0)
        fits.append(PlaneFit(m.laser.id, m.laser, new, tilt, shift))
    return Estimate(fits, before, after, int(sum(len(i) for _, i, _, _, _ in links)))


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
    if tilt > MAX_TILT_DEG or shift_mm > MAX_SHIFT_MM:
        return False, f"not applied: {size} exceeds {MAX_TILT_DEG:g} deg / {MAX_SHIFT_MM:g} mm", (
            f"the two-laser self-calibration asks for a {size}, more than it trusts ({MAX_TILT_DEG:g} deg, "
            f"{MAX_SHIFT_MM:g} mm): the laser calibration is wrong; recalibrate the lasers")
    if not gap_after <= APPLY_RATIO * gap_before:
        return False, (f"not applied: the median gap between the lasers' surfaces goes from {gap_before * mm:.4g} to "
                       f"{gap_after * mm:.4g} mm, not below {APPLY_RATIO:g} x (the planes already agree)"), None
    warning = None
    if tilt > WARN_TILT_DEG or shift_mm > WARN_SHIFT_MM:
        warning = (f"the two-laser self-calibration corrected the laser planes by up to {tilt:.3f} deg and "
                   f"{shift_mm:.3f} mm (median gap {gap_before * mm:.4g} -> {gap_after * mm:.4g} mm): the laser "
                   "calibration is off; recalibrate the lasers")
    return True, f"applied: {size}; median gap {gap_before * mm:.4g} -> {gap_after * mm:.4g} mm", warning


def retriangulate(points: np.ndarray, laser_id: np.ndarray, angle_deg: np.ndarray, scan: Scan, lasers: list) -> np.ndarray:
    """The cloud's points triangulated again from their stripe pixels with other laser planes."""
    out = np.array(points, float, copy=True)
    for laser in lasers:
        s = np.flatnonzero(laser_id == laser.id)
        if len(s):
            u, v = stripe_pixels(points[s], angle_deg[s], scan)
            out[s] = Rays(u, v, angle_deg[s], scan).points(laser.point, laser.normal)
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
