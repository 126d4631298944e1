import numpy as np
import pytest

from turntable_scanner.core.errors import InputError
from turntable_scanner.core.mesh_io import TriMesh, read_mesh, write_mesh


@pytest.mark.parametrize("suffix", ["ply", "obj", "stl"])
def test_write_and_read_back(tmp_path, icosphere, suffix):
    back = read_mesh(write_mesh(icosphere, tmp_path / f"m.{suffix}"))
    assert len(back.faces) == len(icosphere.faces)
    assert len(back.vertices) == len(icosphere.vertices)  # STL's per-face vertices are welded
    assert np.allclose(np.sort(back.vertices, axis=0), np.sort(icosphere.vertices, axis=0), atol=1e-6)
    assert not list(tmp_path.glob(".*tmp*"))  # the atomic write leaves no temporary file


def test_gltf_is_turned_to_z_up(tmp_path):
    import open3d as o3d
    box = o3d.geometry.TriangleMesh.create_box(1.0, 2.0, 3.0)  # extents x 1, y 2, z 3 in glTF (y up)
    o3d.io.write_triangle_mesh(str(tmp_path / "b.gltf"), box)
    m = read_mesh(tmp_path / "b.gltf")
    ext = m.vertices.max(axis=0) - m.vertices.min(axis=0)
    assert np.allclose(ext, [1.0, 3.0, 2.0])  # glTF's up (y) became z


def test_bad_meshes_are_named(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_mesh(tmp_path / "none.ply")
    (tmp_path / "x.dae").write_text("")
    with pytest.raises(InputError, match="unsupported"):
        read_mesh(tmp_path / "x.dae")
    (tmp_path / "e.obj").write_text("v 0 0 0\nv 1 0 0\n")
    with pytest.raises(InputError, match="e.obj.*no triangles"):
        read_mesh(tmp_path / "e.obj")


@pytest.mark.parametrize("up", ["+X", "-X", "+Y", "-Y", "+Z", "-Z"])
def test_up_axis_turns_that_axis_to_z(up):
    from turntable_scanner.core.mesh_io import UP_AXES, set_up_axis
    tip = {"X": [1.0, 0, 0], "Y": [0, 1.0, 0], "Z": [0, 0, 1.0]}[up[1]]
    tip = np.array(tip) * (1 if up[0] == "+" else -1)
    m = set_up_axis(TriMesh(np.array([tip, [0, 0, 0], [0.1, 0.2, 0.3]]), np.array([[0, 1, 2]])), up)
    assert np.allclose(m.vertices[0], [0, 0, 1])
    assert np.isclose(np.linalg.det(UP_AXES[up]), 1.0)
    with pytest.raises(InputError, match="up axis"):
        set_up_axis(m, "up")


def test_obj_is_written_byte_for_byte_as_open3d_writes_it(tmp_path, icosphere):
    import open3d as o3d
    from turntable_scanner.core.mesh_io import obj_lines, write_obj
    rng = np.random.default_rng(0)
    v = rng.normal(size=(500, 3)) * np.array([1e-7, 1.0, 3e5])  # tiny, ordinary and large coordinates
    v[:5] = [[0.0, -0.0, 1.0], [0.5, -0.25, 1e-5], [123456.5, 1234567.0, -1e-12], [1.0 / 3, 2.0 / 3, 1e16], [-7, 8, 9]]
    odd = TriMesh(v, rng.integers(0, len(v), size=(900, 3)))
    for name, m in (("sphere", icosphere), ("odd", odd)):
        ref = tmp_path / "ref" / f"{name}.obj"
        ref.parent.mkdir(exist_ok=True)
        o3d.io.write_triangle_mesh(str(ref), m.to_open3d(), write_ascii=False, write_vertex_normals=False,
                                   write_vertex_colors=False, write_triangle_uvs=False)
        ours = write_obj(m, tmp_path / f"{name}.obj")
        assert ours.read_bytes() == ref.read_bytes(), name
        (tmp_path / "parts").mkdir(exist_ok=True)  # the lines made elsewhere (by worker processes)
        made = write_obj(m, tmp_path / "parts" / f"{name}.obj", (obj_lines("v", m.vertices), obj_lines("f", m.faces)))
        assert made.read_bytes() == ref.read_bytes()


def test_ply_cloud_has_every_attribute_as_open3d_reads_it(tmp_path):
    """Our binary PLY cloud writer (Open3D's writes property by property, 30x slower): positions and
    normals as doubles, float attributes as float, the rest as int, read back by both Open3D APIs."""
    import open3d as o3d
    from turntable_scanner.core.mesh_io import read_cloud, write_cloud
    rng = np.random.default_rng(0)
    pts, nrm = rng.normal(size=(500, 3)), rng.normal(size=(500, 3))
    attrs = {"confidence": rng.random(500).astype(np.float32), "laser_id": rng.integers(0, 2, 500).astype(np.int16),
             "frame": rng.integers(0, 400, 500), "pose": np.full(500, 2, np.int16)}
    path = write_cloud(pts, tmp_path / "cloud.ply", nrm, **attrs)
    assert path.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
    t = o3d.t.io.read_point_cloud(str(path)).point
    assert np.array_equal(t.positions.numpy(), pts) and np.array_equal(t.normals.numpy(), nrm)
    for name, v in attrs.items():
        got = getattr(t, name).numpy().ravel()
        assert got.dtype == (np.float32 if v.dtype.kind == "f" else np.int32) and np.array_equal(got, v), name
    p, n = read_cloud(path)
    assert np.array_equal(p, pts) and np.array_equal(n, nrm)
    bare = write_cloud(pts, tmp_path / "bare.ply")
    assert read_cloud(bare)[1] is None and np.array_equal(read_cloud(bare)[0], pts)
