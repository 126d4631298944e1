"""The Blender rig with two lasers and the realistic camera (tiny renders: slow on a CPU)."""

import json

import numpy as np
import pytest

from turntable_scanner.addon import cli

pytestmark = pytest.mark.render

FINISHED = (cli.EXIT_OK, cli.EXIT_FLAGGED)  # a handful of frames make a poor mesh: flagged is honest


def _preset(tmp_path, base, **over):
    from turntable_scanner.core.presets import load_preset
    p = load_preset(base)
    for dotted, v in over.items():
        section, key = dotted.split(".")
        p[section][key] = v
    path = tmp_path / f"{base}-test.json"
    path.write_text(json.dumps({k: p[k] for k in ("name", "description", "capture", "rig", "reconstruct")}))
    return path


def _stripe_u(path, encoding):
    """Median column of the detected stripe in a frame."""
    from turntable_scanner.core.detect import detect_subpixel, stripe_intensity
    from turntable_scanner.core.images import read_frame
    found = detect_subpixel(stripe_intensity(read_frame(path, encoding=encoding)), threshold=0.08)
    assert len(found) > 20
    return float(np.median(found.u))


def test_two_lasers_and_the_realistic_camera_in_the_blender_rig(tmp_path, capsys):
    """Cycles (no shader compilation): the rig's second laser, the frames through core.sensor_effects
    as JPEG, the checker texture and a calibration error, named and recorded as the analytic
    renderer's."""
    from turntable_scanner.core.images import read_frame
    preset = _preset(tmp_path, "realistic", **{"rig.lasers": 2, "capture.calib_laser_tilt_deg": 0.0})
    out = tmp_path / "c"
    rc = cli.run(["scan", "suzanne", "--out", str(out), "--preset", str(preset), "--frames", "4",
                  "--resolution", "12", "--engine", "cycles", "--samples", "4"])
    assert rc in FINISHED, capsys.readouterr().err
    scan = json.loads((out / "scan_00/scan.json").read_text())
    assert [la["id"] for la in scan["lasers"]] == [0, 1]
    assert [(f["file"], f["laser"]) for f in scan["frames"]] == \
        [(f"frames/laser_{i:04d}.jpg", i // 4) for i in range(8)]
    assert scan["image"]["encoding"] == "srgb" and scan["render"]["file_format"] == "JPEG 8-bit sRGB"
    assert scan["render"]["effects"]["jpeg_quality"] == 90 and scan["render"]["texture"] == "checker"
    w = scan["image"]["width"]
    for step in range(4):  # laser 0 lights the right half of the image, laser 1 the left
        assert _stripe_u(out / "scan_00" / scan["frames"][step]["file"], "srgb") > w / 2
        assert _stripe_u(out / "scan_00" / scan["frames"][4 + step]["file"], "srgb") < w / 2
    # the texture: grey and brown squares under the ambient light
    img = read_frame(out / "scan_00/frames/laser_0000.jpg", encoding="srgb")
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    brown = (r > 0.02) & (r > 1.4 * g) & (g > 1.5 * b)  # (1, 0.55, 0.25) x albedo x ambient
    grey = (g > 0.03) & (abs(r - g) < 0.2 * g) & (abs(g - b) < 0.2 * g)  # the light squares, the background
    assert brown.sum() > 0.02 * brown.size and grey.sum() > 0.02 * grey.size
    report = json.loads((out / "report.json").read_text())
    assert set(report["laser_consistency"]["points"]) == {"0", "1"}


def test_two_laser_eevee_scan_reconstructs_like_an_analytic_one(tmp_path, capsys):
    """Eevee, two lasers: both lasers' points lie on the object and on each other, and each laser's
    stripe is where the analytic renderer puts it."""
    from turntable_scanner.core.mesh_io import read_cloud
    preset = _preset(tmp_path, "quick", **{"rig.lasers": 2})
    out, ray = tmp_path / "e", tmp_path / "r"
    args = ["--preset", str(preset), "--frames", "3", "--resolution", "12", "--no-reconstruct"]
    assert cli.run(["scan", "suzanne", "--out", str(ray), "--engine", "raycast", *args]) == 0
    rc = cli.run(["scan", "suzanne", "--out", str(out), "--engine", "eevee", *args[:-1]])
    assert rc in FINISHED, capsys.readouterr().err
    scan = json.loads((out / "scan_00/scan.json").read_text())
    assert [f["file"] for f in scan["frames"]] == [f["file"] for f in
                                                  json.loads((ray / "scan_00/scan.json").read_text())["frames"]]
    for f in scan["frames"]:
        u_eevee = _stripe_u(out / "scan_00" / f["file"], "linear")
        u_ray = _stripe_u(ray / "scan_00" / f["file"], "linear")
        assert abs(u_eevee - u_ray) < 1.0, (f["file"], u_eevee, u_ray)
    report = json.loads((out / "report.json").read_text())
    assert set(report["laser_consistency"]["points"]) == {"0", "1"}
    from turntable_scanner.core.evaluate import point_to_mesh
    from turntable_scanner.core.mesh_io import read_mesh
    truth = read_mesh(out / "truth.ply")
    for k in (0, 1):  # each laser's points on the object (3 steps: the lasers see different profiles)
        pts = read_cloud(out / f"cloud_laser_{k}.ply")[0]
        d = point_to_mesh(pts, truth) / truth.longest_axis
        assert len(pts) > 50 and np.percentile(d, 95) < 0.01 and np.median(d) < 0.003
