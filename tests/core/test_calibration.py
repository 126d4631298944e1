"""Calibration from rendered chessboard frames (analytic renderer, small images), scored against
the rig that rendered them; what stops it with a clear error."""

import shutil

import numpy as np
import pytest

from turntable_scanner.core.calibration import canonical_order, estimate
from turntable_scanner.core.calibration_capture import (CapturePlan, ChessboardPattern, capture_plan, pattern_for,
                                                        render_capture)
from turntable_scanner.core.calibration_score import score
from turntable_scanner.core.errors import InputError
from turntable_scanner.core.images import write_frame
from turntable_scanner.core.presets import load_preset
from turntable_scanner.core.rig_geometry import build_rig

W, H = 640, 360  # a third of the default rig's 1152 x 648: the bounds below are this size's
R, HEIGHT, L = 0.1, 0.2, 0.2


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    rig = build_rig(R, HEIGHT, W, H, dict(load_preset("default")["rig"], lasers=2))
    pattern = pattern_for(R, HEIGHT)
    frames = capture_plan(CapturePlan(views=7), [0, 1])
    out = tmp_path_factory.mktemp("calibration")
    render_capture(out, frames, pattern, rig.camera, rig.lasers, rig.turntable)
    return out, rig, pattern, frames


@pytest.fixture(scope="module")
def result(capture):
    out, rig, pattern, frames = capture
    return estimate(out, frames, pattern, W, H, [0, 1], rig.turntable)


def test_plan_is_fabscanpi_s_sequence():
    frames = capture_plan(CapturePlan(views=5, sweep_deg=60, laser_max_deg=30), [0, 1])
    kinds = [(f.kind, f.angle_deg, f.laser_id) for f in frames]
    # the pattern lit at each angle; at the angles facing the camera one dark frame per laser after it
    assert kinds[:4] == [("pattern", -60.0, None), ("pattern", -30.0, None), ("laser", -30.0, 0), ("laser", -30.0, 1)]
    assert sum(k == "laser" for k, *_ in kinds) == 6 and sum(k == "handheld" for k, *_ in kinds) == 6
    assert frames[3].file == "frames/calibration_003.tif"


def test_clean_capture_calibrates_the_rendered_rig(capture, result):
    out, rig, pattern, frames = capture
    assert result.skipped == []
    s = score(result, rig.camera, rig.lasers, rig.turntable, L)
    assert s["reprojection_rms_px"] < 0.2
    assert abs(s["fx_pct"]) < 0.2 and abs(s["fy_pct"]) < 0.2
    assert abs(s["cx_px"]) < 1.0 and abs(s["cy_px"]) < 1.0  # the bar: 1.5 px at 1152 x 648
    assert s["axis_deg"] < 0.1 and s["axis_position_pct_L"] < 0.2  # 0.1 at 1152 x 648
    assert tuple(result.dist[2:]) == (0.0, 0.0, 0.0)  # radial lens model: no tangential terms, no k3
    assert len(s["lasers"]) == 2
    for la in s["lasers"]:
        assert la["normal_deg"] < 0.1 and la["offset_pct_L"] < 0.2
    # in the turntable frame: the axis is +Z, the camera where the rig put it
    assert np.linalg.norm(result.camera.center - rig.camera.center) < 0.01 * L * 10
    assert all(f.rms < 0.001 * L for f in result.laser_fits)


def test_corners_are_found_where_the_board_projects(capture):
    """The lit frames integrate each pixel on a square's edge over its area: the corners are where
    the pattern projects to (a coarse supersampling's aliasing would bias the principal point)."""
    from turntable_scanner.core.calibration import find_corners, gray8
    from turntable_scanner.core.calibration_capture import frame_pose
    from turntable_scanner.core.images import read_frame
    from turntable_scanner.core.triangulate import project
    out, rig, pattern, frames = capture
    for f in (frames[0], next(fr for fr in frames if fr.kind == "handheld")):  # the steepest turntable view, held
        pose = frame_pose(pattern, f, rig.camera)
        truth = project(pattern.object_points @ pose[:3, :3].T + pose[:3, 3], rig.camera) - 0.5  # OpenCV pixels
        found = find_corners(gray8(read_frame(out / f.file, W, H)), pattern)
        assert np.sqrt(((found - truth) ** 2).sum(axis=1).mean()) < 0.08, f.file
        assert np.abs((found - truth).mean(axis=0)).max() < 0.02, f.file  # no bias


def test_an_unknown_lens_model_is_refused(capture):
    out, rig, pattern, frames = capture
    with pytest.raises(InputError, match="unknown lens model 'fisheye'"):
        estimate(out, frames, pattern, W, H, [0, 1], rig.turntable, lens="fisheye")


def test_a_frame_without_the_pattern_is_named_and_skipped(capture, tmp_path):
    out, rig, pattern, frames = capture
    shutil.copytree(out, tmp_path / "c")
    lost = next(f for f in frames if f.kind == "pattern" and f.angle_deg == 60.0)
    write_frame(tmp_path / "c" / lost.file, np.zeros((H, W, 3), np.float32))
    res = estimate(tmp_path / "c", frames, pattern, W, H, [0, 1], rig.turntable)
    assert [s["frame"] for s in res.skipped] == [lost.file]
    assert len(res.views) == sum(f.laser_id is None for f in frames) - 1


def test_too_few_turntable_views_stop_with_the_frames_named(capture):
    out, rig, pattern, frames = capture
    few = [f for f in frames if f.kind != "pattern" or f.angle_deg in (0.0, 20.0)]
    with pytest.raises(InputError, match="found in 2 of the 2 turntable views"):
        estimate(out, few, pattern, W, H, [0, 1], rig.turntable)


def test_a_laser_never_on_the_pattern_stops(capture, tmp_path):
    out, rig, pattern, frames = capture
    shutil.copytree(out, tmp_path / "c")
    for f in frames:
        if f.laser_id == 1:
            write_frame(tmp_path / "c" / f.file, np.zeros((H, W, 3), np.float32))
    with pytest.raises(InputError, match="laser 1: its stripe was not found"):
        estimate(tmp_path / "c", frames, pattern, W, H, [0, 1], rig.turntable)


def test_a_turntable_turning_the_other_way_stops(capture):
    out, rig, pattern, frames = capture
    from dataclasses import replace
    flipped = [replace(f, angle_deg=-f.angle_deg) if f.held is None else f for f in frames]
    with pytest.raises(InputError, match="turns the other way"):
        estimate(out, flipped, pattern, W, H, [0, 1], rig.turntable)


def test_corners_are_put_in_the_pattern_s_order():
    p = ChessboardPattern(columns=4, rows=3, square_size=0.01, origin_distance=0.02)
    i, j = np.meshgrid(np.arange(4), np.arange(3))
    img = np.stack([100 + 10 * i.ravel(), 200 - 10 * j.ravel()], axis=1).astype(float)  # rows up the image
    for seen in (img, img[::-1], img.reshape(3, 4, 2)[::-1].reshape(-1, 2)):
        assert np.array_equal(canonical_order(seen, p), img)


def test_a_pattern_whose_squares_reach_below_the_plate_is_refused():
    with pytest.raises(InputError, match="origin_distance"):
        ChessboardPattern(square_size=0.02, origin_distance=0.02).check()


# ---------------------------------------------------------------- files: calibration.json, FabScanPi, Horus, HTML

def _dummy_frames(folder, w, h, n=3):
    import imageio.v3 as iio
    folder.mkdir(parents=True)
    for j in range(n):
        iio.imwrite(folder / f"cal_{j:03d}.png", np.zeros((h, w, 3), np.uint8))


@pytest.fixture(scope="module")
def written(capture, result):
    from turntable_scanner.core.calibration_output import write_calibration
    out, rig, pattern, frames = capture
    s = score(result, rig.camera, rig.lasers, rig.turntable, L)
    data = write_calibration(out / "CAL", result, pattern, frames, W, H, scores=s, frames_root=out)
    return out / "CAL", data


def test_calibration_json_holds_the_rig_as_scan_json_has_it(written, result):
    from turntable_scanner.core.calibration_output import load_calibration
    cal, data = written
    camera, lasers, turntable, d = load_calibration(cal)
    assert d["format"] == "turntable-calibration" and d["version"] == 1 and "scores" in d
    assert camera.fx == pytest.approx(result.camera.fx) and np.allclose(camera.cam_to_table, result.camera.cam_to_table)
    assert [la.id for la in lasers] == [0, 1] and np.allclose(lasers[1].normal, result.lasers[1].normal)
    assert set(d["camera"]) == {"fx", "fy", "cx", "cy", "distortion", "cam_to_table"}
    html = (cal / "calibration.html").read_text()
    assert "data:image/png;base64," in html and "<svg" in html and "reprojection" in html


def test_calibration_json_errors_name_the_field(tmp_path):
    from turntable_scanner.core.calibration_output import load_calibration
    with pytest.raises(InputError, match="calibration file not found"):
        load_calibration(tmp_path)
    (tmp_path / "calibration.json").write_text('{"format": "turntable-scan"}')
    with pytest.raises(InputError, match="format"):
        load_calibration(tmp_path)


def test_fabscan_and_horus_files_read_back_as_the_calibration(written, result, tmp_path):
    from turntable_scanner.core import fabscan, horus
    cal, _ = written
    fab = tmp_path / "fab"
    _dummy_frames(fab / "cal" / "raw_laser_0", W, H)
    _dummy_frames(fab / "cal" / "raw_laser_1", W, H)
    shutil.copy(cal / "default.config.json", fab)
    hor = tmp_path / "horus"
    _dummy_frames(hor / "laser_left", W, H)
    _dummy_frames(hor / "laser_right", W, H)
    shutil.copy(cal / "settings.json", hor)
    for mod, src in ((fabscan, fab), (horus, hor)):
        scan = mod.read_capture(src, tmp_path / "scan")
        cam = scan.camera
        assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx(
            (result.camera.fx, result.camera.fy, result.camera.cx, result.camera.cy))
        assert np.allclose(cam.cam_to_table, result.camera.cam_to_table, atol=1e-9)
        # the scanners number their lasers by image side; each plane is one of ours
        for la in scan.lasers:
            best = max(abs(la.normal @ m.normal) for m in result.lasers)
            assert best == pytest.approx(1.0, abs=1e-9)
            mine = max(result.lasers, key=lambda m: abs(la.normal @ m.normal))
            assert abs((la.point - mine.point) @ mine.normal) < 1e-9
