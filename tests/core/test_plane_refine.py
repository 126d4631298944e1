"""core.plane_refine: stripe points triangulated again with another laser plane, and the plane
refined jointly with a later pose from their overlap."""

import numpy as np
import pytest

from turntable_scanner.core import plane_refine
from turntable_scanner.core.rig_geometry import build_rig
from turntable_scanner.core.triangulate import triangulate


def _rig():
    return build_rig(1.0, 2.0, 320, 180, {})


def test_points_triangulated_again_land_where_the_other_plane_puts_them():
    geo = _rig()
    rng = np.random.default_rng(1)
    uv = np.stack([rng.uniform(100, 220, 200), rng.uniform(20, 160, 200)], 1)
    angles = rng.uniform(0, 360, 200)
    other = plane_refine.changed_laser(geo.laser, np.array([np.radians(0.4), np.radians(-0.2), 0.01]))
    pts, ok, eye = triangulate(uv[:, 0], uv[:, 1], angles, geo.camera, geo.laser, geo.turntable)
    again = plane_refine.retriangulate(pts, eye, angles[ok], other, geo.turntable)
    direct, ok2, _ = triangulate(uv[:, 0], uv[:, 1], angles, geo.camera, other, geo.turntable)
    assert ok2[ok].all()
    assert np.abs(again - direct[ok[ok2]]).max() < 1e-9
    same = plane_refine.retriangulate(pts, eye, angles[ok], geo.laser, geo.turntable)
    assert np.abs(same - pts).max() < 1e-12


def test_a_changed_plane_keeps_the_laser_in_it_and_turns_by_the_asked_angle():
    la = _rig().laser
    x = np.array([np.radians(0.3), np.radians(0.4), 0.0])
    ch = plane_refine.changed_laser(la, x)
    n0 = la.normal / np.linalg.norm(la.normal)
    assert np.degrees(np.arccos(ch.normal @ n0)) == pytest.approx(0.5, abs=1e-6)
    assert np.allclose(ch.point, la.point)


def test_one_rig_tells_a_calibrated_scan_from_per_pose_rigs():
    from turntable_scanner.core.scan_format import Frame, Scan
    a, b = _rig(), build_rig(1.2, 2.0, 320, 180, {})

    def scan(g):
        return Scan(camera=g.camera, lasers=[g.laser], turntable=g.turntable, frames=[Frame(0, "f.tif", 0.0, 0)])
    assert plane_refine.one_rig([scan(a), scan(a)])
    assert not plane_refine.one_rig([scan(a), scan(b)])
