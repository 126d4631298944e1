import numpy as np

from turntable_scanner.core.rig_geometry import build_rig
from turntable_scanner.core.scan_format import Camera, Laser, Turntable
from turntable_scanner.core.triangulate import (inside_volume, pixel_rays, project, rotation_about_axis,
                                                  to_object_frame, triangulate, undistort)

RIG = {"focal_mm": 50, "sensor_mm": 36, "laser_angle_deg": 30, "camera_elevation_deg": 20, "margin": 1.1}


def test_rig_camera_sees_the_object_centre_at_the_image_centre():
    geo = build_rig(0.1, 0.2, 640, 360, RIG)
    uv = project(np.array([[0.0, 0.0, 0.1]]), geo.camera)
    assert np.allclose(uv, [[320, 180]], atol=1e-6)
    # the laser sheet contains the turntable axis
    for z in (0.0, 0.1, 1.0):
        assert abs(geo.laser.normal @ (np.array([0, 0, z]) - geo.laser.point)) < 1e-9


def test_project_and_pixel_rays_are_inverse_with_distortion():
    geo = build_rig(0.1, 0.2, 640, 360, RIG)
    cam = geo.camera
    distorted = Camera(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy, (-0.2, 0.05, 0.001, -0.001, 0.0),
                       cam.cam_to_table)
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.08, -0.08, 0.0], [0.08, 0.08, 0.2], (200, 3))
    uv = project(pts, distorted)
    rays = pixel_rays(uv[:, 0], uv[:, 1], distorted)
    expected = (pts - cam.center) / np.linalg.norm(pts - cam.center, axis=1, keepdims=True)
    assert np.allclose(rays, expected, atol=1e-7)
    x, y = undistort(np.array([cam.cx]), np.array([cam.cy]), distorted)
    assert np.allclose([x[0], y[0]], [0, 0])


def test_triangulation_recovers_points_on_the_laser_plane_and_undoes_rotation():
    geo = build_rig(0.1, 0.2, 640, 360, RIG)
    laser, cam, tt = geo.laser, geo.camera, geo.turntable
    # points on the laser plane, in the table frame, at turntable angle 40 degrees
    horiz = np.cross([0, 0, 1], laser.normal)
    table_pts = np.array([[0, 0, z] for z in (0.02, 0.1, 0.18)]) + 0.05 * horiz
    uv = project(table_pts, cam)
    obj, ok, eye = triangulate(uv[:, 0], uv[:, 1], 40.0, cam, laser, tt)
    assert ok.all()
    assert np.allclose(obj, to_object_frame(table_pts, 40.0, tt), atol=1e-9)
    rot = rotation_about_axis(40.0, [0, 0, 1])
    assert np.allclose(obj @ rot.T, table_pts, atol=1e-9)
    assert np.allclose(eye @ rot.T, cam.center)


def test_volume_drops_turntable_points_and_points_outside_the_cylinder():
    tt = Turntable(radius=0.1, height=0.2)
    pts = np.array([[0, 0, 0.05], [0, 0, 0.0], [0, 0, -0.01], [0.2, 0, 0.05], [0, 0, 0.3]])
    assert inside_volume(pts, tt, floor_margin=0.001).tolist() == [True, False, False, False, False]


def test_rays_parallel_to_the_plane_give_no_point():
    cam = Camera(10, 10, 10, 10, 5, 5)
    laser = Laser(0, np.array([1.0, 0, 0]), np.array([1.0, 0, 0]))
    # the optical axis (z) is parallel to the plane x = 1
    obj, ok, _ = triangulate(np.array([5.0]), np.array([5.0]), 0.0, cam, laser, Turntable(1, 1))
    assert not ok.any()
