"""Stripe points outside the working cylinder: the scanner's background (a wall the turntable does
not turn) is dropped without a flag; an object reaching past the plate is still flagged."""

import numpy as np
import open3d as o3d
import pytest

from turntable_scanner.core.background import BackgroundSettings, OutsidePoints, frames_seen, joined_to_inside
from turntable_scanner.core.cloud_builder import CloudBuilder
from turntable_scanner.core.mesh_io import TriMesh
from turntable_scanner.core.presets import load_preset, with_overrides
from turntable_scanner.core.raycast_render import RaycastRenderer, RaycastSettings
from turntable_scanner.core.rig_geometry import build_rig, image_size
from turntable_scanner.core.scan_format import Scan, Turntable, turntable_frames
from turntable_scanner.core.triangulate import rotation_about_axis

FRAMES = 24


def _mesh(geometry, at=(0.0, 0.0, 0.0)) -> TriMesh:
    m = TriMesh.from_open3d(geometry)
    return TriMesh(m.vertices + np.asarray(at, float), m.faces)


def _join(*meshes) -> TriMesh:
    out, faces, n = [], [], 0
    for m in meshes:
        out.append(m.vertices)
        faces.append(m.faces + n)
        n += len(m.vertices)
    return TriMesh(np.concatenate(out), np.concatenate(faces))


def _wall(y: float, height: float) -> TriMesh:
    """A vertical wall (two triangles) across the scene at y, behind the turntable as the camera sees it."""
    v = np.array([[-0.4, y, 0.0], [0.4, y, 0.0], [0.4, y, height], [-0.4, y, height]])
    return TriMesh(v, np.array([[0, 1, 2], [0, 2, 3]]))


def _checks(objects: TriMesh, wall: TriMesh | None):
    """The frame checks of a simulated turn (analytic renderer, 24 frames, 192x108) of `objects`
    turning with the turntable and `wall` standing still: a turntable of radius 0.065, height 0.13."""
    preset = with_overrides(load_preset("default"), **{"capture.resolution_percent": 10})
    w, h = image_size(preset)
    geo = build_rig(0.05, 0.1, w, h, preset["rig"])
    frames = turntable_frames(FRAMES)[0]
    scan = Scan(geo.camera, [geo.laser], geo.turntable, frames)
    renderer = RaycastRenderer(objects, scan, RaycastSettings(stripe_sigma_px=1.0, noise=1 / 255))
    builder = CloudBuilder(scan, preset["reconstruct"])
    for f in frames:
        scene = objects
        if wall is not None:  # the renderer turns what it is given by the frame's angle: the wall is turned back
            back = rotation_about_axis(-f.angle_deg, scan.turntable.axis)
            scene = _join(objects, TriMesh(wall.vertices @ back.T, wall.faces))
        img, _ = renderer.render(f.angle_deg, frame_index=f.index, mesh=scene)
        builder.add_frame(f, img)
    builder.cloud()
    return builder.checks.summary(scan), scan


def _flagged(summary) -> bool:
    return any("outside the turntable's working cylinder" in f for f in summary["flags"])


def test_a_wall_behind_the_turntable_is_background_not_an_object_larger_than_the_turntable():
    sphere = _mesh(o3d.geometry.TriangleMesh.create_sphere(0.05, 30), (0.0, 0.0, 0.05))
    plain, _ = _checks(sphere, None)
    walled, scan = _checks(sphere, _wall(0.12, 0.12))
    assert plain["points_outside_turntable"] == 0 and not _flagged(plain)
    # the wall's stripe: many points outside the working cylinder, more than the 5 % that flag a scan
    assert walled["points_background"] > 0.1 * walled["points_above_floor"]
    assert walled["points_outside_turntable"] == 0 and not _flagged(walled)
    assert walled["points_above_floor"] == plain["points_above_floor"]  # the object's points, and no others
    assert "background_why" in walled


@pytest.mark.parametrize("what", ["off centre", "wider than the plate"])
def test_an_object_reaching_past_the_plate_is_flagged_beside_a_wall(what):
    """Off centre: its outer part turns with the table (not static). A disc wider than the plate, on
    the axis, is a surface of revolution: its stripe is the same in every frame, as a wall's is,
    but it joins the object's inside part."""
    if what == "off centre":
        obj = _mesh(o3d.geometry.TriangleMesh.create_sphere(0.04, 30), (0.05, 0.0, 0.04))
    else:
        obj = _join(_mesh(o3d.geometry.TriangleMesh.create_cylinder(0.085, 0.02, 60), (0.0, 0.0, 0.01)),
                    _mesh(o3d.geometry.TriangleMesh.create_sphere(0.03, 30), (0.0, 0.0, 0.05)))
    summary, scan = _checks(obj, _wall(0.12, 0.12))
    assert summary["points_background"] > 0  # the wall
    assert _flagged(summary), summary["flags"]
    assert summary["points_outside_turntable"] > 0.05 * summary["points_above_floor"]


def test_static_points_and_joined_stripes():
    """frames_seen counts the frames at a point's place; joined_to_inside follows a frame's chain."""
    line = np.column_stack([np.full(20, 0.1), np.zeros(20), np.linspace(0.0, 0.02, 20)])
    pts = np.concatenate([line] * 8)
    frame = np.repeat(np.arange(8), 20)
    assert (frames_seen(pts, frame, 0.002) == 8).all()
    moving = pts + np.repeat(np.arange(8) * 0.01, 20)[:, None] * [0, 1, 0]
    assert (frames_seen(moving, frame, 0.002) == 1).all()
    uv = np.column_stack([np.full(len(pts), 100.0), np.tile(np.arange(20) * 2.0, 8)])  # one stripe a frame
    inside = np.array([[101.0, 40.0]])  # the next row step after the chain's last point, in frame 3 only
    joined = joined_to_inside(uv, frame, inside, np.array([3]), 3.0, 2)
    assert joined.tolist() == (frame == 3).tolist()
    assert not joined_to_inside(uv, frame, inside + [4.0, 0.0], np.array([3]), 3.0, 2).any()  # a break across
    tt = Turntable(0.05, 0.1)
    out = OutsidePoints(BackgroundSettings())
    out.add(pts, uv, frame, inside, np.array([3]), 0, row_step=1)
    assert out.background({0: 8}, tt).tolist() == (frame != 3).tolist()
