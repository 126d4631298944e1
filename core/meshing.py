"""Surface meshing of the cleaned cloud. Selectable by name (`reconstruct.mesher`)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .mesh_io import TriMesh

MESHERS = ("poisson", "delaunay", "alpha", "ball_pivoting", "grid")


def poisson(points, normals, depth: int = 9, trim: float = 1.5, spacing=None) -> TriMesh:
    """Open3D screened Poisson on oriented normals, trimmed by distance from the measured points.

    Vertices farther than `trim` x the sampling distance from every measured point are removed
    with their faces (Poisson closes holes with invented surface; trimming by distance keeps only
    what was measured, unlike density-quantile trimming, which also eats measured thin areas).
    `spacing` is a number, or a function of vertex positions giving the local sampling distance
    (on a turntable the gap between stripes grows with the distance from the axis); it is also
    given the index of each vertex's nearest measured point (`nearest=`).
    """
    import open3d as o3d
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.normals = o3d.utility.Vector3dVector(normals)
    # one thread: bit-reproducible output (threaded Poisson differs run to run), and no slower on 2 cores
    m, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=depth, linear_fit=False, n_threads=1)
    mesh = TriMesh.from_open3d(m)
    if spacing is None:
        from .cloud import mean_spacing
        spacing = mean_spacing(points)
    dist, nearest = cKDTree(points).query(mesh.vertices, k=1, workers=-1)
    local = spacing(mesh.vertices, nearest=nearest) if callable(spacing) else spacing
    return remove_vertices(mesh, dist > trim * np.maximum(local, 1e-12))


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


def build_mesh(points, normals, settings: dict, spacing=None, grid=None, support=None) -> TriMesh:
    """The mesher a preset names. `spacing` is the cloud's sampling distance (a number or a
    function of position); `grid` is (frame, row, frame_order, row_step, wrap) for the grid mesher;
    `support` (points, normals) along the stripes between sparse samples (cloud.along_stripes) joins
    Poisson's input (after `points`: the `nearest=` indices a callable spacing gets count them so),
    so its trim counts them as measured too."""
    name = settings.get("mesher", "poisson")
    if name == "poisson" and support is not None and len(support[0]):
        points, normals = np.concatenate([points, support[0]]), np.concatenate([normals, support[1]])
    if name == "poisson":
        return poisson(points, normals, depth=int(settings.get("poisson_depth", 9)),
                       trim=float(settings.get("poisson_trim", 1.5)), spacing=spacing)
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
