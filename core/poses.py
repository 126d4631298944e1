"""Pose planning for multi-pose scans: how the object is put on the turntable for each pass.

A pose is what a person does: turn the object (on its side, upside down...), put it down resting
on its lowest point, centred on the axis, at a slightly random heading. The nominal rotation is
what they know ("I turned it upside down"); the random in-plane turn and the exact placement are
not known to the reconstruction (the simulation records the true pose in scan.json for
evaluation only).

`--poses` syntax: `1`, `2` (the second upside down), `3` (then on its side), `auto` (each next pose
is the candidate rotation that makes the most of the still unscannable surface scannable, or, when
none adds enough, that sees well the most surface seen so far only at a grazing angle; a candidate
whose overlap with the first pose could not be registered is skipped; up to 3 poses), or a
comma-separated list of the rotations of the poses after the first, each a sequence of axis-angle
terms applied left to right about the turntable's axes, e.g. `x180` or `x90,y90z45`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .mesh_io import TriMesh

MAX_POSES = 3
IN_PLANE_TURN_DEG = 10.0  # the random heading of each later pose is uniform in +- this
FIXED_PLANS = {1: [], 2: ["x180"], 3: ["x180", "x90"]}
# auto: candidate rotations, as a person would put the object down (sides, upside down, tilted)
AUTO_CANDIDATES = ("x180", "x90", "x-90", "y90", "y-90", "x45", "x-45", "y45", "y-45", "x135", "x-135", "y135", "y-135")
AUTO_MIN_GAIN_PCT = 0.25  # stop when the best candidate adds less than this (percent of the area)
AUTO_SAMPLES = 20_000
# auto: a candidate is skipped when the surface both it and the first pose scan holds less than
# this share of the whole surface's point-to-plane constraint on some motion (`overlap_share`): the
# registration could not fix that motion (a 12 mm plaque upside down: they share its walls only,
# which leave the slide along them free, share 0; every other candidate of the 13 objects measured
# 0.001-0.72)
AUTO_MIN_OVERLAP_SHARE = 1e-4
# auto: a point counts as well seen when the camera and the laser see it at more than this cosine
# from grazing; the detector loses the stripe before the scannable model's limit (MIN_COS 0.05): the
# plaque's bottom missed in its turned pose is seen at a camera cosine of 0.08-0.39 (10th-90th
# percentile, median 0.14), the rest of that face at 0.33-0.92; the vase's neck missed at a laser
# cosine of 0.13 at the median. When no candidate adds AUTO_MIN_GAIN_PCT of scannable surface, the
# next pose is the one that sees the most surface well that so far is seen only at a grazing angle
AUTO_WELL_SEEN_COS = 0.2

_TERM = re.compile(r"([xyzXYZ])([+-]?\d+(?:\.\d+)?)")


@dataclass(frozen=True)
class Pose:
    index: int
    label: str  # the nominal rotation as written ("identity", "x180", ...)
    nominal: np.ndarray  # 3x3 rotation applied to the object as loaded (what the person knows)
    placement: np.ndarray  # 4x4: object as loaded -> this pose on the turntable (true, with turn and shift)
    turn_deg: float  # the random in-plane turn (true, unknown to registration)

    def scan_info(self) -> dict:
        """What scan.json records as the operator's knowledge (source.pose)."""
        return {"index": self.index, "label": self.label, "nominal_rotation": self.nominal.tolist()}


def rotation_from_label(label: str, where: str = "--poses") -> np.ndarray:
    """3x3 rotation of a label such as 'x180' or 'x90z-30' (terms applied left to right)."""
    from scipy.spatial.transform import Rotation
    text = label.strip()
    if text.lower() in ("", "identity", "i", "0"):
        return np.eye(3)
    terms = _TERM.findall(text)
    if not terms or "".join(a + b for a, b in terms) != text:
        raise InputError(f"rotation '{label}' not understood: expected axis-angle terms such as x180, y90 or x90z45",
                         where)
    r = np.eye(3)
    for axis, deg in terms:
        r = Rotation.from_euler(axis.lower(), float(deg), degrees=True).as_matrix() @ r
    return r


def rz(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])


def placement(vertices: np.ndarray, rotation: np.ndarray, turn_deg: float = 0.0) -> np.ndarray:
    """4x4: rotate (nominal, then the in-plane turn), then rest on z = 0 centred on the axis
    (bounding-box centre; the rule of rig_geometry.place_on_turntable and the Blender rig)."""
    r = rz(turn_deg) @ rotation
    v = vertices @ r.T
    lo, hi = v.min(axis=0), v.max(axis=0)
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = -np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    return m


def parse_spec(spec) -> str | list[str]:
    """'auto', or the list of rotation labels of the poses after the first."""
    text = str(spec).strip()
    if text.lower() == "auto":
        return "auto"
    if text.isdigit():
        n = int(text)
        if n not in FIXED_PLANS:
            raise InputError(f"--poses {n}: expected 1, 2, 3, auto or a list of rotations such as x180,x90", "--poses")
        return list(FIXED_PLANS[n])
    labels = [t.strip() for t in text.split(",") if t.strip()]
    if len(labels) + 1 > MAX_POSES:
        raise InputError(f"--poses '{spec}': {len(labels) + 1} poses, at most {MAX_POSES}", "--poses")
    for lab in labels:
        rotation_from_label(lab)
    return labels


def plan_poses(mesh: TriMesh, spec, seed: int = 0, coverage=None) -> list[Pose]:
    """The poses for `spec` (see the module doc). `coverage(placed_mesh, points, normals)` -> bool per
    point, scannable in one pose placed as given (needed by 'auto'; core.scannable.pose_coverage)."""
    labels = parse_spec(spec)
    rng = np.random.default_rng(seed)
    v = mesh.vertices
    poses = [Pose(0, "identity", np.eye(3), placement(v, np.eye(3)), 0.0)]
    if labels != "auto":
        for lab in labels:
            turn = float(rng.uniform(-IN_PLANE_TURN_DEG, IN_PLANE_TURN_DEG))
            r = rotation_from_label(lab)
            poses.append(Pose(len(poses), lab, r, placement(v, r, turn), turn))
        return poses
    if coverage is None:
        raise ValueError("plan_poses('auto') needs a coverage function")
    from .evaluate import sample_faces_with_normals
    from .scannable import outward
    pts, nrm = sample_faces_with_normals(mesh, AUTO_SAMPLES, seed)
    nrm = outward(mesh) * nrm
    seen = coverage(*_placed(mesh, pts, nrm, poses[0].placement))
    well = coverage(*_placed(mesh, pts, nrm, poses[0].placement), min_cos=AUTO_WELL_SEEN_COS)
    first, whole = seen.copy(), constraint(pts, nrm, np.ones(len(pts), bool))
    while len(poses) < MAX_POSES and not well.all():
        turn = float(rng.uniform(-IN_PLANE_TURN_DEG, IN_PLANE_TURN_DEG))
        cands = []
        for lab in AUTO_CANDIDATES:
            r = rotation_from_label(lab)
            m = placement(v, r, turn)
            placed = _placed(mesh, pts, nrm, m)
            here = coverage(*placed)
            if overlap_share(constraint(pts, nrm, first & here), whole) < AUTO_MIN_OVERLAP_SHARE:
                continue  # it could not be registered onto the first pose
            cands.append((lab, r, m, placed, here))
        # the most still unscannable surface made scannable; when none adds enough, the most surface
        # seen so far only at a grazing angle seen well (first of equals: the order above)
        best = max(cands, key=lambda c: (c[4] & ~seen).sum(), default=None)
        if best is not None and 100.0 * (best[4] & ~seen).mean() >= AUTO_MIN_GAIN_PCT:
            lab, r, m, placed, here = best
            good = coverage(*placed, min_cos=AUTO_WELL_SEEN_COS)
        else:
            scored = [(c, coverage(*c[3], min_cos=AUTO_WELL_SEEN_COS)) for c in cands]
            pick = max(scored, key=lambda x: (x[1] & ~well).sum(), default=None)
            if pick is None or 100.0 * (pick[1] & ~well).mean() < AUTO_MIN_GAIN_PCT:
                break
            (lab, r, m, placed, here), good = pick
        seen |= here
        well |= good
        poses.append(Pose(len(poses), lab, r, m, turn))
    return poses


def constraint(points: np.ndarray, normals: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """6x6 point-to-plane information (J^T J, J = [(p - c) / L x n, n]; c the centroid and L the
    longest axis of all the points) of the selected samples: how much they hold each small motion."""
    c, L = points.mean(axis=0), float(np.ptp(points, axis=0).max()) or 1.0
    j = np.concatenate([np.cross((points[sel] - c) / L, normals[sel]), normals[sel]], axis=1)
    return j.T @ j


def overlap_share(part: np.ndarray, whole: np.ndarray) -> float:
    """The smallest share of the whole surface's constraint that `part` keeps on any motion the
    whole surface constrains (the smallest generalized eigenvalue of (part, whole) there, 0..1):
    0 when the part leaves a motion free; a motion the whole leaves free (a turn about a body of
    revolution's axis: a symmetry, its alignments equivalent) does not count."""
    d, vec = np.linalg.eigh(whole)
    held = d > 1e-9 * d.max()
    w = vec[:, held] / np.sqrt(d[held])
    return float(np.linalg.eigvalsh(w.T @ part @ w)[0])


def _placed(mesh: TriMesh, pts, nrm, m):
    tr = lambda x: x @ m[:3, :3].T + m[:3, 3]  # noqa: E731
    return TriMesh(tr(mesh.vertices), mesh.faces), tr(pts), nrm @ m[:3, :3].T


def truth_pose(poses: list[Pose], k: int) -> np.ndarray:
    """4x4 from the first pose's frame (truth.ply) to pose k's frame (scan.json truth.pose)."""
    return poses[k].placement @ np.linalg.inv(poses[0].placement)


def nominal_transform(nominal_k: np.ndarray, nominal_ref: np.ndarray) -> np.ndarray:
    """The rotation a person knows from pose k's frame to the reference pose's frame."""
    return nominal_ref @ nominal_k.T


def check_pose_dirs(out_dir, n: int) -> None:
    """Refuse an output holding scan_NN/ folders beyond the n planned poses (from an earlier scan
    with more poses): reconstruction would merge them."""
    from pathlib import Path
    extra = sorted(p.name for p in Path(out_dir).glob("scan_*") if p.is_dir() and p.name[5:].isdigit()
                   and int(p.name[5:]) >= n)
    if extra:
        raise InputError(f"holds {', '.join(extra)} from an earlier scan with more poses than the {n} planned "
                         "now: choose a new --out (or remove them)", out_dir)


def check_pose_index(pose: int | None, n: int) -> None:
    """`scan --pose K` names one of the n planned poses."""
    if pose is not None and not 0 <= pose < n:
        raise InputError(f"pose {pose}: this scan has {n} pose(s), numbered 0 to {n - 1}", "--pose")
