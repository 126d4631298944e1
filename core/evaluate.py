"""Accuracy of a reconstruction against the ground truth (DESIGN.md section 5).

Distances are exact point-to-triangle distances (Open3D's RaycastingScene). The reconstruction is
measured as produced, in the frame of the first pose: never aligned to the truth first.
"""

from __future__ import annotations

import numpy as np

from .mesh_io import TriMesh

ACCURACY_FRACTION = 0.02  # 2 % of the longest axis L (the 2020 report's accuracy threshold)
FAIL_FRACTION = 0.05  # the report fails a mesh with any forward distance above 5 % of L
FSCORE_FRACTIONS = (0.005, 0.01)
# The smallest connected parts of the ground truth that together hold less of its area than this are
# fragments, not parts of the object: scanned meshes carry floating scan debris (the shared bird bath:
# 27 fragments of 3-41 vertices, together 0.27 % of its area and 1.25 % of its vertices, the largest
# 0.083 % of the area, up to 11.7 % of L from the object), which a scanner's clean-up removes as
# outliers by design. Completeness on the scannable surface is counted on the object's parts; the
# fragments are reported apart (accuracy.truth_fragments), and the plain backward accuracy still
# counts every vertex. Together, not each: an object made of many small parts (a figure's separate
# fingers) keeps them, and no more than this share of any truth's area is ever set apart.
OBJECT_PART_AREA_FRACTION = 0.01


def point_to_mesh(points: np.ndarray, mesh: TriMesh) -> np.ndarray:
    """Exact unsigned distance from each point to the nearest triangle of mesh."""
    import open3d as o3d
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    q = o3d.core.Tensor(np.asarray(points, dtype=np.float32))
    return scene.compute_distance(q).numpy().astype(np.float64)


def sample_faces(mesh: TriMesh, n: int, seed: int = 0) -> np.ndarray:
    """n points uniformly distributed over the mesh's area (area-weighted triangle choice)."""
    return _sample_faces(mesh, n, seed)[0]


def sample_faces_with_normals(mesh: TriMesh, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """sample_faces (the same points) and the unit normal of the face each point lies on."""
    pts, f = _sample_faces(mesh, n, seed)
    tri = mesh.vertices[mesh.faces[f]]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return pts, nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-300)


def face_areas(mesh: TriMesh) -> np.ndarray:
    """The area of each face."""
    tri = mesh.vertices[mesh.faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


def _sample_faces(mesh: TriMesh, n: int, seed: int):
    tri = mesh.vertices[mesh.faces]
    area = face_areas(mesh)
    if len(tri) == 0 or area.sum() <= 0:
        return np.zeros((0, 3)), np.zeros(0, np.int64)
    rng = np.random.default_rng(seed)
    f = rng.choice(len(tri), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    w0, w1, w2 = 1 - s, s * (1 - r2), s * r2
    t = tri[f]
    return w0[:, None] * t[:, 0] + w1[:, None] * t[:, 1] + w2[:, None] * t[:, 2], f


def _stats(d: np.ndarray, L: float) -> dict:
    if d.size == 0:
        return {"mean": None, "rms": None, "p95": None, "max": None}
    vals = {"mean": float(d.mean()), "rms": float(np.sqrt((d * d).mean())),
            "p95": float(np.percentile(d, 95)), "max": float(d.max())}
    return {**vals, **{f"{k}_pct_L": 100.0 * v / L for k, v in vals.items()}}


def mesh_components(mesh: TriMesh) -> tuple[int, np.ndarray]:
    """(how many connected parts hold faces, the part of each vertex): faces sharing a vertex are
    one part."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    n, f = len(mesh.vertices), np.asarray(mesh.faces, np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]]]) if len(f) else np.zeros((0, 2), np.int64)
    _, label = connected_components(coo_matrix((np.ones(len(e), bool), (e[:, 0], e[:, 1])), shape=(n, n)),
                                    directed=False)
    return int(np.unique(label[f.ravel()]).size) if len(f) else 0, label


def object_parts(mesh: TriMesh) -> tuple[np.ndarray, dict | None]:
    """(bool per vertex: on a part of the object, the fragments' summary or None). Parts are the
    mesh's connected components (faces sharing a vertex); the smallest of them that together hold
    less than OBJECT_PART_AREA_FRACTION of the area are fragments. Vertices used by no face are not
    on the object. The summary: fragments, vertices, area_pct, largest_area_pct, largest_extent_pct_L,
    farthest_pct_L (a fragment vertex's distance from the object's parts, the farthest)."""
    n, f = len(mesh.vertices), np.asarray(mesh.faces, np.int64)
    if len(f) == 0:
        return np.zeros(n, bool), None
    _, label = mesh_components(mesh)
    count = int(label.max()) + 1
    area = face_areas(mesh)
    share = np.bincount(label[f[:, 0]], area, minlength=count) / max(float(area.sum()), 1e-300)
    used = np.zeros(n, bool)
    used[f.ravel()] = True
    present = np.flatnonzero(np.bincount(label[used], minlength=count) > 0)
    order = present[np.argsort(share[present], kind="stable")]  # smallest first
    small = order[np.cumsum(share[order]) < OBJECT_PART_AREA_FRACTION]
    fragment = np.zeros(count, bool)
    fragment[small] = True
    on = used & ~fragment[label]
    if not small.size:
        return on, None
    from scipy.spatial import cKDTree
    frag = used & ~on
    L = mesh.longest_axis
    lo, hi = np.full((count, 3), np.inf), np.full((count, 3), -np.inf)  # each fragment's bounding box
    np.minimum.at(lo, label[frag], mesh.vertices[frag])
    np.maximum.at(hi, label[frag], mesh.vertices[frag])
    extent = float((hi[small] - lo[small]).max())
    return on, {"fragments": int(small.size), "vertices": int(frag.sum()), "area_pct": float(100.0 * share[small].sum()),
                "largest_area_pct": float(100.0 * share[small].max()), "largest_extent_pct_L": 100.0 * extent / L,
                "farthest_pct_L": 100.0 * float(cKDTree(mesh.vertices[on]).query(mesh.vertices[frag])[0].max()) / L}


def distances(truth: TriMesh, recon: TriMesh) -> tuple[np.ndarray, np.ndarray]:
    """(forward, backward): each reconstructed vertex's distance to the truth surface, each truth
    vertex's to the reconstruction (inf when it has no faces)."""
    fwd = point_to_mesh(recon.vertices, truth) if len(recon.faces) else np.zeros(0)
    bwd = point_to_mesh(truth.vertices, recon) if len(recon.faces) else np.full(len(truth.vertices), np.inf)
    return fwd, bwd


def evaluate(truth: TriMesh, recon: TriMesh, scannable: np.ndarray | None = None,
             face_samples: int = 100_000, dist: tuple[np.ndarray, np.ndarray] | None = None) -> dict:
    """Forward/backward/total accuracy and the distance statistics both ways.

    forward: reconstructed vertices to the truth surface; backward: truth vertices to the
    reconstructed surface. `forward_faces_pct` measures forward on `face_samples` points spread
    over the reconstruction's faces too (a mesh whose vertices sit on the truth can still have
    faces that cut across a concavity). `scannable` (bool per truth vertex) adds backward on the
    scannable surface only, counted on the object's parts (object_parts: the truth's floating
    fragments are reported apart, in `truth_fragments`). `dist`: `distances(truth, recon)` when the
    caller has them already.
    """
    L = truth.longest_axis
    tol = ACCURACY_FRACTION * L
    fwd, bwd = dist if dist is not None else distances(truth, recon)
    pct = lambda d, t: float(100.0 * np.mean(d <= t)) if d.size else 0.0  # noqa: E731
    forward, backward = pct(fwd, tol), pct(bwd, tol)
    out = {
        "longest_axis": L,
        "threshold": tol,
        "forward_pct": forward,
        "backward_pct": backward,
        "total_pct": 0.5 * (forward + backward),
        "passes_report_rule": bool(forward >= 90.0 and fwd.size and fwd.max() <= FAIL_FRACTION * L),
        "forward": _stats(fwd, L),
        "backward": _stats(bwd[np.isfinite(bwd)], L),
        "chamfer": float(fwd.mean() + bwd.mean()) if fwd.size else None,
        "n_recon_vertices": int(len(recon.vertices)),
        "n_recon_faces": int(len(recon.faces)),
        "n_truth_vertices": int(len(truth.vertices)),
    }
    if face_samples and len(recon.faces):
        fs = point_to_mesh(sample_faces(recon, face_samples), truth)
        out["forward_faces_pct"] = pct(fs, tol)
        out["forward_faces"] = _stats(fs, L)
    for f in FSCORE_FRACTIONS:
        p, r = pct(fwd, f * L), pct(bwd, f * L)
        key = f"{100 * f:g}".replace(".", "_")
        out[f"precision_{key}pct"] = p
        out[f"recall_{key}pct"] = r
        out[f"fscore_{key}pct"] = 2 * p * r / (p + r) if p + r > 0 else 0.0
    if scannable is not None and scannable.any():
        part, fragments = object_parts(truth)
        counted = scannable & part
        if not counted.any():
            counted = scannable
        out["backward_scannable_pct"] = pct(bwd[counted], tol)
        out["scannable_fraction_pct"] = float(100.0 * scannable.mean())
        for f in FSCORE_FRACTIONS:
            out[f"recall_scannable_{100 * f:g}pct".replace(".", "_")] = pct(bwd[counted], f * L)
        if fragments is not None:  # the truth's floating fragments: apart, and the figure with them
            seen = scannable & ~part
            out["truth_fragments"] = {**fragments, "scannable_vertices": int(seen.sum()),
                                      "backward_scannable_pct": pct(bwd[seen], tol) if seen.any() else None,
                                      "backward_scannable_with_fragments_pct": pct(bwd[scannable], tol)}
    return out
