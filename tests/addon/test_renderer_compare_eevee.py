"""`compare-renderers` end to end, tiny: Eevee and the analytic renderer on the same rig."""

import json

import pytest

from turntable_scanner.addon import cli

pytestmark = pytest.mark.render


def test_compare_renderers_writes_the_table_and_the_crops(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert cli.run(["compare-renderers", "suzanne", "--out", str(out), "--frames", "2", "--resolution", "15",
                    "--samples", "1", "--crops", "2"]) == cli.EXIT_OK
    data = json.loads((out / "renderers.json").read_text())
    row = data["rows"][0]
    s = row["summary"]
    assert row["object"] == "suzanne" and s["frames"] == 2 and s["points_a"] > 50 and s["points_b"] > 50
    assert s["matched"] > 0.8 * s["points_b"]  # the same rig: most rows pair up
    assert s["dist_a_to_b_pct_L"]["median"] < 0.5
    assert row["timing"]["eevee"]["frames_rendered"] == 2
    assert len(row["worst"]) == 2 and all((out / "suzanne" / w["png"]).exists() for w in row["worst"])
    assert "| suzanne | 2 |" in (out / "renderers.md").read_text()
    assert "renderers.json" in capsys.readouterr().out
