"""Horus/Ciclop captures: a simulated two-laser scan exported as Horus frames + settings.json,
imported back and reconstructed; Horus's own equations on the exported calibration; bad files."""

import json
import shutil

import numpy as np
import pytest

from turntable_scanner.core import horus
from turntable_scanner.core.errors import InputError
from turntable_scanner.core.pipeline import reconstruct
from turntable_scanner.core.scan_format import load_scan
from turntable_scanner.core.triangulate import rotation_about_axis, triangulate


@pytest.fixture(scope="module")
def capture(two_laser_scan, tmp_path_factory):
    src, _ = two_laser_scan
    out = tmp_path_factory.mktemp("horus") / "capture"
    horus.export_capture(load_scan(src / "scan_00"), out)
    return out


def test_round_trip_reconstructs_as_accurately_as_the_original(two_laser_scan, capture, tmp_path, tiny_preset):
    src, original = two_laser_scan
    scan = horus.import_capture(capture, tmp_path)
    assert scan.orient == () and len(scan.lasers) == 2 and len(scan.frames) == 120
    assert sorted({f.file.split("/")[-2] for f in scan.frames}) == ["laser_left", "laser_right"]
    report = reconstruct(tmp_path, tiny_preset, truth_path=src / "truth.ply")
    acc, ref = report["accuracy"], original["accuracy"]
    assert acc["forward_pct"] == 100.0
    assert abs(acc["backward_pct"] - ref["backward_pct"]) <= 0.5
    assert report["laser_consistency"]["warning"] is None


def test_horus_own_equations_on_the_exported_calibration_agree(capture, tmp_path):
    """point_cloud_generation: Xc = d / (n.x) x, Xwo = R^T Xc - R^T t, Xw = Rz(-theta) Xwo with
    theta = step x motor_step; against scan.json's triangulation of the same pixel."""
    data = json.loads((capture / "settings.json").read_text())
    cs = {k: v["value"] for k, v in data["calibration_settings"].items()}
    k, r, t = np.array(cs["camera_matrix"]), np.array(cs["rotation_matrix"]), np.array(cs["translation_vector"])
    step = data["profile_settings"]["motor_step_scanning"]["value"]
    scan = horus.import_capture(capture, tmp_path)
    u, v = np.array([120.0, 200.0, 260.0]), np.array([60.0, 100.0, 150.0])
    for index, side in enumerate(("left", "right")):
        n, d = np.array(cs[f"normal_{side}"]), cs[f"distance_{side}"]
        x = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)])
        xwo = r.T @ (d / (n @ x) * x) - (r.T @ t)[:, None]
        for j in (0, 13, 50):
            xw = rotation_about_axis(-j * step, np.array([0, 0, 1.0])) @ xwo
            frame = next(f for f in scan.frames if f.file.endswith(f"laser_{side}/{j:04d}.png"))
            ours, ok, _ = triangulate(u + 0.5, v + 0.5, frame.angle_deg, scan.camera, scan.laser(index), scan.turntable)
            np.testing.assert_allclose(ours * 1000.0, xw.T, atol=1e-6)


def _broken(capture, tmp_path, edit):
    bad = tmp_path / "bad"
    bad.mkdir()
    for d in ("laser_left", "laser_right"):
        (bad / d).mkdir()
        for p in sorted((capture / d).glob("000[0-4].png")):
            shutil.copy(p, bad / d / p.name)
    data = json.loads((capture / "settings.json").read_text())
    edit(data)
    (bad / "settings.json").write_text(json.dumps(data))
    return bad


@pytest.mark.parametrize("edit, field", [
    (lambda s: s["calibration_settings"].pop("rotation_matrix"), "calibration_settings.rotation_matrix"),
    (lambda s: s["calibration_settings"]["normal_left"].update(value=[0.0, 0.0, 0.0]),
     "calibration_settings.normal_left.value"),
    (lambda s: s["calibration_settings"].update(camera_matrix=[[1, 0, 0]]), "calibration_settings.camera_matrix"),
    (lambda s: s["calibration_settings"]["camera_matrix"].update(value=[[1, 0], [0, 1]]),
     "calibration_settings.camera_matrix.value"),
    (lambda s: s["calibration_settings"]["translation_vector"].update(value=[1.0, "x", 3.0]),
     "calibration_settings.translation_vector.value"),
    (lambda s: s["profile_settings"]["motor_step_scanning"].update(value=0), "profile_settings.motor_step_scanning.value"),
    (lambda s: s["machine_settings"]["machine_diameter"].update(value=-5), "machine_settings.machine_diameter.value"),
])
def test_bad_calibration_names_the_file_and_the_field(capture, tmp_path, edit, field):
    with pytest.raises(InputError) as exc:
        horus.import_capture(_broken(capture, tmp_path, edit), tmp_path / "out")
    assert exc.value.field == field and exc.value.path.endswith("settings.json")


def test_laser_off_frames_are_matched_to_both_lasers_by_step(capture, tmp_path):
    bad = _broken(capture, tmp_path, lambda s: None)
    (bad / "no_laser").mkdir()
    for p in sorted((bad / "laser_left").glob("*.png")):
        shutil.copy(p, bad / "no_laser" / p.name)
    scan = horus.import_capture(bad, tmp_path / "out")
    assert [f.angle_deg for f in scan.laser_off] == sorted({f.angle_deg for f in scan.frames})
    from turntable_scanner.core.cloud_builder import CloudBuilder
    b = CloudBuilder(scan, {})
    for f in scan.frames:  # no_laser/NNNN.png are copies of laser_left/NNNN.png: each step finds its own
        left = next(g for g in scan.frames if g.laser_id == 0 and g.angle_deg == f.angle_deg)
        np.testing.assert_array_equal(b.background(f).pixels, b.load(left).pixels)


def test_a_capture_with_one_laser_is_a_scan_with_that_laser(capture, tmp_path):
    """laser_right/ alone: a scan made with laser 1 only; the left laser's plane is not needed."""
    def no_left(s):
        s["calibration_settings"]["normal_left"].update(value=[0.0, 0.0, 0.0])
    one = _broken(capture, tmp_path, no_left)
    shutil.rmtree(one / "laser_left")
    scan = horus.import_capture(one, tmp_path / "out", pose=2)
    assert scan.root == tmp_path / "out" / "scan_02"
    assert [la.id for la in scan.lasers] == [1] and {f.laser_id for f in scan.frames} == {1}
    assert scan.source["lasers"] == [1]
    shutil.rmtree(one / "laser_right")
    with pytest.raises(InputError, match="no laser frames: expected folders laser_left/ and/or laser_right/"):
        horus.import_capture(one, tmp_path / "out2")
