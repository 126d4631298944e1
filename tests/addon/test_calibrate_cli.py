"""`calibrate MESH --out CAL` and `scan --calibration CAL/calibration.json` through the command line
(analytic renderer, small frames)."""

import json

import numpy as np
import pytest

from turntable_scanner.addon import cli


@pytest.fixture(scope="module")
def cal(tmp_path_factory):
    out = tmp_path_factory.mktemp("cal") / "CAL"
    rc = cli.run(["calibrate", "suzanne", "--out", str(out), "--resolution", "25", "--views", "5"])
    assert rc == cli.EXIT_OK
    return out


def test_calibrate_writes_the_calibration_and_its_scores(cal):
    data = json.loads((cal / "calibration.json").read_text())
    assert data["format"] == "turntable-calibration" and data["image"] == {"width": 480, "height": 270}
    assert data["scores"]["reprojection_rms_px"] < 0.3 and abs(data["scores"]["fx_pct"]) < 1.5
    assert data["truth"]["calibration"]["camera"]["fx"] == pytest.approx(data["camera"]["fx"], rel=0.015)
    for name in ("calibration.html", "default.config.json", "settings.json", "frames/calibration_000.tif"):
        assert (cal / name).exists(), name


def test_scan_with_the_calibration_reconstructs_with_it(cal, tmp_path, capsys):
    out = tmp_path / "s"
    rc = cli.run(["scan", "suzanne", "--out", str(out), "--engine", "raycast", "--resolution", "25", "--frames", "40",
                  "--poses", "1", "--calibration", str(cal / "calibration.json")])
    assert rc in (cli.EXIT_OK, cli.EXIT_FLAGGED), capsys.readouterr().err
    scan = json.loads((out / "scan_00" / "scan.json").read_text())
    calibrated = json.loads((cal / "calibration.json").read_text())
    assert scan["camera"] == calibrated["camera"]
    assert np.allclose(scan["lasers"][0]["normal"], calibrated["lasers"][0]["normal"])
    assert scan["truth"]["calibration"]["camera"]["fx"] != scan["camera"]["fx"]  # the rendered rig kept
    report = json.loads((out / "report.json").read_text())
    assert report["accuracy"]["forward_pct"] > 95.0


def test_a_calibration_of_another_image_size_is_refused(cal, tmp_path, capsys):
    rc = cli.run(["scan", "suzanne", "--out", str(tmp_path / "s"), "--engine", "raycast", "--resolution", "20",
                  "--frames", "8", "--poses", "1", "--calibration", str(cal / "calibration.json")])
    assert rc == cli.EXIT_INPUT
    assert "calibrate with the scan's preset and resolution" in capsys.readouterr().err


@pytest.mark.parametrize("flags", [["--calibrate"], ["--calibration", "x.json"]])
def test_a_calibration_of_a_multi_pose_scan_is_refused_before_any_frame(tmp_path, capsys, flags):
    """Each pose's rig is sized to the object as it lies in that pose: one calibration is one rig."""
    out = tmp_path / "s"
    rc = cli.run(["scan", "suzanne", "--out", str(out), "--engine", "raycast", "--frames", "8", "--poses", "auto", *flags])
    assert rc == cli.EXIT_INPUT
    assert "expected --poses 1 with --calibration or --calibrate" in capsys.readouterr().err
    assert not (out / "scan_00").exists()


def test_scan_calibrate_calibrates_its_own_rig_first(tmp_path, capsys):
    out = tmp_path / "s"
    rc = cli.run(["scan", "suzanne", "--out", str(out), "--engine", "raycast", "--resolution", "25", "--frames", "40",
                  "--poses", "1", "--calibrate", "--calibration-views", "5"])
    assert rc in (cli.EXIT_OK, cli.EXIT_FLAGGED), capsys.readouterr().err
    calibrated = json.loads((out / "calibration" / "calibration.json").read_text())
    assert calibrated["source"]["engine"] == "raycast" and calibrated["image"] == {"width": 480, "height": 270}
    scan = json.loads((out / "scan_00" / "scan.json").read_text())
    assert scan["camera"] == calibrated["camera"] and "calibration" in scan["truth"]
    assert json.loads((out / "report.json").read_text())["accuracy"]["forward_pct"] > 95.0
    assert "reprojection_rms_px" in capsys.readouterr().err  # the calibration's scores, beside the scan's output


def test_scan_calibrate_and_calibration_together_are_refused(tmp_path, capsys):
    rc = cli.run(["scan", "suzanne", "--out", str(tmp_path / "s"), "--calibrate", "--calibration", "x.json"])
    assert rc == cli.EXIT_INPUT
    assert "expected one of them" in capsys.readouterr().err


@pytest.mark.parametrize("argv, message", [
    (["calibrate", "--out", "CAL"], "expected MESH"),
    (["calibrate", "suzanne", "--from", "fabscan", ".", "--out", "CAL"], "expected MESH"),
    (["calibrate", "--from", "horus", ".", "--out", "CAL"], "unknown scanner 'horus'"),
])
def test_calibrate_takes_a_mesh_or_a_real_capture(argv, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert cli.run(argv) == cli.EXIT_INPUT
    assert message in capsys.readouterr().err
