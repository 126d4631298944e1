"""`calibrate --from fabscan DIR`: a FabScanPi calibration capture as its server keeps it
(calibration_NNN.jpg in capture order, raw sensor orientation, default.config.json beside), made
here by the analytic renderer from a known rig written as the scanner's own calibration."""

import json

import numpy as np
import pytest

from turntable_scanner.core.calibration_capture import CapturePlan, capture_plan, pattern_for, render_capture
from turntable_scanner.core.errors import InputError
from turntable_scanner.core.images import read_frame, unorient_image
from turntable_scanner.core.presets import load_preset
from turntable_scanner.core.rig_geometry import build_rig

W, H = 640, 360  # the turned image; the raw sensor frame is 360 x 640
R, HEIGHT = 0.1, 0.2
OPS = ("transpose", "hflip")  # the Pi camera's rotate + hflip


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    from turntable_scanner.core.calibration_output import scanner_calibration
    from turntable_scanner.core.fabscan import SIDES, calibration_block
    from turntable_scanner.core.scanner_calibration import write_8bit
    rig = build_rig(R, HEIGHT, W, H, dict(load_preset("default")["rig"], lasers=2))
    pattern = pattern_for(R, HEIGHT)
    frames = capture_plan(CapturePlan(views=7, held=()), [0, 1])  # -60..60 by 20, lasers within 30
    work = tmp_path_factory.mktemp("render")
    render_capture(work, frames, pattern, rig.camera, rig.lasers, rig.turntable)
    src = tmp_path_factory.mktemp("fabscan")
    for f in frames:
        img = read_frame(work / f.file, W, H)
        write_8bit(src / "calib_test" / f"calibration_{f.index:03d}.jpg", np.ascontiguousarray(unorient_image(img, OPS)))
    own, order = scanner_calibration(rig.camera, rig.lasers, rig.turntable, SIDES)
    block = calibration_block(own)
    block["pattern"] = {"square_size": pattern.square_size * 1000, "rows": pattern.rows, "columns": pattern.columns,
                        "origin_distance": pattern.origin_distance * 1000}
    config = {"calibration": block, "laser": {"numbers": 2, "interleaved": "False"},
              "camera": {"resolution": {"width": H, "height": W}, "rotate": "True", "hflip": "True", "vflip": "False"},
              "turntable": {"radius": R * 1000 * 1.3, "height": HEIGHT * 1000, "steps": 3200}}
    (src / "default.config.json").write_text(json.dumps(config))
    return src, frames, order


@pytest.fixture(scope="module")
def calibrated(capture, tmp_path_factory):
    from turntable_scanner.core.fabscan_calibration import calibrate_fabscan
    src, frames, order = capture
    out = tmp_path_factory.mktemp("CAL")
    return (out, *calibrate_fabscan(src, out))


def test_pattern_and_laser_frames_are_told_apart_by_what_they_show(capture, calibrated):
    src, frames, order = capture
    out, data, result, cap = calibrated
    assert cap.orient == OPS and (cap.width, cap.height) == (W, H)
    told = [(f.kind, f.laser_id) for f in cap.frames]
    truth = [(f.kind, None if f.laser_id is None else order[f.laser_id]) for f in frames]
    assert told == truth  # laser ids as the scanner numbers them (by image side)
    assert data["source"]["frames"] == {"pattern": 7, "laser": 6, "pattern_found": len(result.views),
                                        "brightness_split": cap.split}
    assert len(result.views) == 7


def test_the_angles_come_from_the_poses(capture, calibrated):
    src, frames, order = capture
    out, data, result, cap = calibrated
    true = {f.index: f.angle_deg for f in frames}
    measured = {f.index: f.angle_deg for f in result.frames if np.isfinite(f.angle_deg)}
    assert len(measured) == 7 + 6
    # angle 0 is the view facing the camera; the turn's sense is the one the poses show
    for i, a in measured.items():
        assert a == pytest.approx(true[i], abs=0.1)


def test_the_calibration_matches_the_scanner_s_own(calibrated):
    out, data, result, cap = calibrated
    comp = data["comparison"]
    assert result.reprojection_rms < 0.3
    # the bars of a real capture against its scanner's own calibration: fx, fy 1.5 %, planes 1 degree, 2 mm
    assert abs(comp["camera"]["fx"]["difference_pct"]) < 0.2 and abs(comp["camera"]["fy"]["difference_pct"]) < 0.2
    assert len(comp["laser_planes"]) == 2
    for la in comp["laser_planes"]:
        assert la["normal_deg"] < 0.2 and abs(la["distance_difference_mm"]) < 1.5
    assert comp["platform"]["axis_deg"] < 0.2 and comp["platform"]["translation_difference_mm"] < 2.0
    # default.config.json: the scanner's config with this calibration as its block, read as FabScanPi's
    cfg = json.loads((out / "default.config.json").read_text())
    assert cfg["camera"]["rotate"] == "True" and cfg["turntable"]["steps"] == 3200
    assert cfg["calibration"]["camera_matrix"][0][0] == pytest.approx(result.K[0, 0])
    assert (out / "calibration.html").exists()


def test_a_folder_without_calibration_frames_is_refused(tmp_path):
    from turntable_scanner.core.fabscan_calibration import read_fabscan_calibration
    (tmp_path / "default.config.json").write_text("{}")
    with pytest.raises(InputError, match="calibration_NNN.jpg"):
        read_fabscan_calibration(tmp_path)
