"""Triangle meshes and point clouds on disk (PLY, OBJ, STL, glTF; PCD for clouds), via Open3D."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError

MESH_SUFFIXES = (".ply", ".obj", ".stl", ".gltf", ".glb", ".off")
# Proper rotations that turn the named axis of a mesh to +Z (Blender's up), like Blender's
# importers' "Up" option: PLY/OBJ/STL carry no up axis, and many scans are +Y-up.
UP_AXES = {
    "+Z": np.eye(3),
    "-Z": np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]]),
    "+Y": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
    "-Y": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
    "+X": np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]]),
    "-X": np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]),
}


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


def set_up_axis(mesh: TriMesh, up: str = "+Z") -> TriMesh:
    """The mesh turned so that its `up` axis (one of UP_AXES) points along +Z."""
    if up not in UP_AXES:
        raise InputError(f"unknown up axis {up!r}; expected one of {', '.join(UP_AXES)}")
    return mesh if up == "+Z" else TriMesh(mesh.vertices @ UP_AXES[up].T, mesh.faces)


def read_mesh(path) -> TriMesh:
    """Read a triangle mesh. Vertices at equal positions are welded (STL and glTF store them per
    face or per normal); glTF's +Y-up is turned to Blender's +Z-up, as Blender's importer does."""
    path = Path(path)
    if not path.exists():
        raise InputError("mesh file not found", path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(f"unsupported mesh format {path.suffix!r}; expected one of {', '.join(MESH_SUFFIXES)}", path)
    import open3d as o3d
    m = o3d.io.read_triangle_mesh(str(path), enable_post_processing=False)
    m.remove_duplicated_vertices()
    mesh = TriMesh.from_open3d(m)
    if path.suffix.lower() in (".gltf", ".glb") and len(mesh.vertices):
        x, y, z = mesh.vertices.T
        mesh = TriMesh(np.stack([x, -z, y], axis=1), mesh.faces)
    if mesh.faces.size == 0 or mesh.vertices.size == 0:
        raise InputError(f"mesh has no triangles ({len(mesh.vertices)} vertices, 0 faces): "
                         "expected a surface mesh, not a point cloud or an empty file", path)
    if not np.all(np.isfinite(mesh.vertices)):
        raise InputError("mesh has NaN or infinite vertex coordinates", path)
    return mesh


def read_face_colors(path) -> np.ndarray | None:
    """The mesh file's own colours as a linear RGB albedo per triangle (the mean of its vertices'
    colours, read as sRGB), in read_mesh's face order; None when the file has no vertex colours."""
    import open3d as o3d
    from .images import srgb_to_linear
    m = o3d.io.read_triangle_mesh(str(path), enable_post_processing=False)
    if not m.has_vertex_colors() or len(m.triangles) == 0:
        return None
    col = srgb_to_linear(np.clip(np.asarray(m.vertex_colors, np.float64), 0.0, 1.0))
    return col[np.asarray(m.triangles)].mean(axis=1).astype(np.float32)


def _atomic_target(path: Path) -> Path:
    return path.with_name(f".{path.stem}.tmp{os.getpid()}{path.suffix}")


def obj_lines(kind: str, values: np.ndarray) -> str:
    """OBJ lines `v x y z` (kind "v": vertex positions) or `f i j k` (kind "f": 0-based faces,
    written 1-based), formatted as Open3D's OBJ writer formats them (C++ streams' default 6
    significant digits, printf's %g): 0.3 s a 110k-vertex mesh against Open3D's 0.35 s, and the
    two halves can be made in two processes (result_dir.write_meshes)."""
    if kind == "v":
        return ("v %g %g %g\n" * len(values)) % tuple(np.asarray(values, np.float64).ravel().tolist())
    return ("f %d %d %d\n" * len(values)) % tuple((np.asarray(values, np.int64) + 1).ravel().tolist())


def write_obj(mesh: TriMesh, path, lines: tuple[str, str] | None = None) -> Path:
    """mesh.obj atomically, byte for byte as Open3D writes it (positions and triangles, no normals,
    colours or UVs); `lines`: its obj_lines("v", ...) and obj_lines("f", ...), when made elsewhere."""
    path = Path(path)
    v, f = lines or (obj_lines("v", mesh.vertices), obj_lines("f", mesh.faces))
    head = (f"# Created by Open3D \n# object name: {path.stem}\n# number of vertices: {len(mesh.vertices)}\n"
            f"# number of triangles: {len(mesh.faces)}\n")
    tmp = _atomic_target(path)
    with open(tmp, "w", encoding="ascii", newline="\n") as fh:
        fh.write(head)
        fh.write(v)
        fh.write(f)
    os.replace(tmp, path)
    return path


def write_mesh(mesh: TriMesh, path) -> Path:
    """Write a mesh atomically (temporary file, then rename); the format follows the suffix."""
    import open3d as o3d
    path = Path(path)
    if path.suffix.lower() == ".obj":
        return write_obj(mesh, path)
    m = mesh.to_open3d()
    if path.suffix.lower() == ".stl":
        m.compute_triangle_normals()
    # The temporary file keeps the final name, in a private folder: OBJ files record their own name.
    tmp_dir = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp_dir.mkdir(exist_ok=True)
    tmp = tmp_dir / path.name
    try:
        if not o3d.io.write_triangle_mesh(str(tmp), m, write_ascii=False, write_vertex_normals=False,
                                          write_vertex_colors=False, write_triangle_uvs=False):
            raise OSError(f"could not write {path}")
        os.replace(tmp, path)
    finally:
        for leftover in tmp_dir.iterdir():
            leftover.unlink()
        tmp_dir.rmdir()
    return path


def write_cloud(points: np.ndarray, path, normals: np.ndarray | None = None, **attributes) -> Path:
    """Write a point cloud (PLY or PCD) atomically, with normals and extra per-point attributes
    (e.g. confidence, laser_id, frame) as PLY/PCD properties: positions and normals as doubles,
    float attributes as float, the others as int. PLY by write_ply_cloud, PCD by Open3D."""
    path = Path(path)
    if path.suffix.lower() == ".ply":
        return write_ply_cloud(points, path, normals, **attributes)
    import open3d as o3d
    pc = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.asarray(points, np.float64)))
    if normals is not None:
        pc.point.normals = o3d.core.Tensor(np.asarray(normals, np.float64))
    for name, values in attributes.items():
        v = np.asarray(values)
        v = v.astype(np.float32) if v.dtype.kind == "f" else v.astype(np.int32)
        setattr(pc.point, name, o3d.core.Tensor(v.reshape(len(v), -1)))
    tmp = _atomic_target(path)
    if not o3d.t.io.write_point_cloud(str(tmp), pc):
        raise OSError(f"could not write {path}")
    os.replace(tmp, path)
    return path


def write_ply_cloud(points: np.ndarray, path, normals: np.ndarray | None = None, **attributes) -> Path:
    """A binary little-endian PLY cloud, atomically: one record per point (x y z, nx ny nz, then the
    attributes in the order given), the properties Open3D's writer writes, which its readers and
    Blender's PLY importer read. Open3D's tensor writer goes property by property: 0.65 s for a
    merged 280k-point cloud against 0.02 s here (`make bench`'s Suzanne, 2-core Xeon VM)."""
    path = Path(path)
    points = np.asarray(points, np.float64).reshape(-1, 3)
    columns = [(c, "<f8", points[:, i]) for i, c in enumerate("xyz")]
    if normals is not None:
        normals = np.asarray(normals, np.float64).reshape(-1, 3)
        columns += [(c, "<f8", normals[:, i]) for i, c in enumerate(("nx", "ny", "nz"))]
    for name, values in attributes.items():
        v = np.asarray(values).reshape(len(points))
        columns.append((name, "<f4" if v.dtype.kind == "f" else "<i4", v))
    record = np.empty(len(points), dtype=[(c, t) for c, t, _ in columns])
    for c, _, v in columns:
        record[c] = v
    ply_type = {"<f8": "double", "<f4": "float", "<i4": "int"}
    head = ("ply\nformat binary_little_endian 1.0\ncomment Created by Turntable Scanner\n"
            f"element vertex {len(points)}\n" + "".join(f"property {ply_type[t]} {c}\n" for c, t, _ in columns)
            + "end_header\n")
    tmp = _atomic_target(path)
    with open(tmp, "wb") as fh:
        fh.write(head.encode("ascii"))
        fh.write(record.tobytes())
    os.replace(tmp, path)
    return path


def read_cloud(path) -> tuple[np.ndarray, np.ndarray | None]:
    """Points and normals (None if the file has none) of a PLY or PCD cloud."""
    import open3d as o3d
    path = Path(path)
    if not path.exists():
        raise InputError("point cloud file not found", path)
    pc = o3d.io.read_point_cloud(str(path))
    if len(pc.points) == 0:
        raise InputError("point cloud is empty or unreadable: expected a PLY or PCD with points", path)
    return np.asarray(pc.points), (np.asarray(pc.normals) if pc.has_normals() else None)
