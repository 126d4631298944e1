"""Surface meshing of the cleaned cloud. Selectable by name (`reconstruct.mesher`)."""

from __future__ import annotations

import threading

import numpy as np
from scipy.spatial import cKDTree

from .mesh_io import TriMesh

MESHERS = ("poisson", "delaunay", "alpha", "ball_pivoting", "grid")


def poisson(points, normals, depth: int = 9, trim: float = 1.5, spacing=None, pool=None) -> TriMesh:
    """Open3D screened Poisson on oriented normals, trimmed by distance from the measured points.

    Vertices farther than `trim` x the sampling distance from every measured point are removed
    with their faces (Poisson closes holes with invented surface; trimming by distance keeps only
    what was measured, unlike density-quantile trimming, which also eats measured thin areas).
    `spacing` is a number, or a function of vertex positions giving the local sampling distance
    (on a turntable the gap between stripes grows with the distance from the axis); it is also
    given the index of each vertex's nearest measured point (`nearest=`). `pool` (core.workers):
    where the two halves of a large cloud are solved (poisson_surface), while this process builds
    the trim's k-d tree.
    """
    solve = poisson_surface(points, normals, depth, pool, wait=False)
    tree = cKDTree(points)
    if spacing is None:
        from .cloud import mean_spacing
        spacing = mean_spacing(points)
    mesh = solve()
    dist, nearest = tree.query(mesh.vertices, k=1, workers=-1)
    local = spacing(mesh.vertices, nearest=nearest) if callable(spacing) else spacing
    return remove_vertices(mesh, dist > trim * np.maximum(local, 1e-12))


# With a pool (core.workers), a cloud of at least this many points is solved in two halves
# (poisson_surface), each with a margin of this many finest cells of the other half's points: on
# Suzanne's 3 poses (`make bench`, depth 8) the welded surface lies within 0.19 cells of the one
# solve at the 99th percentile, and each half costs 58 % of the whole (2 x 2.45 s against 4.2 s one
# after the other; 2.45-2.6 s side by side, the two cores sharing the memory). A margin of 8 cells
# saved 0.2 s but cost the bird bath 0.05 points of backward accuracy.
SPLIT_MIN_POINTS = 100_000
SPLIT_MARGIN_CELLS = 16
_QUIET = threading.Lock()
FULL_DEPTH = 5  # PoissonRecon's octree is complete to this depth: a cut on its cells' faces crosses no leaf


def poisson_grid(points, depth: int) -> tuple[np.ndarray, float]:
    """Open3D's Poisson octree for these points: the corner of its bounding cube (centred on the
    points' bounding box, its side the box's largest side x 1.1) and the edge of its finest cell."""
    cell = poisson_cell(points, depth)
    return 0.5 * (points.min(axis=0) + points.max(axis=0)) - 0.5 * cell * 2 ** int(depth), cell


def poisson_surface(points, normals, depth: int, pool=None, wait: bool = True):
    """Open3D's screened Poisson surface of oriented points, untrimmed; one thread: bit-reproducible
    output (threaded Poisson differs run to run).

    With a `pool` (core.workers: two worker processes, or threads where processes cannot be
    forked), a cloud of SPLIT_MIN_POINTS points or more is cut in two across its longest side, on a
    face of the octree's cells, and each half (with SPLIT_MARGIN_CELLS cells of the other's points)
    solved there on the whole cloud's octree (its bounding box kept by two points without a normal,
    which Poisson skips); each half keeps the triangles of its side's cells, and the two are welded
    along the cut (_weld). Processes and threads give the same mesh (in threads the halves take
    turns: Open3D's Poisson holds the GIL); without a pool, one solve of the whole. With `wait`
    False, returns a function that waits for the mesh."""
    points, normals = np.asarray(points, float), np.asarray(normals, float)
    if pool is None or len(points) < SPLIT_MIN_POINTS:
        mesh = _solve(points, normals, depth)
        return (lambda: mesh) if not wait else mesh
    origin, cell = poisson_grid(points, depth)
    ax = int(np.argmax(np.ptp(points, axis=0)))
    block = 2 ** max(0, int(depth) - FULL_DEPTH)
    k = int(round((np.median(points[:, ax]) - origin[ax]) / cell / block)) * block
    cut = origin[ax] + k * cell
    box = np.array([points.min(axis=0), points.max(axis=0)])
    halves = [points[:, ax] < cut + SPLIT_MARGIN_CELLS * cell, points[:, ax] >= cut - SPLIT_MARGIN_CELLS * cell]
    if min(int(h.sum()) for h in halves) < SPLIT_MIN_POINTS // 4:  # a lopsided cloud: one solve
        mesh = _solve(points, normals, depth)
        return (lambda: mesh) if not wait else mesh
    jobs = [pool.submit(_solve, points[h], normals[h], depth, box) for h in halves]

    def joined():
        kept = []
        for side, m in enumerate(j.result() for j in jobs):
            c = np.floor((m.vertices[m.faces].mean(axis=1)[:, ax] - origin[ax]) / cell)
            kept.append(TriMesh(m.vertices, m.faces[(c < k) if side == 0 else (c >= k)]))
        return _weld(kept[0], kept[1], ax, cut, cell, origin)
    return joined if not wait else joined()


def _solve(points, normals, depth: int, box=None) -> TriMesh:
    """One Open3D screened Poisson solve, one thread. `box`: two corners of the bounding box to
    solve in, added as points without a normal (Poisson skips them as samples; its warning about
    them is kept off stderr)."""
    import os
    import open3d as o3d
    if box is not None:
        points, normals = np.concatenate([points, box]), np.concatenate([normals, np.zeros((len(box), 3))])
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.normals = o3d.utility.Vector3dVector(normals)
    with _QUIET:  # one solve at a time in a process (Open3D's holds the GIL anyway): one stderr to restore
        saved = None
        if box is not None:
            import sys
            sys.stderr.flush()
            saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 2)
            os.close(null)
        try:
            m, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=depth, linear_fit=False,
                                                                             n_threads=1)
        finally:
            if saved is not None:
                os.dup2(saved, 2)
                os.close(saved)
    return TriMesh.from_open3d(m)


def _weld(a: TriMesh, b: TriMesh, ax: int, cut: float, cell: float, origin=None) -> TriMesh:
    """Two halves of a surface cut on the plane x[ax] = cut (poisson_surface) as one mesh: each
    vertex of b's on the plane is replaced by a's vertex on the same edge of the octree's cells
    (_edge_keys), placed midway between the two. Near a cell corner that lies on the surface the
    halves may cross neighbouring edges (the corner's value on the other side of the iso-value):
    there the vertices follow the order along the cut, each next to a welded one taking the one
    next to its partner (_follow). Unused vertices are dropped."""
    def on_cut(m):
        used = np.unique(m.faces.ravel())
        return used[np.abs(m.vertices[used, ax] - cut) < 1e-3 * cell]
    sa, sb = on_cut(a), on_cut(b)
    va, vb = a.vertices.copy(), b.vertices
    remap = np.arange(len(vb)) + len(va)
    if len(sa) and len(sb):
        plane = [i for i in range(3) if i != ax]
        o = np.zeros(3) if origin is None else np.asarray(origin, float)
        ka, kb = (_edge_keys((v[:, plane] - o[plane]) / cell) for v in (va[sa], vb[sb]))
        pos = {k: int(i) for i, k in zip(sa, ka)}
        match = {pos[k]: int(i) for i, k in zip(sb, kb) if k in pos}  # a's vertex -> b's
        _follow(match, _cut_neighbours(a.faces, sa), _cut_neighbours(b.faces, sb))
        if match:
            ia, ib = np.array(list(match.keys()), np.int64), np.array(list(match.values()), np.int64)
            va[ia] = 0.5 * (va[ia] + vb[ib])
            remap[ib] = ia
    mesh = TriMesh(np.concatenate([va, vb]), np.concatenate([a.faces, remap[b.faces]]))
    return remove_vertices(mesh, np.zeros(len(mesh.vertices), bool))


def _cut_neighbours(faces: np.ndarray, on_cut: np.ndarray) -> dict:
    """Each vertex on the cut: its neighbours along the cut (the open edges between two of them;
    an edge lies only in faces that hold both its ends, so only those faces are looked at)."""
    flag = np.zeros(int(faces.max()) + 1, bool)
    flag[on_cut] = True
    f = faces[flag[faces].sum(axis=1) >= 2]
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    e = e[flag[e].all(axis=1)]
    key, count = np.unique(e[:, 0] * (int(faces.max()) + 1) + e[:, 1], return_counts=True)
    out: dict = {}
    for i, j in zip(*np.divmod(key[count == 1], int(faces.max()) + 1)):
        out.setdefault(int(i), []).append(int(j))
        out.setdefault(int(j), []).append(int(i))
    return out


def _follow(match: dict, near_a: dict, near_b: dict) -> None:
    """Weld the vertices left unmatched along the cut (in place): a's vertex next to a welded one
    takes the one b's partner has next to it, when that is the only one left there."""
    done_b = set(match.values())
    grew = True
    while grew:
        grew = False
        for u in sorted(set(near_a) - set(match)):
            for w in near_a[u]:
                if w not in match:
                    continue
                free = [x for x in near_b.get(match[w], []) if x not in done_b]
                if len(free) == 1:
                    match[u] = free[0]
                    done_b.add(free[0])
                    grew = True
                    break


def _edge_keys(uv: np.ndarray) -> list:
    """The edge of the cells' grid (unit cells) each point of a plane lies on, from its two
    coordinates: the whole one (the line) and the cell along it: (which, line, cell)."""
    near = np.abs(uv - np.round(uv))
    which = (near[:, 1] < near[:, 0]).astype(int)  # 0: on a line u = whole; 1: v = whole
    line = np.round(uv[np.arange(len(uv)), which]).astype(np.int64)
    along = np.floor(uv[np.arange(len(uv)), 1 - which]).astype(np.int64)
    return list(zip(which.tolist(), line.tolist(), along.tolist()))


def poisson_cell(points, depth: int) -> float:
    """The edge of Open3D's finest Poisson octree cell for these points: the bounding cube's largest
    side x 1.1 (its `scale`) / 2^depth."""
    points = np.asarray(points, float)
    return 1.1 * float(np.ptp(points, axis=0).max()) / 2 ** int(depth) if len(points) else 0.0


def delaunay(points, alpha: float = 0.0) -> TriMesh:
    """The 2020 report's mesher: PyVista delaunay_3d (alpha 0 = convex hull) and its outer surface."""
    import pyvista as pv
    vol = pv.PolyData(np.asarray(points, float)).delaunay_3d(alpha=alpha)
    surf = vol.extract_surface(algorithm=None).triangulate()
    faces = surf.faces.reshape(-1, 4)[:, 1:] if surf.n_cells else np.zeros((0, 3), np.int64)
    return TriMesh(np.asarray(surf.points, float), faces.astype(np.int64))


def alpha_shape(points, alpha: float) -> TriMesh:
    """Open3D alpha shape: the surface of the Delaunay tetrahedra whose circumradius is below alpha."""
    import open3d as o3d
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return TriMesh.from_open3d(o3d.geometry.TriangleMesh.create_from_point_cloud_alpha_shape(pc, alpha))


def ball_pivoting(points, normals, radii) -> TriMesh:
    """Open3D ball pivoting with the given ball radii (needs oriented normals)."""
    import open3d as o3d
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.normals = o3d.utility.Vector3dVector(normals)
    m = o3d.geometry.TriangleMesh.create_from_point_cloud_ball_pivoting(pc, o3d.utility.DoubleVector(list(radii)))
    return TriMesh.from_open3d(m)


def grid_mesh(points, frame, row, frame_order, row_step: int, wrap: bool, max_edge) -> TriMesh:
    """A range-image mesh per scan: stripe points indexed by (frame, image row) are joined to their
    neighbours in the next row and the next frame, like pixels of a depth image. Only measured
    points become vertices; triangles with an edge longer than max_edge (a number or a function of
    position) are dropped, so depth jumps and occlusions stay open.
    """
    pos = {f: i for i, f in enumerate(frame_order)}
    fi = np.array([pos[f] for f in frame]) if len(frame) else np.zeros(0, int)
    ri = np.asarray(row) // max(1, row_step)
    nf, nr = len(frame_order), int(ri.max()) + 2 if len(ri) else 1
    grid = np.full((nf + 1, nr), -1, np.int64)
    grid[fi, ri] = np.arange(len(points))  # one point per cell (the last detected wins)
    if wrap:
        grid[nf] = grid[0]
    a, b = grid[:-1, :-1], grid[:-1, 1:]  # (f, r), (f, r+1)
    c, d = grid[1:, :-1], grid[1:, 1:]  # (f+1, r), (f+1, r+1)
    tris = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    tris = tris[(tris >= 0).all(axis=1)]
    if len(tris):
        p = np.asarray(points)
        edges = np.stack([np.linalg.norm(p[tris[:, i]] - p[tris[:, (i + 1) % 3]], axis=1) for i in range(3)], 1)
        limit = max_edge(p[tris].mean(axis=1)) if callable(max_edge) else max_edge
        tris = tris[edges.max(axis=1) <= limit]
    used = np.zeros(len(points), bool)
    used[tris.ravel()] = True
    remap = np.cumsum(used) - 1
    return TriMesh(np.asarray(points)[used], remap[tris].astype(np.int64))


def remove_vertices(mesh: TriMesh, drop: np.ndarray) -> TriMesh:
    """Remove flagged vertices and every face using one; reindex."""
    keep_face = ~drop[mesh.faces].any(axis=1)
    faces = mesh.faces[keep_face]
    used = np.zeros(len(mesh.vertices), bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return TriMesh(mesh.vertices[used], remap[faces])


def build_mesh(points, normals, settings: dict, spacing=None, grid=None, support=None, pool=None) -> TriMesh:
    """The mesher a preset names. `spacing` is the cloud's sampling distance (a number or a
    function of position); `grid` is (frame, row, frame_order, row_step, wrap) for the grid mesher;
    `support` (points, normals) along the stripes between sparse samples (cloud.along_stripes) joins
    Poisson's input (after `points`: the `nearest=` indices a callable spacing gets count them so),
    so its trim counts them as measured too. `pool`: where Poisson may solve (poisson_surface)."""
    name = settings.get("mesher", "poisson")
    if name == "poisson" and support is not None and len(support[0]):
        points, normals = np.concatenate([points, support[0]]), np.concatenate([normals, support[1]])
    if name == "poisson":
        return poisson(points, normals, depth=int(settings.get("poisson_depth", 9)),
                       trim=float(settings.get("poisson_trim", 1.5)), spacing=spacing, pool=pool)
    scale = float(np.median(spacing(points))) if callable(spacing) else float(spacing or 0.0)
    if name == "alpha":
        return alpha_shape(points, float(settings.get("alpha", 4.0)) * scale)
    if name == "ball_pivoting":
        return ball_pivoting(points, normals, [f * scale for f in (1.5, 3.0, 6.0)])
    if name == "grid":
        if grid is None:
            raise ValueError("the grid mesher needs the frame and row of every point")
        k = float(settings.get("grid_max_edge", 4.0))
        edge = (lambda x: k * spacing(x)) if callable(spacing) else k * scale
        return grid_mesh(points, *grid, max_edge=edge)
    if name == "delaunay":
        return delaunay(points, alpha=float(settings.get("delaunay_alpha", 0.0)))
    raise ValueError(f"unknown mesher {name!r}; expected one of {MESHERS}")
