"""`calibrate --engine eevee`: the chessboard as a board object on the Blender rig, rendered with
Eevee (tiny frames, few samples, three turntable views: the frames' geometry is checked, not the
calibration's accuracy, which needs the full capture; docs/calibration.md has those figures)."""

import json

import bpy
import numpy as np
import pytest

from turntable_scanner.addon import cli
from turntable_scanner.addon.calibration_rig import BOARD
from turntable_scanner.core.calibration import find_corners, gray8
from turntable_scanner.core.calibration_capture import CalibrationFrame, ChessboardPattern, frame_pose
from turntable_scanner.core.calibration_output import load_calibration
from turntable_scanner.core.images import read_frame
from turntable_scanner.core.scan_format import Camera
from turntable_scanner.core.triangulate import project


@pytest.fixture(scope="module")
def cal(tmp_path_factory):
    out = tmp_path_factory.mktemp("eevee_cal") / "CAL"
    rc = cli.run(["calibrate", "suzanne", "--out", str(out), "--engine", "eevee", "--resolution", "15", "--views", "3",
                  "--sweep", "30", "--no-held", "--samples", "4", "--poses", "1"])  # the rig of one pose: the geometry the bounds were set on
    assert rc == cli.EXIT_OK
    return out, json.loads((out / "calibration.json").read_text())


def test_eevee_capture_is_calibrated(cal):
    out, data = cal
    assert data["source"]["engine"] == "eevee" and data["source"]["lit_samples"] == 4
    assert data["image"] == {"width": 288, "height": 162}
    assert [f["kind"] for f in data["frames"]] == ["pattern", "laser"] * 3
    assert data["estimate"]["skipped"] == [] and data["scores"]["reprojection_rms_px"] < 0.3
    assert abs(data["scores"]["fx_pct"]) < 3.0
    load_calibration(out)  # scan.json's blocks, as a scan takes them


def test_eevee_board_is_where_the_pattern_projects(cal):
    """The board object, its texture and pose: the corners in Eevee's lit frames are where the
    rendered camera projects the pattern's corners."""
    out, data = cal
    c = data["truth"]["calibration"]["camera"]
    w, h = data["image"]["width"], data["image"]["height"]
    cam = Camera(w, h, c["fx"], c["fy"], c["cx"], c["cy"], (0.0,) * 5, np.array(c["cam_to_table"]))
    pattern = ChessboardPattern(**data["pattern"])
    for fr in data["frames"]:
        if fr["kind"] != "pattern":
            continue
        frame = CalibrationFrame(fr["index"], fr["file"], fr["angle_deg"])
        pose = frame_pose(pattern, frame, cam)
        truth = project(pattern.object_points @ pose[:3, :3].T + pose[:3, 3], cam) - 0.5  # OpenCV pixels
        found = find_corners(gray8(read_frame(out / fr["file"], w, h)), pattern)
        assert found is not None, fr["file"]
        err = found - truth
        assert np.sqrt((err ** 2).sum(axis=1).mean()) < 0.15, fr["file"]
        assert np.abs(err.mean(axis=0)).max() < 0.05, fr["file"]


def test_the_scene_is_put_back(cal):
    assert BOARD not in bpy.data.objects and BOARD not in bpy.data.images
    scene = bpy.context.scene
    from turntable_scanner.core.presets import load_preset
    assert not scene.render.film_transparent
    assert scene.eevee.taa_render_samples == int(load_preset("default")["capture"].get("samples", 4))
    target = bpy.data.objects["Suzanne"]
    assert not target.hide_render
