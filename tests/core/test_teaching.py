"""core.teaching: one frame stage by stage gives exactly the points the reconstruction adds for it."""

import numpy as np
import pytest

from turntable_scanner.core.cloud_builder import CloudBuilder
from turntable_scanner.core.raycast_render import RaycastSettings
from turntable_scanner.core.simulate import simulate_scan
from turntable_scanner.core.teaching import frame_stages
from turntable_scanner.core.triangulate import project


@pytest.fixture
def scan(tmp_path, icosphere):
    from turntable_scanner.core.presets import load_preset, with_overrides
    preset = with_overrides(load_preset("quick"), **{"capture.frames": 8, "capture.resolution_percent": 20})
    return simulate_scan(icosphere, tmp_path, preset, RaycastSettings(noise=2 / 255)), preset


def test_frame_stages_match_the_cloud_builder(scan):
    scan, preset = scan
    settings = preset["reconstruct"]
    for frame in scan.frames[:3]:
        builder = CloudBuilder(scan, settings)
        rgb = builder.load(frame)
        st = frame_stages(scan, frame, rgb, settings)
        builder.add_frame(frame, rgb)
        assert len(st.stripes) > 20 and st.kept.sum() > 20
        np.testing.assert_allclose(st.points, builder.cloud().points, atol=1e-12)
        # each kept hit is on the laser plane and on the camera ray through its stripe pixel
        laser = scan.laser(frame.laser_id)
        hits = st.hits[st.kept]
        assert np.abs((hits - laser.point) @ laser.normal).max() < 1e-9
        uv = project(hits, scan.camera)
        assert np.abs(uv[:, 0] - st.stripes.u[st.kept]).max() < 1e-6
        assert np.abs(uv[:, 1] - (st.stripes.rows[st.kept] + 0.5)).max() < 1e-6


def test_stripe_intensity_follows_the_laser_colour():
    from turntable_scanner.core.detect import stripe_intensity
    img = np.zeros((1, 3, 3))
    img[0, 0] = (0.6, 0.0, 0.0)  # red light
    img[0, 1] = (0.0, 0.6, 0.0)  # green light
    img[0, 2] = (0.6, 0.6, 0.6)  # white (ambient, not a laser)
    red = stripe_intensity(img)
    assert red[0].tolist() == pytest.approx([0.6, 0.0, 0.0])
    green = stripe_intensity(img, color=(0.0, 1.0, 0.0))
    assert green[0].tolist() == pytest.approx([0.0, 0.6, 0.0])
