"""The merge of several poses (core/multipose.py): what it does to the merged mesh."""
import numpy as np

from turntable_scanner.core.mesh_io import TriMesh
from turntable_scanner.core.multipose import rest_on_plate
from turntable_scanner.core.scan_format import Turntable


def test_nothing_of_the_merged_mesh_stays_below_the_plate():
    """A vertex a hair below the plate goes up onto it (a bottom measured a little low keeps its
    vertices), one far below is removed with its faces, the rest do not move; with a tilted axis
    the heights are along that axis."""
    axis = np.array([0.0, np.sin(0.2), np.cos(0.2)])
    tt = Turntable(radius=1.0, height=2.0, center=np.array([0.1, -0.2, 0.3]), axis=axis)
    side = np.cross(axis, [1.0, 0.0, 0.0])
    heights = np.array([0.5, 0.2, -0.004, -0.5])  # above, above, a hair below, far below
    verts = tt.center + np.outer(heights, axis) + np.outer([0.0, 0.3, 0.6, 0.9], side)
    mesh = TriMesh(verts, np.array([[0, 1, 2], [1, 2, 3]]))
    out = rest_on_plate(mesh, tt, margin=0.01)
    assert len(out.vertices) == 3 and out.faces.tolist() == [[0, 1, 2]]
    np.testing.assert_allclose(out.vertices[:2], verts[:2])
    np.testing.assert_allclose((out.vertices[2] - tt.center) @ axis, 0.0, atol=1e-12)
    np.testing.assert_allclose(out.vertices[2] - verts[2], 0.004 * axis, atol=1e-12)


def test_moving_onto_the_plate_never_takes_a_vertex_farther_from_the_object():
    """The object lies above the plate: a vertex below it is at least as close to every point of
    the object once it is on the plate (the plate is the boundary of the half-space it lies in)."""
    rng = np.random.default_rng(0)
    tt = Turntable(radius=1.0, height=2.0)
    obj = rng.uniform([-1, -1, 0], [1, 1, 1], (500, 3))
    low = np.column_stack([rng.uniform(-1, 1, (50, 2)), rng.uniform(-0.05, 0.0, 50)])
    mesh = TriMesh(low, np.arange(48).reshape(16, 3))
    moved = rest_on_plate(mesh, tt, margin=0.1).vertices
    before = np.linalg.norm(low[:48, None] - obj[None], axis=2)
    after = np.linalg.norm(moved[:, None] - obj[None], axis=2)
    assert (after <= before + 1e-12).all() and np.allclose(moved[:, 2], 0.0)
