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
