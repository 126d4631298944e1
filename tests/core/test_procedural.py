"""Procedural test objects (core/procedural.py): closed and outward where they should be, vertices
spread evenly over the area, the symmetries they are built to have (and the knob that breaks one),
and the tool that writes them for `make poses`."""

import numpy as np
import pytest

from turntable_scanner.core import procedural as PR
from turntable_scanner.core.errors import InputError
from turntable_scanner.core.evaluate import point_to_mesh
from turntable_scanner.core.triangulate import rotation_about_axis
from turntable_scanner.core.validate import edge_counts

COARSE = 0.004  # metres between vertices: enough to test, quick to build
CLOSED = ["vase_revolution", "vase_ribbed20", "vase_ribbed10_uneven", "vase_revolution_mark", "column_fluted12_knob",
          "bar_lying", "relief_plaque"]


def build(name):
    f = PR.OBJECTS[name]
    return f(spacing=COARSE)


def volume(m):
    tri = m.vertices[m.faces]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def areas(m):
    tri = m.vertices[m.faces]
    return 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)


@pytest.mark.parametrize("name", CLOSED)
def test_closed_objects_are_watertight_with_outward_normals(name):
    m = build(name)
    assert edge_counts(m.faces) == (0, 0)
    assert volume(m) > 0
    assert areas(m).min() > 0


def test_the_open_shell_is_one_sheet_with_a_boundary_and_normals_up():
    m = build("shell_open")
    boundary, nonmanifold = edge_counts(m.faces)
    assert boundary > 0 and nonmanifold == 0
    tri = m.vertices[m.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (n[:, 2] > 0).all()


@pytest.mark.parametrize("name", list(PR.OBJECTS))
def test_vertices_are_spread_evenly_and_objects_are_reproducible(name):
    """Backward accuracy counts ground-truth vertices: no pole or cap may crowd them. Each vertex's
    share of the area stays within a small factor of the mean."""
    m = build(name)
    share = np.zeros(len(m.vertices))
    np.add.at(share, m.faces.ravel(), np.repeat(areas(m) / 3.0, 3))
    rel = share / share.mean()
    assert np.percentile(rel, 2) > 0.25 and np.percentile(rel, 98) < 2.5, (np.percentile(rel, [2, 50, 98]))
    again = build(name)
    assert np.array_equal(m.vertices, again.vertices) and np.array_equal(m.faces, again.faces)


def turned(m, deg, centre=None):
    c = m.vertices.mean(0) if centre is None else centre
    c = np.array([0.0, 0.0, c[2]])  # the lathe objects turn about the Z axis
    return (m.vertices - c) @ rotation_about_axis(deg, np.array([0.0, 0.0, 1.0])).T + c


def offset(m, deg, q=50):
    """Percentile q of the distances of the vertices turned by deg about Z from the untouched
    surface, % of L (the rib valleys are cusps that the triangles cut by a little: not the max)."""
    return 100.0 * np.percentile(point_to_mesh(turned(m, deg), m), q) / m.longest_axis


def test_symmetries_are_the_ones_built():
    ribbed = PR.vase_ribbed(spacing=0.003)
    assert offset(ribbed, 18.0) < 0.05 and offset(ribbed, 9.0) > 0.25  # 20-fold: half a rib off is off
    assert offset(ribbed, 9.0, 95) > 1.0
    fluted = PR.column_fluted_knob(knob=False, spacing=0.003)
    assert offset(fluted, 30.0, 99) < 0.05 and offset(fluted, 15.0) > 0.2 and offset(fluted, 15.0, 95) > 1.0
    revolution = PR.vase_revolution(spacing=0.003)
    assert offset(revolution, 7.0, 100) < 0.05


def test_the_knob_breaks_the_fluted_columns_symmetry():
    knob = PR.column_fluted_knob(spacing=0.003)
    plain = PR.column_fluted_knob(knob=False, spacing=0.003)
    d = 100.0 * point_to_mesh(knob.vertices, plain) / knob.longest_axis
    assert 1.5 < d.max() < 3.5  # a 4 mm knob on a 16 cm column
    assert (d > 0.5).mean() < 0.01  # a small feature: under 1 % of the surface
    assert offset(knob, 30.0, 100) > 1.5


def test_the_nearly_symmetric_objects_are_nearly_symmetric():
    """The uneven ribs: a turn by one rib (36 degrees) nearly places the same surface (most of it
    within a fraction of the rib depth) but not quite (the ribs' depths and widths differ); the mark
    on the vase of revolution is a small bump, and any other turn moves only it."""
    uneven = PR.vase_ribbed_uneven(spacing=0.003)
    even = PR.vase_ribbed(ribs=10, spacing=0.003)
    assert offset(even, 36.0, 95) < 0.1  # the valleys are cusps the coarse triangles cut
    for k in (1, 2, 5):
        assert 0.1 < offset(uneven, 36.0 * k, 95) < 1.5  # near, not equal
    assert offset(uneven, 18.0, 95) > 2 * offset(uneven, 36.0, 95)  # half a rib is clearly off
    mark = PR.vase_revolution_mark(spacing=0.003)
    plain = PR.vase_revolution(spacing=0.003)
    d = 100.0 * point_to_mesh(mark.vertices, plain) / mark.longest_axis
    assert 0.5 < d.max() < 1.2  # a 1.5 mm mark on an 18 cm vase
    assert (d > 0.2).mean() < 0.005
    assert offset(mark, 20.0, 100) > 0.5 and offset(mark, 20.0, 99) < 0.05


def test_the_bar_lies_down_and_the_relief_is_flat():
    bar = build("bar_lying")
    ext = np.ptp(bar.vertices, axis=0)
    assert ext[0] > 5 * ext[2] and ext[0] == ext.max()
    relief = build("relief_plaque")
    ext = np.ptp(relief.vertices, axis=0)
    assert ext[2] < 0.2 * ext[:2].min()


def test_unknown_names_are_input_errors():
    with pytest.raises(InputError, match="unknown procedural object 'teapot'"):
        PR.make("teapot")


def test_the_tool_writes_them_as_ply(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from turntable_scanner.core.mesh_io import read_mesh
    root = Path(__file__).resolve().parents[2]
    proc = subprocess.run([sys.executable, str(root / "tools" / "procedural_objects.py"), str(tmp_path), "shell_open"],
                          capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    m = read_mesh(tmp_path / "shell_open.ply")
    assert len(m.faces) == len(PR.shell_open().faces)
