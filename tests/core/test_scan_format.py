import json

import numpy as np
import pytest

from turntable_scanner.core.errors import InputError
from turntable_scanner.core.rig_geometry import build_rig
from turntable_scanner.core.scan_format import Frame, Scan, load_scan, save_scan, scan_to_dict


def _scan(tmp_path):
    geo = build_rig(0.1, 0.2, 64, 36, {})
    frames = [Frame(i, f"frames/laser_{i:04d}.tif", 360 * i / 4, 0) for i in range(4)]
    return Scan(geo.camera, [geo.laser], geo.turntable, frames, root=tmp_path)


def test_round_trip(tmp_path):
    scan = _scan(tmp_path)
    save_scan(scan, tmp_path)
    back = load_scan(tmp_path)
    assert scan_to_dict(back) == scan_to_dict(scan)
    assert back.frame_path(back.frames[1]) == tmp_path / "frames/laser_0001.tif"


def _broken(tmp_path, mutate):
    d = scan_to_dict(_scan(tmp_path))
    mutate(d)
    (tmp_path / "scan.json").write_text(json.dumps(d))
    with pytest.raises(InputError) as exc:
        load_scan(tmp_path)
    return str(exc.value)


@pytest.mark.parametrize("mutate, field", [
    (lambda d: d.pop("camera"), "camera"),
    (lambda d: d.update(version=99), "version"),
    (lambda d: d["camera"].update(fx=float("nan")), "camera.fx"),
    (lambda d: d["camera"].update(fx=-5.0), "camera.fx"),
    (lambda d: d["camera"].update(cam_to_table=np.zeros((4, 4)).tolist()), "camera.cam_to_table"),
    (lambda d: d["lasers"][0].update(normal=[0, 0, 0]), "lasers[0].normal"),
    (lambda d: d["frames"][1].update(index=0), "frames"),
    (lambda d: d["frames"].reverse(), "frames"),
    (lambda d: d["frames"][0].update(laser=5), "frames[0].laser"),
    (lambda d: d["image"].update(width=0), "image"),
], ids=["missing-camera", "unknown-version", "nan", "negative-focal", "singular-matrix", "zero-normal",
        "duplicate-frame", "frames-out-of-order", "unknown-laser", "bad-size"])
def test_invalid_scan_json_names_file_and_field(tmp_path, mutate, field):
    msg = _broken(tmp_path, mutate)
    assert "scan.json" in msg
    assert field in msg


def test_laser_plane_through_camera_is_explained(tmp_path):
    def through_camera(d):
        m = np.array(d["camera"]["cam_to_table"])
        d["lasers"][0]["point"] = m[:3, 3].tolist()
    assert "parallel" in _broken(tmp_path, through_camera)


def test_missing_and_malformed_files(tmp_path):
    with pytest.raises(InputError, match="no scan.json"):
        load_scan(tmp_path)
    (tmp_path / "scan.json").write_text("{ not json")
    with pytest.raises(InputError, match="line 1"):
        load_scan(tmp_path)
