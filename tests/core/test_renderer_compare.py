"""The renderer comparison (core.renderer_compare) on synthetic stripes and synthetic scans."""

import shutil

import numpy as np
import pytest

from turntable_scanner.core.detect import StripePoints
from turntable_scanner.core.renderer_compare import (FrameStripes, compare_scans, compare_stripes, markdown_table,
                                                     match_rows, side_by_side, worst_points)


def _stripes(frames, rows, u, points):
    return FrameStripes(np.asarray(frames), np.asarray(rows), np.asarray(u, float), np.asarray(points, float))


def _line(frame, n=50, shift=0.0, z0=0.0):
    """A stripe of n rows: u = 100 + shift, its 3-D points on x = shift / 1000 (1 px = 1 mm)."""
    rows = np.arange(n)
    pts = np.stack([np.full(n, shift / 1000.0), np.zeros(n), z0 + rows / 1000.0], 1)
    return np.full(n, frame), rows, np.full(n, 100.0 + shift), pts


def _join(*parts):
    return _stripes(*(np.concatenate(c) for c in zip(*parts)))


def test_same_stripes_agree_exactly():
    a = _join(_line(0), _line(1))
    r = compare_stripes(a, a, height=60, width=200, length=1.0)
    s = r["summary"]
    assert s["matched"] == 100 and s["unmatched_a"] == s["unmatched_b"] == 0
    assert s["du_px"]["max"] == 0 and s["dist_a_to_b_pct_L"]["max"] == 0
    assert s["rows_only_a"] == s["rows_only_b"] == 0


def test_a_shifted_stripe_shows_its_shift_in_pixels_and_in_percent_of_L():
    a = _join(_line(0, shift=0.5), _line(1, shift=0.5))
    b = _join(_line(0), _line(1))
    r = compare_stripes(a, b, height=60, width=200, length=0.1)
    s = r["summary"]
    assert s["du_px"]["median"] == pytest.approx(0.5) and s["du_px"]["mean_signed"] == pytest.approx(0.5)
    # 0.5 mm off a 100 mm object: 0.5 % of L, everywhere
    assert s["dist_a_to_b_pct_L"]["median"] == pytest.approx(0.5)
    assert s["dist_a_to_b_pct_L"]["p99"] == pytest.approx(0.5)
    assert all(f["du_px"]["max"] == pytest.approx(0.5) for f in r["per_frame"])


def test_a_stripe_seen_by_one_renderer_only_is_counted_and_is_the_worst():
    a0, extra = _line(0), _line(0, n=10, shift=40.0, z0=0.0)  # a second stripe in rows 0-9 (e.g. light in a shadow)
    b = _join(_line(0), _line(1))
    a = _join(a0, extra, _line(1))
    r = compare_stripes(a, b, height=60, width=200, length=0.1)
    s = r["summary"]
    assert s["unmatched_a"] == 10 and s["unmatched_b"] == 0
    assert s["rows_only_a"] == 0  # the rows hold b's stripe too
    assert s["dist_a_to_b_pct_L"]["median"] == 0
    assert s["dist_a_to_b_pct_L"]["max"] == pytest.approx(40.0, rel=0.01)
    worst = worst_points(a, r, n=2, min_row_gap=20)
    assert worst[0]["frame"] == 0 and worst[0]["u"] == 140 and worst[0]["u_other"] is None
    # rows where b found nothing: b misses rows 40-49 of frame 1
    short = _join(_line(0), _line(1, n=40))
    s2 = compare_stripes(_join(_line(0), _line(1)), short, height=60, width=200, length=0.1)["summary"]
    assert s2["rows_only_a"] == 10 and s2["rows_only_b"] == 0
    assert "| x |" in markdown_table([{"object": "x", **r}])


def test_rows_match_within_their_own_frame_and_row_only():
    a = _stripes([0, 0, 1], [5, 5, 5], [10.0, 50.0, 10.2], np.zeros((3, 3)))
    b = _stripes([1, 0], [5, 6], [10.0, 10.0], np.zeros((2, 3)))
    assert match_rows(a, b, height=10, width=100).tolist() == [-1, -1, 0]
    assert match_rows(b, a, height=10, width=100, match_px=0.1).tolist() == [-1, -1]


def test_distance_never_crosses_frames():
    a = _join(_line(0))
    b = _join(_line(1))  # the same points, in another frame
    d = compare_stripes(a, b, height=60, width=200, length=0.1)["_arrays"]["dist_a_to_b"]
    assert np.all(np.isinf(d))


def test_side_by_side_picture_has_both_crops():
    a = np.zeros((50, 120, 3), np.float32)
    b = a.copy()
    a[:, 60, 0] = 1.0
    pic = side_by_side(a, b, row=25, u=60.5, half_h=5, half_w=10, zoom=4)
    assert pic.dtype == np.uint8 and pic.shape == (11 * 4, 2 * 21 * 4 + 4, 3)
    left, right = pic[:, :84], pic[:, 88:]
    assert left[..., 0].max() == 255 and right[2:-2, 8:-8, 0].max() == 0


def test_compare_scans_finds_a_one_pixel_shift_of_every_frame(tmp_path, icosphere):
    """Two analytic scans of one rig, the second's frames moved right by one pixel: 1 px everywhere."""
    import tifffile
    from turntable_scanner.core.presets import load_preset, with_overrides
    from turntable_scanner.core.simulate import simulate_scan
    preset = with_overrides(load_preset("default"), **{"capture.frames": 4, "capture.resolution_percent": 15})
    simulate_scan(icosphere, tmp_path / "a", preset)
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    same = compare_scans(tmp_path / "a" / "scan_00", tmp_path / "b" / "scan_00", preset["reconstruct"])["summary"]
    assert same["matched"] == same["points_a"] > 100 and same["du_px"]["max"] == 0
    for f in (tmp_path / "b" / "scan_00" / "frames").glob("*.tif"):
        tifffile.imwrite(f, np.roll(tifffile.imread(f), 1, axis=1), compression="zlib")
    r = compare_scans(tmp_path / "b" / "scan_00", tmp_path / "a" / "scan_00", preset["reconstruct"])
    s = r["summary"]
    assert s["du_px"]["median"] == pytest.approx(1.0, abs=0.02) and s["du_px"]["mean_signed"] > 0.95
    assert s["dist_a_to_b_pct_L"]["median"] > 0.1
    a, _ = r["stripes"]
    assert isinstance(a, FrameStripes) and len(a) == s["points_a"]


def test_compare_scans_refuses_two_different_rigs(tmp_path, icosphere):
    from turntable_scanner.core.errors import InputError
    from turntable_scanner.core.presets import load_preset, with_overrides
    from turntable_scanner.core.simulate import simulate_scan
    preset = with_overrides(load_preset("default"), **{"capture.frames": 4, "capture.resolution_percent": 15})
    simulate_scan(icosphere, tmp_path / "a", preset)
    simulate_scan(icosphere, tmp_path / "b", with_overrides(preset, **{"rig.laser_angle_deg": 25.0}))
    with pytest.raises(InputError, match="laser"):
        compare_scans(tmp_path / "a" / "scan_00", tmp_path / "b" / "scan_00", preset["reconstruct"])


def test_join_keeps_frames_apart():
    sp = StripePoints(np.array([3, 4]), np.array([1.0, 2.0]), np.ones(2))
    j = FrameStripes.join([(7, sp, np.zeros((2, 3))), (9, sp, np.ones((2, 3)))])
    assert j.frame.tolist() == [7, 7, 9, 9] and j.row.tolist() == [3, 4, 3, 4]


def test_supersampled_analytic_frames_keep_the_stripe_centre_and_widen_thin_runs():
    """supersample 3 averages 3 x 3 rays over each pixel (a camera pixel's area): the detected
    centres stay on the true ones, and a stripe thinner than a pixel no longer aliases to 1-px runs."""
    import open3d as o3d
    from turntable_scanner.core.detect import detect_subpixel, stripe_intensity
    from turntable_scanner.core.mesh_io import TriMesh
    from turntable_scanner.core.presets import load_preset, with_overrides
    from turntable_scanner.core.raycast_render import RaycastRenderer, RaycastSettings
    from turntable_scanner.core.rig_geometry import build_rig
    from turntable_scanner.core.scan_format import Frame, Scan
    from turntable_scanner.core.rig_geometry import image_size, place_on_turntable
    mesh, r, h = place_on_turntable(TriMesh.from_open3d(o3d.geometry.TriangleMesh.create_sphere(0.1, 40)))
    preset = with_overrides(load_preset("default"), **{"capture.resolution_percent": 15})
    geo = build_rig(r, h, *image_size(preset), preset["rig"])
    scan = Scan(geo.camera, [geo.laser], geo.turntable, [Frame(0, "unused", 0.0)])
    widths = {}
    for ss in (1, 3):
        img, true_u = RaycastRenderer(mesh, scan, RaycastSettings(stripe_sigma_px=0.3, supersample=ss)).render(0.0)
        found = detect_subpixel(stripe_intensity(img), threshold=0.08, min_width=1, min_support=0)
        e = found.u - true_u[found.rows]
        e = e[np.isfinite(e)]
        assert len(e) > 50
        if ss == 3:
            assert np.sqrt(np.mean(e ** 2)) < 0.15
        lit = stripe_intensity(img) > 0.08
        widths[ss] = lit.sum(axis=1)[lit.any(axis=1)]
    # one ray per pixel: a sub-pixel stripe lights one pixel or two; averaged over the area, more rows reach two
    assert np.mean(widths[3] >= 2) > np.mean(widths[1] >= 2) + 0.25
