"""Registration of the poses of a multi-pose scan into the first pose's frame, validated.

- Hypotheses: from the nominal pose (what the person knows, e.g. "upside down"; the unknown in-plane
  turn is covered by a few headings about the turntable axis, the unknown placement by matching
  bounding-box centres), or, with no prior, FPFH features (Open3D) matched in feature space and a
  RANSAC over correspondence triples (numpy, seeded: the same seed gives the same hypotheses).
- Refinement: multi-scale point-to-plane ICP (Gauss-Newton on scipy k-d tree correspondences,
  single-threaded and so bit-reproducible; Open3D's registration_icp sums in threads).
- Validation: fitness (overlap), inlier RMSE, and the consistency of the refined hypotheses: two that
  differ by more than AMBIGUOUS_DEG yet fit about as well make the alignment AMBIGUOUS. Ambiguous or
  failed poses are left out of the merge (or the run stops, `strict`).
- Three or more poses: an Open3D pose graph (edges to the reference certain, edges between the other
  poses uncertain loop closures), globally optimised with Levenberg-Marquardt.
- register_poses_report2020: the 2020 report's registration for the report-2020 baseline (Open3D's
  FPFH + RANSAC + ICP tutorial recipe, not validated), none of the above.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

# scales as fractions of the reference cloud's longest axis L: (voxel, correspondence distance,
# most iterations, the rotation step in radians under which ICP has converged). The coarser levels
# only bring the finer ones into their basin (converged to 0.006 degrees); the finest starts from the
# previous level's estimate: the right alignment converges there in 3-6 iterations (bench
# workload), a wrong hypothesis slides for 25 and more.
ICP_LEVELS = ((0.04, 0.12, 40, 1e-4), (0.02, 0.06, 40, 1e-4), (0.01, 0.03, 40, 1e-4), (0.004, 0.012, 12, 1e-5))
FINAL_DISTANCE = 0.012  # fitness and RMSE are measured at this distance (fraction of L)
MIN_FITNESS = 0.25
MAX_RMSE = 0.003  # fraction of L (point-to-plane)
AMBIGUOUS_DEG = 5.0  # hypotheses farther apart than this are distinct
AMBIGUOUS_FITNESS = 0.9  # a distinct runner-up with at least this fraction of the best fitness...
AMBIGUOUS_RMSE = 1.25  # ...and at most this multiple of its RMSE (or this much more, as a
AMBIGUOUS_RMSE_SLACK = 0.0005  # fraction of L: both at the noise level) makes the alignment ambiguous
# a hypothesis whose fitness one level before the finest is under this fraction of the best one's is
# not refined at the finest level (it cannot become the best, nor ambiguous: AMBIGUOUS_FITNESS)
PRUNE_FITNESS = 0.75
PAIR_THREADS = 2
NOMINAL_HEADINGS_DEG = (0.0, -20.0, 20.0, -40.0, 40.0)
FPFH_VOXEL = 0.03
RANSAC_SAMPLES = 20_000
RANSAC_HYPOTHESES = 6


@dataclass
class PoseCloud:
    points: np.ndarray
    normals: np.ndarray
    _down: dict = field(default_factory=dict, repr=False, compare=False)

    def down(self, voxel: float) -> tuple[np.ndarray, np.ndarray]:
        """voxel_down of this cloud, computed once per voxel size (every pair and the pose graph
        use the same levels of the reference cloud)."""
        if voxel not in self._down:
            self._down[voxel] = voxel_down(self.points, self.normals, voxel)
        return self._down[voxel]


@dataclass
class Alignment:
    transform: np.ndarray  # 4x4: source pose frame -> reference frame
    fitness: float
    rmse: float
    method: str
    status: str  # ok, ambiguous, failed, reference
    message: str = ""
    hypotheses: list = field(default_factory=list)  # refined distinct hypotheses, best first

    def as_dict(self, L: float) -> dict:
        return {"status": self.status, "method": self.method, "fitness": self.fitness, "rmse": self.rmse,
                "rmse_pct_L": 100.0 * self.rmse / L if L else None, "message": self.message,
                "transform": self.transform.tolist(), "hypotheses": self.hypotheses}


def longest_axis(points: np.ndarray) -> float:
    return float(np.ptp(points, axis=0).max()) if len(points) else 0.0


def apply(m: np.ndarray, x: np.ndarray) -> np.ndarray:
    return x @ m[:3, :3].T + m[:3, 3]


def rotation_angle_deg(r: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(r[:3, :3]) - 1) / 2, -1.0, 1.0))))


def voxel_down(points: np.ndarray, normals: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """Mean point and mean (renormalised) normal per occupied voxel, in voxel order (deterministic)."""
    cell = np.floor(points / voxel).astype(np.int64)
    cell -= cell.min(axis=0)
    span = cell.max(axis=0) + 1
    key = (cell[:, 0] * span[1] + cell[:, 1]) * span[2] + cell[:, 2]  # lexicographic order of the cells
    _, inv, counts = np.unique(key, return_inverse=True, return_counts=True)
    p = np.stack([np.bincount(inv, points[:, c]) for c in range(3)], 1) / counts[:, None]
    n = np.stack([np.bincount(inv, normals[:, c]) for c in range(3)], 1)
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return p, n


def _exp(w: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    return Rotation.from_rotvec(w).as_matrix()


def _workers(n: int) -> int:
    """k-d tree query threads: all cores for a large query (each point's answer is computed alone,
    so the result is the same), one for a small one (starting threads costs more than it saves)."""
    return -1 if n > 20_000 else 1


def icp(src: np.ndarray, tgt: np.ndarray, tgt_n: np.ndarray, init: np.ndarray, max_dist: float,
        iterations: int = 40, tree: cKDTree | None = None, tol: float = 1e-5) -> np.ndarray:
    """Point-to-plane ICP (Gauss-Newton, linearised rotation) of src onto (tgt, tgt_n) from init,
    until a step turns by less than `tol` radians (and moves by less than tol x max_dist / 0.01)."""
    tree = tree or cKDTree(tgt)
    m = init.copy()
    for _ in range(iterations):
        p = apply(m, src)
        d, j = tree.query(p, distance_upper_bound=max_dist, workers=_workers(len(p)))
        ok = np.isfinite(d)
        if ok.sum() < 6:
            break
        p, q, n = p[ok], tgt[j[ok]], tgt_n[j[ok]]
        r = np.einsum("ij,ij->i", p - q, n)
        jac = np.concatenate([np.cross(p, n), n], axis=1)
        # Gauss-Newton step from the 6x6 normal equations (as Open3D's point-to-plane estimation)
        x = np.linalg.lstsq(jac.T @ jac, -(jac.T @ r), rcond=None)[0]
        step = np.eye(4)
        step[:3, :3] = _exp(x[:3])
        step[:3, 3] = x[3:]
        m = step @ m
        if np.linalg.norm(x[:3]) < tol and np.linalg.norm(x[3:]) < tol * max_dist / 0.01:
            break
    return m


def fit_quality(src: np.ndarray, tree: cKDTree, tgt_n: np.ndarray, m: np.ndarray, max_dist: float) -> tuple[float, float]:
    """(fitness: fraction of src points with a target point within max_dist; RMSE of their distances
    to the target's tangent planes: point-to-plane, so it does not grow with the stripe spacing)."""
    p = apply(m, src)
    d, j = tree.query(p, distance_upper_bound=max_dist, workers=_workers(len(p)))
    ok = np.isfinite(d)
    if not ok.any():
        return 0.0, float("inf")
    r = np.einsum("ij,ij->i", p[ok] - tree.data[j[ok]], tgt_n[j[ok]])
    return float(ok.mean()), float(np.sqrt(np.mean(r * r)))


class Refiner:
    """Multi-scale ICP onto one target, its downsampled levels and k-d trees built once."""

    def __init__(self, src: PoseCloud, tgt: PoseCloud, L: float):
        self.L = L
        self.levels = []
        for voxel, dist, iterations, tol in ICP_LEVELS:
            s, _ = src.down(voxel * L)
            t, tn = tgt.down(voxel * L)
            self.levels.append((s, t, tn, cKDTree(t), dist * L, iterations, tol))
        self.final_src, _, self.final_n, self.final_tree, _, _, _ = self.levels[-1]

    def refine(self, init: np.ndarray, levels: slice = slice(None)) -> tuple[np.ndarray, float, float]:
        m = init
        for s, t, tn, tree, dist, iterations, tol in self.levels[levels]:
            m = icp(s, t, tn, m, dist, iterations, tree=tree, tol=tol)
        fit, rmse = fit_quality(self.final_src, self.final_tree, self.final_n, m, FINAL_DISTANCE * self.L)
        return m, fit, rmse


def centre_shift(src: np.ndarray, tgt: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """4x4 of `rot` with the translation that matches the bounding-box centres."""
    r = src @ rot.T
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = 0.5 * (tgt.min(0) + tgt.max(0)) - 0.5 * (r.min(0) + r.max(0))
    return m


def nominal_hypotheses(src: PoseCloud, tgt: PoseCloud, nominal: np.ndarray, axis=(0.0, 0.0, 1.0)) -> list:
    """Initial guesses from the nominal rotation: a few headings about the turntable axis (the turn
    the person did not control), bounding-box centres matched."""
    from .triangulate import rotation_about_axis
    return [centre_shift(src.points, tgt.points, rotation_about_axis(h, np.asarray(axis)) @ nominal)
            for h in NOMINAL_HEADINGS_DEG]


def fpfh(points: np.ndarray, normals: np.ndarray, voxel: float) -> np.ndarray:
    import open3d as o3d
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.normals = o3d.utility.Vector3dVector(normals)
    f = o3d.pipelines.registration.compute_fpfh_feature(pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
    return np.asarray(f.data).T.copy()


def kabsch_batch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(M, 4, 4) rigid transforms taking point triples a[i] (M, 3, 3) onto b[i] (least squares)."""
    ca, cb = a.mean(1, keepdims=True), b.mean(1, keepdims=True)
    h = np.einsum("mki,mkj->mij", a - ca, b - cb)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("mij,mjk->mik", vt.transpose(0, 2, 1), u.transpose(0, 2, 1))))
    dm = np.tile(np.eye(3), (len(a), 1, 1))
    dm[:, 2, 2] = d
    r = np.einsum("mij,mjk,mkl->mil", vt.transpose(0, 2, 1), dm, u.transpose(0, 2, 1))
    out = np.tile(np.eye(4), (len(a), 1, 1))
    out[:, :3, :3] = r
    out[:, :3, 3] = cb[:, 0] - np.einsum("mij,mj->mi", r, ca[:, 0])
    return out


def ransac_hypotheses(src: PoseCloud, tgt: PoseCloud, L: float, seed: int = 0) -> list:
    """Distinct transforms with the most feature-correspondence inliers (FPFH + seeded RANSAC)."""
    voxel = FPFH_VOXEL * L
    s, sn = voxel_down(src.points, src.normals, voxel)
    t, tn = voxel_down(tgt.points, tgt.normals, voxel)
    fs, ft = fpfh(s, sn, voxel), fpfh(t, tn, voxel)
    _, j = cKDTree(ft).query(fs)
    _, back = cKDTree(fs).query(ft)
    mutual = back[j] == np.arange(len(s))
    a, b = s[mutual], t[j[mutual]]
    if len(a) < 3:
        return []
    rng = np.random.default_rng(seed)
    tri = rng.integers(0, len(a), size=(RANSAC_SAMPLES, 3))
    pa, pb = a[tri], b[tri]
    # edge-length check (as Open3D's CorrespondenceCheckerBasedOnEdgeLength, 0.9)
    ea = np.linalg.norm(pa - np.roll(pa, 1, axis=1), axis=2)
    eb = np.linalg.norm(pb - np.roll(pb, 1, axis=1), axis=2)
    good = (np.minimum(ea, eb) >= 0.9 * np.maximum(ea, eb)).all(1) & (ea > 2 * voxel).all(1)
    if not good.any():
        return []
    ms = kabsch_batch(pa[good], pb[good])
    inl = np.zeros(len(ms), np.int64)
    for i0 in range(0, len(ms), 512):  # inliers among all correspondences, in chunks
        chunk = ms[i0:i0 + 512]
        moved = np.einsum("mij,nj->mni", chunk[:, :3, :3], a) + chunk[:, None, :3, 3]
        inl[i0:i0 + 512] = (np.linalg.norm(moved - b[None], axis=2) < 1.5 * voxel).sum(1)
    order = np.argsort(-inl, kind="stable")
    picked = []
    for i in order:
        if len(picked) >= RANSAC_HYPOTHESES or inl[i] < 3:
            break
        if all(rotation_angle_deg(ms[i][:3, :3].T @ p[:3, :3]) > AMBIGUOUS_DEG for p in picked):
            picked.append(ms[i])
    return picked


def symmetry_probes(m: np.ndarray, tgt: PoseCloud) -> list:
    """`m` followed by a half turn about each principal axis of the target cloud (through its
    centroid). RANSAC on a symmetric object may return only one of its equally good alignments; a
    probe that refines to a distinct alignment fitting as well exposes the ambiguity."""
    from .triangulate import rotation_about_axis
    c = tgt.points.mean(0)
    _, _, axes = np.linalg.svd(tgt.points - c, full_matrices=False)
    probes = []
    for axis in axes:
        flip = np.eye(4)
        flip[:3, :3] = rotation_about_axis(180.0, axis)
        flip[:3, 3] = c - flip[:3, :3] @ c
        probes.append(flip @ m)
    return probes


def register_pair(src: PoseCloud, tgt: PoseCloud, nominal: np.ndarray | None = None, seed: int = 0,
                  L: float | None = None) -> Alignment:
    """src pose -> tgt pose, validated. `nominal`: the known rotation (None: global registration)."""
    L = L or longest_axis(tgt.points)
    refiner = Refiner(src, tgt, L)
    if nominal is not None:
        method, inits = "nominal+icp", nominal_hypotheses(src, tgt, nominal)
    else:
        method, inits = "fpfh-ransac+icp", ransac_hypotheses(src, tgt, L, seed)
    if not inits:
        return Alignment(np.eye(4), 0.0, float("inf"), method, "failed", "no hypothesis: too few feature matches")
    if nominal is None:  # no prior: look for the equally good alignments of a symmetric object
        inits = inits + symmetry_probes(inits[0], tgt)
    # coarse levels for every hypothesis, the fine ones for those that stay distinct
    coarse = []
    for m in (refiner.refine(m, slice(0, 2))[0] for m in inits):
        if all(rotation_angle_deg(m[:3, :3].T @ c[:3, :3]) > AMBIGUOUS_DEG for c in coarse):
            coarse.append(m)
    # the next level for those, the finest only for those that could still be the best or its
    # equal (ambiguity): a hypothesis far below the best's fitness keeps its fit at the level before
    middle = [refiner.refine(m, slice(2, -1)) for m in coarse]
    top = max(h[1] for h in middle)
    refined = sorted((refiner.refine(h[0], slice(-1, None)) if h[1] >= PRUNE_FITNESS * top else h for h in middle),
                     key=lambda h: (-h[1], h[2]))
    distinct = []
    for h in refined:
        if all(rotation_angle_deg(h[0][:3, :3].T @ d[0][:3, :3]) > AMBIGUOUS_DEG for d in distinct):
            distinct.append(h)
    best = distinct[0]
    hyps = [{"fitness": h[1], "rmse_pct_L": 100.0 * h[2] / L,
             "rotation_from_best_deg": rotation_angle_deg(best[0][:3, :3].T @ h[0][:3, :3])} for h in distinct]
    a = Alignment(best[0], best[1], best[2], method, "ok", hypotheses=hyps)
    if best[1] < MIN_FITNESS or best[2] > MAX_RMSE * L:
        a.status = "failed"
        a.message = (f"best fitness {best[1]:.3f} (needs {MIN_FITNESS}) and RMSE {100 * best[2] / L:.3f} % of L "
                     f"(at most {100 * MAX_RMSE} %)")
    elif (len(distinct) > 1 and distinct[1][1] >= AMBIGUOUS_FITNESS * best[1]
          and distinct[1][2] <= max(AMBIGUOUS_RMSE * best[2], best[2] + AMBIGUOUS_RMSE_SLACK * L)):
        a.status = "ambiguous"
        a.message = (f"two alignments {hyps[1]['rotation_from_best_deg']:.1f} degrees apart fit about equally "
                     f"(fitness {best[1]:.3f} vs {distinct[1][1]:.3f}, RMSE {hyps[0]['rmse_pct_L']:.3f} vs "
                     f"{hyps[1]['rmse_pct_L']:.3f} % of L): the overlap does not fix the pose (symmetric object?)")
    return a


REPORT2020_VOXEL = 0.05 / 1.5  # the report's 0.05 voxel on 1-2 m objects: 3.33 % of the longest axis L
REPORT2020_ICP_ITERATIONS = 2000  # the report's cap on ICP iterations


def register_poses_report2020(clouds: list[PoseCloud], seed: int = 0) -> tuple[list, None]:
    """The 2020 report's registration, for the report-2020 baseline: Open3D's global registration
    tutorial recipe (voxel_down_sample, normals radius 2 voxel / 30 neighbours, FPFH radius 5 voxel /
    100 neighbours, registration_ransac_based_on_feature_matching with the tutorial's checkers and
    RANSACConvergenceCriteria(100000, 0.999)), then registration_icp point-to-plane on the full
    clouds at 0.4 voxel, at most 2000 iterations. Each pose k > 0 onto pose 0 (the report does not
    say how it chained three or more poses); nothing is validated or left out, as in the report:
    status 'ok' whatever came out, fitness and inlier RMSE as Open3D's ICP reports them."""
    import open3d as o3d
    reg = o3d.pipelines.registration
    o3d.utility.random.seed(int(seed))
    voxel = REPORT2020_VOXEL * longest_axis(clouds[0].points)

    def prepare(c: PoseCloud):
        full = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(c.points))
        full.normals = o3d.utility.Vector3dVector(c.normals)  # point-to-plane ICP needs the target's normals
        down = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(c.points)).voxel_down_sample(voxel)
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        feature = reg.compute_fpfh_feature(down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
        return full, down, feature

    method = "report2020: fpfh-ransac+icp (open3d)"
    tgt, tgt_down, tgt_f = prepare(clouds[0])
    out = [Alignment(np.eye(4), 1.0, 0.0, "reference", "reference")]
    for c in clouds[1:]:
        src, src_down, src_f = prepare(c)
        coarse = reg.registration_ransac_based_on_feature_matching(
            src_down, tgt_down, src_f, tgt_f, False, 1.5 * voxel, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * voxel)],
            reg.RANSACConvergenceCriteria(100000, 0.999))
        fine = reg.registration_icp(src, tgt, 0.4 * voxel, coarse.transformation, reg.TransformationEstimationPointToPlane(),
                                    reg.ICPConvergenceCriteria(max_iteration=REPORT2020_ICP_ITERATIONS))
        out.append(Alignment(np.asarray(fine.transformation).copy(), float(fine.fitness), float(fine.inlier_rmse), method,
                             "ok", f"not validated (as the report): RANSAC fitness {coarse.fitness:.3f}, "
                                   f"ICP at {0.4 * voxel:.4g} (0.4 voxel, voxel {100 * REPORT2020_VOXEL:.2f} % of L)"))
    return out, None


def information_matrix(src: np.ndarray, tgt: np.ndarray, m: np.ndarray, max_dist: float) -> np.ndarray:
    """6x6 information of an alignment from its correspondences (Open3D's convention: rotation first)."""
    tree = cKDTree(tgt)
    p = apply(m, src)
    d, j = tree.query(p, distance_upper_bound=max_dist)
    q = tgt[j[np.isfinite(d)]]
    g = np.zeros((len(q), 3, 6))
    g[:, 0, 1], g[:, 0, 2], g[:, 1, 0], g[:, 1, 2], g[:, 2, 0], g[:, 2, 1] = q[:, 2], -q[:, 1], -q[:, 2], q[:, 0], q[:, 1], -q[:, 0]
    g[:, :, 3:] = np.eye(3)
    return np.einsum("nki,nkj->ij", g, g)


def register_poses(clouds: list[PoseCloud], nominals: list | None = None, seed: int = 0) -> tuple[list, dict | None]:
    """Every pose into pose 0's frame: [Alignment per pose] (pose 0 'reference') and the pose-graph
    summary (None for fewer than three usable poses). nominals[k]: 3x3 from pose k's frame to pose
    0's (None or a None entry: no prior, global registration)."""
    from concurrent.futures import ThreadPoolExecutor
    L = longest_axis(clouds[0].points)
    out = [Alignment(np.eye(4), 1.0, 0.0, "reference", "reference")]
    for voxel, *_ in ICP_LEVELS:  # the reference's levels once, before the pairs share them
        clouds[0].down(voxel * L)
    with ThreadPoolExecutor(max_workers=PAIR_THREADS) as pool:  # the pairs are independent: two at a time
        pairs = [pool.submit(register_pair, clouds[k], clouds[0], None if nominals is None else nominals[k], seed + k, L)
                 for k in range(1, len(clouds))]
        out += [f.result() for f in pairs]
    ok = [k for k, a in enumerate(out) if a.status in ("ok", "reference")]
    if len(ok) < 3:
        return out, None
    return out, _pose_graph(clouds, out, ok, L)


def _pose_graph(clouds, aligns, ok, L) -> dict:
    import open3d as o3d
    reg = o3d.pipelines.registration
    dist = FINAL_DISTANCE * L
    voxel = ICP_LEVELS[-1][0] * L
    down = {k: clouds[k].down(voxel) for k in ok}
    graph = reg.PoseGraph()
    node = {k: i for i, k in enumerate(ok)}
    for k in ok:
        graph.nodes.append(reg.PoseGraphNode(aligns[k].transform))
    loops = []
    for k in ok[1:]:  # certain edges: pose k -> reference (the validated pairwise alignment)
        graph.edges.append(reg.PoseGraphEdge(node[k], node[0], aligns[k].transform,
                                             information_matrix(down[k][0], down[0][0], aligns[k].transform, dist), uncertain=False))
    for i, j in [(i, j) for i in ok[1:] for j in ok[1:] if i < j]:  # uncertain loop edges i -> j
        init = np.linalg.inv(aligns[j].transform) @ aligns[i].transform
        refiner = Refiner(clouds[i], clouds[j], L)
        m, fit, rmse = refiner.refine(init)
        loops.append({"source": i, "target": j, "fitness": fit, "rmse_pct_L": 100 * rmse / L})
        if fit >= MIN_FITNESS:
            graph.edges.append(reg.PoseGraphEdge(node[i], node[j], m, information_matrix(down[i][0], down[j][0], m, dist),
                                                 uncertain=True))
    option = reg.GlobalOptimizationOption(max_correspondence_distance=dist, edge_prune_threshold=0.25,
                                          preference_loop_closure=1.0, reference_node=0)
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(graph, reg.GlobalOptimizationLevenbergMarquardt(),
                                reg.GlobalOptimizationConvergenceCriteria(), option)
    ref = np.asarray(graph.nodes[0].pose)
    for k in ok[1:]:
        aligns[k].transform = np.linalg.inv(ref) @ np.asarray(graph.nodes[node[k]].pose)
        aligns[k].method += "+posegraph"
    return {"nodes": len(ok), "edges_kept": len(graph.edges), "loop_edges": loops}


def pose_errors(estimate: np.ndarray, truth_src: np.ndarray, truth_ref: np.ndarray, centre: np.ndarray, L: float) -> dict:
    """Rotation error (degrees) and translation error (displacement of the pose's cloud centre, % of
    L) of an estimated src->ref transform against the true poses (truth frame -> each scan frame)."""
    true = truth_ref @ np.linalg.inv(truth_src)
    d = np.linalg.inv(true) @ estimate
    shift = np.linalg.norm(apply(estimate, centre[None])[0] - apply(true, centre[None])[0])
    return {"rotation_error_deg": rotation_angle_deg(d[:3, :3]), "translation_error_pct_L": 100.0 * shift / L}
