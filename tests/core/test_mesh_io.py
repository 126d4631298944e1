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
