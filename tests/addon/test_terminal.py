"""The terminal of a successful run: no error lines (Blender's EGL start-up lines go to the debug
log), progress lines that name the pose. A fresh process: Blender makes its OpenGL context once per
process, so only a new one prints the EGL lines."""

import os
import re
import subprocess
import sys

import pytest

pytestmark = pytest.mark.render


def test_a_successful_eevee_scan_prints_no_error_line_and_names_each_pose(tmp_path):
    log = tmp_path / "native.log"
    env = {**os.environ, "TURNTABLE_SCANNER_LOG": str(log)}
    run = subprocess.run([sys.executable, "-m", "turntable_scanner.addon.cli", "scan", "suzanne", "--out",
                          str(tmp_path / "out"), "--engine", "eevee", "--preset", "quick", "--poses", "2", "--frames", "1",
                          "--resolution", "10", "--samples", "1", "--no-reconstruct"],
                         capture_output=True, text=True, timeout=300, env=env)
    assert run.returncode == 0, run.stderr
    terminal = (run.stdout + run.stderr).splitlines()
    assert not [line for line in terminal if re.search(r"Error|EGL", line)], terminal
    progress = [line for line in terminal if "frame 1/1" in line]
    assert [line.split("  ")[0] for line in progress] == ["pose 1/2", "pose 2/2"], terminal
    if log.exists():  # where Blender printed its EGL lines (headless Linux), they are in the debug log
        assert "first Eevee render" in log.read_text()
