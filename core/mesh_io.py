"""Triangle meshes and point clouds on disk (PLY, OBJ, STL, glTF; PCD for clouds), via Open3D."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

MESH_SUFFIXES = (".ply", ".obj", ".stl", ".gltf", ".glb", ".off")


@dataclass
class TriMesh:
    vertices: np.ndarray  # (N, 3) float64
    faces: np.ndarray  # (M, 3) int64

    @property
    def longest_axis(self) -> float:
        ext = self.vertices.max(axis=0) - self.vertices.min(axis=0)
        return float(ext.max())

    def to_open3d(self):
        import open3d as o3d
        return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(self.vertices),
                                         o3d.utility.Vector3iVector(self.faces.astype(np.int32)))

    @staticmethod
    def from_open3d(m) -> "TriMesh":
        return TriMesh(np.asarray(m.vertices, dtype=np.float64), np.asarray(m.triangles, dtype=np.int64))


def read_mesh(path) -> TriMesh:
    path = Path(path)
    if not path.exists():
        raise InputError("mesh file not found", path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(f"unsupported mesh format {path.suffix!r}; expected one of {', '.join(MESH_SUFFIXES)}", path)
    import open3d as o3d
    m = o3d.io.read_triangle_mesh(str(path), enable_post_processing=False)
    mesh = TriMesh.from_open3d(m)
    if mesh.faces.size == 0 or mesh.vertices.size == 0:
        raise InputError(f"mesh has no triangles ({len(mesh.vertices)} vertices, 0 faces): "
                         "expected a surface mesh, not a point cloud or an empty file", path)
    if not np.all(np.isfinite(mesh.vertices)):
        raise InputError("mesh has NaN or infinite vertex coordinates", path)
    return mesh


def _atomic_target(path: Path) -> Path:
    return path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")


def write_mesh(mesh: TriMesh, path) -> Path:
    """Write a mesh atomically (temporary file, then rename); the format follows the suffix."""
    import open3d as o3d
    path = Path(path)
    m = mesh.to_open3d()
    if path.suffix.lower() == ".stl":
        m.compute_triangle_normals()
    tmp = _atomic_target(path)
    if not o3d.io.write_triangle_mesh(str(tmp), m, write_ascii=False, write_vertex_normals=False,
                                      write_vertex_colors=False, write_triangle_uvs=False):
        raise OSError(f"could not write {path}")
    os.replace(tmp, path)
    return path


def write_cloud(points: np.ndarray, path, normals: np.ndarray | None = None) -> Path:
    """Write a point cloud (PLY or PCD) atomically, with normals when given."""
    import open3d as o3d
    path = Path(path)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, float)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, float))
    tmp = _atomic_target(path)
    if not o3d.io.write_point_cloud(str(tmp), pc, write_ascii=False):
        raise OSError(f"could not write {path}")
    os.replace(tmp, path)
    return path
