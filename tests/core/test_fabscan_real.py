"""A real FabScanPi capture (tests/data/fabscanpi_bust: eleven frames of a plaster bust, laser 0,
GPL-2.0, see its SOURCES.md): the laser on the scanner's walls is background, not an object larger
than the turntable."""

from pathlib import Path

from turntable_scanner.core import fabscan
from turntable_scanner.core.pipeline import reconstruct
from turntable_scanner.core.presets import load_preset
from turntable_scanner.core.validate import flag_reasons

CAPTURE = Path(__file__).resolve().parents[1] / "data" / "fabscanpi_bust"


def test_the_scanners_walls_are_background_on_a_real_capture(tmp_path):
    scan = fabscan.import_capture(CAPTURE, tmp_path / "bust")
    assert len(scan.frames) == 10 and scan.source["laser_passes"] == "separate"
    report = reconstruct(tmp_path / "bust", load_preset("default"), until="cloud")
    checks = report["checks"]
    # the walls' stripe: several % of the stripe points, outside the working cylinder (flagged before)
    assert checks["points_background"] > 0.05 * checks["points_above_floor"], checks
    assert checks["points_outside_turntable"] < 0.01 * checks["points_above_floor"], checks
    assert not flag_reasons(report), flag_reasons(report)
