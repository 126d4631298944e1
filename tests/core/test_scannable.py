"""The scannable surface: crossing angles on the laser plane, occlusion, what rests on the plate."""

import numpy as np

from turntable_scanner.core.mesh_io import TriMesh
from turntable_scanner.core.rig_geometry import build_rig
from turntable_scanner.core.scan_format import Scan, turntable_frames
from turntable_scanner.core.scannable import crossing_angles, scannable, scannable_in_scan
from turntable_scanner.core.triangulate import rotation_about_axis


def boxes(*specs):
    """One TriMesh of several boxes ((size xyz), (min corner xyz))."""
    import open3d as o3d
    vs, fs, n = [], [], 0
    for size, corner in specs:
        b = o3d.geometry.TriangleMesh.create_box(*size)
        v = np.asarray(b.vertices) + corner
        vs.append(v)
        fs.append(np.asarray(b.triangles) + n)
        n += len(v)
    return TriMesh(np.concatenate(vs), np.concatenate(fs))


def rig_scan(mesh, frames=90):
    from turntable_scanner.core.rig_geometry import place_on_turntable
    _, r, h = place_on_turntable(mesh)
    geo = build_rig(r, h, 320, 180, {})
    return Scan(camera=geo.camera, lasers=[geo.laser], turntable=geo.turntable, frames=turntable_frames(frames)[0],
                truth={"pose": np.eye(4).tolist()})


def test_crossing_angles_put_points_on_the_laser_plane():
    mesh = boxes(((0.2, 0.1, 0.1), (-0.1, -0.05, 0.0)))
    scan = rig_scan(mesh)
    laser, tt = scan.lasers[0], scan.turntable
    pts = np.random.default_rng(0).uniform([-0.1, -0.05, 0], [0.1, 0.05, 0.1], (50, 3))
    ang = crossing_angles(pts, laser, tt)
    assert np.isfinite(ang).all()
    for j in range(2):
        moved = np.array([rotation_about_axis(a, tt.axis) @ p for a, p in zip(ang[:, j], pts)])
        assert np.abs((moved - laser.point) @ laser.normal).max() < 1e-9


def test_what_rests_on_the_plate_or_hides_in_a_slit_is_not_scannable():
    # two blocks with a narrow slit between them, resting on z = 0 centred on the axis
    mesh = boxes(((0.1, 0.2, 0.15), (-0.1025, -0.1, 0.0)), ((0.1, 0.2, 0.15), (0.0025, -0.1, 0.0)))
    scan = rig_scan(mesh)
    top = np.array([[0.05, 0.0, 0.15], [-0.05, 0.03, 0.15]])
    side = np.array([[0.1025, 0.0, 0.07], [0.05, -0.1, 0.07]])
    bottom = np.array([[0.05, 0.0, 0.0], [-0.05, 0.02, 0.0]])
    slit = np.array([[0.0025, 0.0, 0.05], [-0.0025, 0.01, 0.04]])  # deep inside the 5 mm slit
    pts = np.concatenate([top, side, bottom, slit])
    nrm = np.array([[0, 0, 1.0]] * 2 + [[1.0, 0, 0], [0, -1.0, 0]] + [[0, 0, -1.0]] * 2 + [[1.0, 0, 0], [-1.0, 0, 0]])
    seen = scannable_in_scan(mesh, pts, nrm, scan)
    assert seen.tolist() == [True] * 4 + [False] * 4


def test_scannable_per_truth_vertex_and_turned_over_pose_sees_the_bottom():
    mesh = boxes(((0.2, 0.12, 0.08), (-0.1, -0.06, 0.0)))
    scan0 = rig_scan(mesh)
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    flip[2, 3] = 0.08  # upside down, still resting on z = 0
    scan1 = rig_scan(mesh)
    scan1.truth = {"pose": flip.tolist()}
    from turntable_scanner.core.evaluate import sample_faces_with_normals
    pts, nrm = sample_faces_with_normals(mesh, 3000, 0)
    one = scannable(mesh, [scan0], pts, nrm)
    both = scannable(mesh, [scan0, scan1], pts, nrm)
    bottom = pts[:, 2] < 1e-9
    assert not one[bottom].any() and one[~bottom].mean() > 0.9
    assert both.mean() > 0.99
    assert scannable(mesh, [scan0]).shape == (len(mesh.vertices),)
    assert scannable(mesh, [Scan(camera=scan0.camera, lasers=scan0.lasers, turntable=scan0.turntable,
                                 frames=scan0.frames)]) is None  # no true pose: not computed
