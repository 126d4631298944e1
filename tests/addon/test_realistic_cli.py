"""`scan --preset realistic --engine raycast` end to end through the command line: JPEG frames with
noise, blur, speckle and a texture, a laser plane 0.3 degrees off in scan.json, reconstructed."""

import json

import numpy as np

from turntable_scanner.addon import cli


def test_realistic_raycast_scan_runs_end_to_end_and_reconstructs(tmp_path, capsys):
    out = tmp_path / "r"
    rc = cli.run(["scan", "suzanne", "--out", str(out), "--preset", "realistic", "--frames", "60",
                  "--resolution", "20", "--engine", "raycast"])
    assert rc in (cli.EXIT_OK, cli.EXIT_FLAGGED), capsys.readouterr().err
    data = json.loads((out / "scan_00" / "scan.json").read_text())
    assert data["image"]["encoding"] == "srgb"
    assert all(f["file"].endswith(".jpg") for f in data["frames"])
    fx = data["render"]["effects"]
    assert fx["frame_format"] == "jpeg" and fx["jpeg_quality"] == 90 and fx["blur_px"] == 1.0
    assert data["render"]["ambient"] == 0.1 and data["render"]["texture"] == "checker"
    true_n = np.asarray(data["truth"]["calibration"]["lasers"][0]["normal"])
    written_n = np.asarray(data["lasers"][0]["normal"])
    assert abs(np.degrees(np.arccos(min(1.0, abs(true_n @ written_n)))) - 0.3) < 1e-6
    report = json.loads((out / "report.json").read_text())
    acc = report["accuracy"]
    # 60 frames at 384x216 of a realistic camera: a mesh close to the object, not a perfect one
    assert acc["forward_pct"] > 95.0 and acc["backward_pct"] > 60.0
    assert report["points"]["after_cluster_filter"] > 3000
