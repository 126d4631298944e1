"""`scan --preset realistic --engine raycast` end to end through the command line: JPEG frames with
noise, blur, speckle and a texture, a laser plane 0.3 degrees off in scan.json, reconstructed."""

import json

import numpy as np
import pytest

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


def test_mesh_texture_scans_the_files_own_colours(tmp_path, capsys):
    import open3d as o3d
    from turntable_scanner.core.images import read_frame
    from turntable_scanner.core.mesh_io import read_face_colors, read_mesh
    from turntable_scanner.core.presets import load_preset
    m = o3d.geometry.TriangleMesh.create_sphere(radius=0.1, resolution=24)
    v = np.asarray(m.vertices)
    m.vertex_colors = o3d.utility.Vector3dVector(np.where(v[:, 2:3] > 0, [0.3, 0.9, 0.3], [0.8, 0.8, 0.8]))
    path = tmp_path / "painted.ply"
    o3d.io.write_triangle_mesh(str(path), m)
    colors = read_face_colors(path)
    assert colors.shape == (len(read_mesh(path).faces), 3)
    assert colors[:, 1].max() == pytest.approx(0.9 ** 2.2, rel=0.05)  # sRGB colours, as linear albedo
    p = load_preset("quick")
    p["capture"].update({"texture": "mesh", "engine": "raycast"})
    preset = tmp_path / "mesh-colours.json"
    preset.write_text(json.dumps({k: p[k] for k in ("capture", "rig", "reconstruct")}))
    out = tmp_path / "s"
    assert cli.run(["scan", str(path), "--out", str(out), "--preset", str(preset), "--frames", "2",
                    "--resolution", "15", "--no-reconstruct"]) == 0
    assert json.loads((out / "scan_00/scan.json").read_text())["render"]["texture"] == "mesh"
    img = read_frame(out / "scan_00/frames/laser_0000.tif")
    lit = img[..., 1] > 0.003
    green = lit & (img[..., 1] > 2 * img[..., 2])
    grey = lit & (abs(img[..., 1] - img[..., 2]) < 0.1 * img[..., 1])
    assert green.sum() > 100 and grey.sum() > 100
    # a mesh without colours is a clear error naming the key
    assert cli.run(["scan", "suzanne", "--out", str(tmp_path / "x"), "--preset", str(preset), "--frames", "2",
                    "--resolution", "15"]) == cli.EXIT_INPUT
    assert "capture.texture" in capsys.readouterr().err


def test_realistic_frames_split_over_two_processes_are_the_bytes_of_one(tmp_path, capsys):
    """Noise and speckle are seeded per frame: two processes (--jobs 2) write the frames one does,
    for both lasers."""
    from turntable_scanner.core.presets import load_preset
    p = load_preset("realistic")
    p["rig"]["lasers"] = 2
    preset = tmp_path / "two-laser-realistic.json"
    preset.write_text(json.dumps({k: p[k] for k in ("capture", "rig", "reconstruct")}))
    args = ["suzanne", "--preset", str(preset), "--frames", "6", "--resolution", "10", "--engine", "raycast",
            "--no-reconstruct"]
    assert cli.run(["scan", *args, "--out", str(tmp_path / "one")]) == cli.EXIT_OK
    assert cli.run(["scan", *args, "--out", str(tmp_path / "two"), "--jobs", "2"]) == cli.EXIT_OK
    frames = {d: {p.name: p.read_bytes() for p in sorted((tmp_path / d).glob("scan_00/frames/*"))}
              for d in ("one", "two")}
    assert len(frames["one"]) == 12 and all(n.endswith(".jpg") for n in frames["one"])
    assert frames["one"] == frames["two"]


def test_the_analytic_renderer_integrates_over_each_pixel_when_the_preset_asks(tmp_path, capsys):
    """`capture.raycast_supersample` N: each pixel the mean of N x N rays over its area, as a camera
    pixel integrates light (recorded in scan.json); a stripe edge is then partly lit pixels, not the
    one ray's all or nothing."""
    from turntable_scanner.core.images import read_frame
    from turntable_scanner.core.presets import load_preset
    lit = {}
    for ss in (1, 3):
        preset = load_preset("default")
        preset["capture"]["raycast_supersample"] = ss
        path = tmp_path / f"ss{ss}.json"
        path.write_text(json.dumps(preset))
        out = tmp_path / f"s{ss}"
        rc = cli.run(["scan", "suzanne", "--out", str(out), "--preset", str(path), "--frames", "4",
                      "--resolution", "15", "--engine", "raycast", "--no-reconstruct"])
        assert rc == cli.EXIT_OK, capsys.readouterr().err
        data = json.loads((out / "scan_00" / "scan.json").read_text())
        assert data["render"].get("supersample", 1) == ss
        red = read_frame(out / "scan_00" / data["frames"][0]["file"])[..., 0]
        lit[ss] = red
    assert not np.array_equal(lit[1], lit[3])
    # the same stripe, its light spread over the pixels it partly covers
    assert abs(lit[3].sum() - lit[1].sum()) < 0.1 * lit[1].sum()
