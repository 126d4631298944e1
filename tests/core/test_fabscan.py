"""FabScanPi captures: a simulated two-laser scan exported as FabScanPi frames + config, imported
back and reconstructed; FabScanPi's own equations on the exported calibration; bad configs."""

import json
import shutil

import numpy as np
import pytest

from turntable_scanner.core import fabscan
from turntable_scanner.core.errors import InputError
from turntable_scanner.core.images import orient_image, read_frame
from turntable_scanner.core.pipeline import reconstruct
from turntable_scanner.core.scan_format import load_scan
from turntable_scanner.core.triangulate import rotation_about_axis, triangulate


@pytest.fixture(scope="module")
def capture(two_laser_scan, tmp_path_factory):
    src, _ = two_laser_scan
    out = tmp_path_factory.mktemp("fabscan")
    fabscan.export_capture(load_scan(src / "scan_00"), out / "capture", scan_id="20240101-120000")
    return out / "capture"


def test_round_trip_reconstructs_as_accurately_as_the_original(two_laser_scan, capture, tmp_path, tiny_preset):
    src, original = two_laser_scan
    scan = fabscan.import_capture(capture, tmp_path)
    assert scan.orient == ("transpose", "hflip") and scan.encoding == "srgb" and len(scan.lasers) == 2
    assert len(scan.frames) == 120  # 61 pictures per laser, the 360-degree one repeats the first
    report = reconstruct(tmp_path, tiny_preset, truth_path=src / "truth.ply")
    acc, ref = report["accuracy"], original["accuracy"]
    assert acc["forward_pct"] == 100.0
    assert abs(acc["backward_pct"] - ref["backward_pct"]) <= 0.5
    lc = report["laser_consistency"]
    assert lc["warning"] is None and lc["gap_median_mm"] < 0.2
    assert (tmp_path / "cloud_laser_0.ply").exists() and (tmp_path / "cloud_laser_1.ply").exists()


def test_frames_are_stored_raw_as_the_pi_camera_takes_them(two_laser_scan, capture):
    src, _ = two_laser_scan
    scan = load_scan(src / "scan_00")
    raw = read_frame(capture / "20240101-120000" / "raw_laser_0" / "20240101-120000_000.jpg", encoding="srgb")
    assert raw.shape[:2] == (scan.camera.width, scan.camera.height)  # sensor frame: rotated
    turned = orient_image(raw, ("transpose", "hflip"))  # FabScanPi decode_image: cv2.transpose, cv2.flip(1)
    original = read_frame(scan.frame_path(scan.frames[0]))
    assert np.abs(turned - original).mean() < 0.01
    cols = np.nonzero(turned[..., 0] > 0.3)[1]
    assert cols.size and cols.min() >= scan.camera.width / 2 - 1  # laser 0 in the right half (mask_image)


def test_fabscanpis_own_equations_on_the_exported_calibration_agree(capture, tmp_path):
    """FSImageProcessor.compute_point_cloud: Xc = d / (n.x) x, Xwo = R^T Xc - R^T t, Xw = Rz(angle) Xwo,
    angle = j 360 / N; against scan.json's triangulation of the same pixel (pixel centres at +0.5)."""
    cfg = json.loads((capture / "default.config.json").read_text())["calibration"]
    k, r, t = np.array(cfg["camera_matrix"]), np.array(cfg["platform_rotation"]), np.array(cfg["platform_translation"])
    scan = fabscan.import_capture(capture, tmp_path)
    u, v = np.array([400.0, 520.0, 610.0]) * scan.camera.width / 1000, np.array([60.0, 100.0, 150.0])
    n_pics = scan.source["pictures_per_turn"]
    for index in (0, 1):
        pl = cfg["laser_planes"][index]
        x = np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)])
        xc = pl["distance"] / (np.array(pl["normal"]) @ x) * x
        xwo = r.T @ xc - (r.T @ t)[:, None]
        for j in (0, 7, 45):
            xw = rotation_about_axis(360.0 * j / n_pics, np.array([0, 0, 1.0])) @ xwo
            frame = next(f for f in scan.frames if f.laser_id == index and
                         f.file.endswith(f"raw_laser_{index}/20240101-120000_{j:03d}.jpg"))
            ours, ok, _ = triangulate(u + 0.5, v + 0.5, frame.angle_deg, scan.camera, scan.laser(index), scan.turntable)
            assert ok.all()
            np.testing.assert_allclose(ours * 1000.0, xw.T, atol=1e-6)


def _broken(capture, tmp_path, edit):
    bad = tmp_path / "bad"
    shutil.copytree(capture, bad, ignore=shutil.ignore_patterns("*.jpg"))
    for d in ("raw_laser_0", "raw_laser_1"):
        for p in sorted((capture / "20240101-120000" / d).glob("*_00[0-4].jpg")):
            shutil.copy(p, bad / "20240101-120000" / d / p.name)
    cfg = json.loads((bad / "default.config.json").read_text())
    edit(cfg, bad)
    (bad / "default.config.json").write_text(json.dumps(cfg))
    return bad


@pytest.mark.parametrize("edit, field", [
    (lambda c, d: c["calibration"].update(camera_matrix=[]), "calibration.camera_matrix"),
    (lambda c, d: c["calibration"]["laser_planes"][1].update(normal=[0, 0, 0]), "calibration.laser_planes[1].normal"),
    (lambda c, d: c["calibration"]["laser_planes"][0].update(distance="far"), "calibration.laser_planes[0].distance"),
    (lambda c, d: c["calibration"].update(platform_rotation=[[1, 0, 0], [0, 2, 0], [0, 0, 1]]), "calibration.platform_rotation"),
    (lambda c, d: c["calibration"].pop("platform_translation"), "calibration.platform_translation"),
    (lambda c, d: c["camera"].update(rotate="sideways"), "camera.rotate"),
    (lambda c, d: c["laser"].update(numbers=3), "laser.numbers"),
    (lambda c, d: c["camera"]["resolution"].update(width=640), None),  # frames fit neither raw nor turned size
])
def test_bad_config_names_the_file_and_the_field(capture, tmp_path, edit, field):
    bad = _broken(capture, tmp_path, edit)
    with pytest.raises(InputError) as exc:
        fabscan.import_capture(bad, tmp_path / "out")
    if field:
        assert exc.value.field == field and exc.value.path.endswith("default.config.json")
    else:
        assert exc.value.path.endswith(".jpg") and "raw frames of 640x" in str(exc.value)


def test_a_capture_with_some_of_the_lasers_is_a_scan_with_those(capture, tmp_path):
    """raw_laser_1/ alone is a scan made with laser 1 only (FabScanPi scans each laser in its own
    pass when asked): its plane only, even when the other laser is not calibrated."""
    def laser_1_only(c, d):
        shutil.rmtree(d / "20240101-120000" / "raw_laser_0")
        c["calibration"]["laser_planes"][0].update(normal=[0, 0, 0])
    one = _broken(capture, tmp_path, laser_1_only)
    scan = fabscan.import_capture(one, tmp_path / "out", pose=1)
    assert scan.root == tmp_path / "out" / "scan_01" and (scan.root / "scan.json").exists()
    assert [la.id for la in scan.lasers] == [1] and {f.laser_id for f in scan.frames} == {1}
    assert scan.source["lasers"] == [1] and len(scan.frames) == 5
    shutil.copytree(one / "20240101-120000" / "raw_laser_1", one / "20240101-120000" / "raw_laser_2")
    with pytest.raises(InputError, match=r"frames of laser\(s\) \[2\] \(raw_laser_2\), but laser.numbers = 2"):
        fabscan.import_capture(one, tmp_path / "out2")
    for d in ("raw_laser_1", "raw_laser_2"):
        shutil.rmtree(one / "20240101-120000" / d)
    with pytest.raises(InputError, match=r"no frames: expected folders raw_laser_<l>"):
        fabscan.import_capture(one, tmp_path / "out3")


def test_missing_config_is_named(capture, tmp_path):
    bad = _broken(capture, tmp_path, lambda c, d: None)
    (bad / "default.config.json").unlink()
    with pytest.raises(InputError, match="/etc/fabscanpi/default.config.json"):
        fabscan.import_capture(bad, tmp_path / "out")


def test_a_perturbed_laser_plane_is_flagged_by_the_two_laser_consistency(capture, tmp_path, tiny_preset):
    """3 mm on laser 1's plane distance: the two lasers' surfaces part (the 'mesh inside mesh')."""
    good = reconstruct(fabscan.import_capture(capture, tmp_path / "good").root.parent, tiny_preset, until="cloud")
    off = tmp_path / "off"  # the same frames (linked), another config
    off.mkdir()
    (off / "20240101-120000").symlink_to(capture / "20240101-120000")
    cfg_path = off / "default.config.json"
    cfg = json.loads((capture / "default.config.json").read_text())
    cfg["calibration"]["laser_planes"][1]["distance"] += 3.0
    cfg_path.write_text(json.dumps(cfg))
    from turntable_scanner.core.presets import with_overrides
    as_calibrated = with_overrides(tiny_preset, **{"reconstruct.self_calibration": False})
    bad = reconstruct(fabscan.import_capture(off, tmp_path / "bad").root.parent, as_calibrated, until="cloud")
    g, b = good["laser_consistency"], bad["laser_consistency"]
    assert g["warning"] is None and g["gap_median_mm"] < 0.2
    assert b["warning"] and b["gap_median_mm"] > 2.0 and b["nn_median_mm"] > 2.0
    # self-calibration (on by default) closes the gap and says the calibration is off
    fixed = reconstruct(tmp_path / "bad", tiny_preset, out_dir=tmp_path / "fixed", until="cloud")
    sc = fixed["self_calibration"][0]
    assert sc["applied"] and "recalibrate" in sc["warning"] and sc["gap_median_before_mm"] > 2.0
    assert fixed["laser_consistency"]["warning"] is None and fixed["laser_consistency"]["gap_median_mm"] < 0.2
