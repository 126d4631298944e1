"""The import-scan / export-scan commands: a simulated two-laser scan through FabScanPi and Horus
captures and back, with exit codes."""

import json

import pytest

from turntable_scanner.addon.cli import run


@pytest.mark.parametrize("fmt", ["fabscan", "horus"])
def test_export_then_import_round_trip(two_laser_scan, tmp_path, fmt, capsys):
    src, original = two_laser_scan
    assert run(["export-scan", str(src), "--to", fmt, "--out", str(tmp_path / "cap")]) == 0
    code = run(["import-scan", str(tmp_path / "cap"), "--from", fmt, "--out", str(tmp_path / "res"),
                "--preset", "quick", "--truth", str(src / "truth.ply")])
    assert code == 0
    report = json.loads((tmp_path / "res" / "report.json").read_text())
    assert report["accuracy"]["forward_pct"] == 100.0
    assert abs(report["accuracy"]["backward_pct"] - original["accuracy"]["backward_pct"]) <= 0.5
    assert "Two-laser consistency" in (tmp_path / "res" / "report.html").read_text()
    assert (tmp_path / "res" / "scan_00" / "scan.json").exists()


def test_import_of_a_folder_without_config_exits_2(tmp_path, capsys):
    (tmp_path / "raw_laser_0").mkdir()
    assert run(["import-scan", str(tmp_path), "--from", "fabscan", "--out", str(tmp_path / "o")]) == 2
    assert "default.config.json" in capsys.readouterr().err
    assert run(["import-scan", str(tmp_path), "--from", "horus", "--out", str(tmp_path / "o")]) == 2


def test_no_self_calibration_turns_it_off(two_laser_scan, tmp_path, capsys):
    src, _ = two_laser_scan
    for flag, out in (([], "on"), (["--no-self-calibration"], "off")):
        assert run(["reconstruct", str(src), "--out", str(tmp_path / out), "--preset", "quick", "--until", "cloud",
                    *flag]) == 0
    on, off = (json.loads((tmp_path / d / "report.json").read_text())["self_calibration"] for d in ("on", "off"))
    assert on[0]["scan"] == "scan_00" and not on[0]["applied"] and "already agree" in on[0]["reason"]
    assert off == [{"scan": "scan_00", "applied": False,
                    "reason": "off (reconstruct.self_calibration false, --no-self-calibration)"}]
