"""Surface meshing of the cleaned cloud. Selectable by name (`reconstruct.mesher`)."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .mesh_io import TriMesh

MESHERS = ("poisson", "delaunay")


def poisson(points, normals, depth: int = 9, trim: float = 1.5, spacing=None) -> TriMesh:
    """Open3D screened Poisson on oriented normals, trimmed by distance from the measured points.

    Vertices farther than `trim` x the sampling distance from every measured point are removed
    with their faces (Poisson closes holes with invented surface; trimming by distance keeps only
    what was measured, unlike density-quantile trimming, which also eats measured thin areas).
    `spacing` is a number, or a function of vertex positions giving the local sampling distance
    (on a turntable the gap between stripes grows with the distance from the axis).
    """
    import open3d as o3d
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.normals = o3d.utility.Vector3dVector(normals)
    m, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=depth, linear_fit=False)
    mesh = TriMesh.from_open3d(m)
    if spacing is None:
        from .cloud import mean_spacing
        spacing = mean_spacing(points)
    dist, _ = cKDTree(points).query(mesh.vertices, k=1)
    local = spacing(mesh.vertices) if callable(spacing) else spacing
    return remove_vertices(mesh, dist > trim * np.maximum(local, 1e-12))


def delaunay(points, alpha: float = 0.0) -> TriMesh:
    """The 2020 report's mesher: PyVista delaunay_3d (alpha 0 = convex hull) and its outer surface."""
    import pyvista as pv
    vol = pv.PolyData(np.asarray(points, float)).delaunay_3d(alpha=alpha)
    surf = vol.extract_surface(algorithm=None).triangulate()
    faces = surf.faces.reshape(-1, 4)[:, 1:] if surf.n_cells else np.zeros((0, 3), np.int64)
    return TriMesh(np.asarray(surf.points, float), faces.astype(np.int64))


def remove_vertices(mesh: TriMesh, drop: np.ndarray) -> TriMesh:
    """Remove flagged vertices and every face using one; reindex."""
    keep_face = ~drop[mesh.faces].any(axis=1)
    faces = mesh.faces[keep_face]
    used = np.zeros(len(mesh.vertices), bool)
    used[faces.ravel()] = True
    remap = np.cumsum(used) - 1
    return TriMesh(mesh.vertices[used], remap[faces])


def build_mesh(points, normals, settings: dict, spacing=None) -> TriMesh:
    """The mesher a preset names; `spacing` is the cloud's sampling distance (for trimming)."""
    name = settings.get("mesher", "poisson")
    if name == "poisson":
        return poisson(points, normals, depth=int(settings.get("poisson_depth", 9)),
                       trim=float(settings.get("poisson_trim", 1.5)), spacing=spacing)
    if name == "delaunay":
        return delaunay(points, alpha=float(settings.get("delaunay_alpha", 0.0)))
    raise ValueError(f"unknown mesher {name!r}; expected one of {MESHERS}")
