"""The command line: one parser, exit codes, and the same handler behind `blender --command`."""

import json


from turntable_scanner.addon import cli


def test_help_and_usage_errors(capsys):
    assert cli.run(["--help"]) == 0
    assert "scan" in capsys.readouterr().out
    assert cli.run(["scan"]) == cli.EXIT_INPUT  # MESH and --out missing
    assert cli.run(["frobnicate"]) == cli.EXIT_INPUT


def test_presets_lists_the_shipped_presets(capsys):
    assert cli.run(["presets"]) == 0
    out = capsys.readouterr().out
    for name in ("default", "demo", "quick", "report-2020"):
        assert name in out


def test_evaluate_writes_json_and_flags_bad_meshes(tmp_path, icosphere, capsys):
    from turntable_scanner.core.mesh_io import TriMesh, write_mesh
    truth = write_mesh(icosphere, tmp_path / "truth.ply")
    good = write_mesh(icosphere, tmp_path / "good.obj")
    bad = write_mesh(TriMesh(icosphere.vertices * 1.2, icosphere.faces), tmp_path / "bad.stl")
    assert cli.run(["evaluate", "--truth", str(truth), "--mesh", str(good), "--json", str(tmp_path / "a.json")]) == 0
    assert json.loads((tmp_path / "a.json").read_text())["forward_pct"] == 100.0
    assert cli.run(["evaluate", "--truth", str(truth), "--mesh", str(bad)]) == cli.EXIT_FLAGGED


def test_input_errors_exit_2_and_name_the_file(tmp_path, capsys):
    assert cli.run(["evaluate", "--truth", str(tmp_path / "nope.ply"), "--mesh", str(tmp_path / "x.ply")]) == 2
    assert "nope.ply" in capsys.readouterr().err
    assert cli.run(["reconstruct", str(tmp_path)]) == 2
    assert "no scan here" in capsys.readouterr().err
    empty = tmp_path / "empty.ply"
    empty.write_text("ply\nformat ascii 1.0\nelement vertex 0\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n")
    assert cli.run(["scan", str(empty), "--out", str(tmp_path / "o"), "--engine", "raycast"]) == 2
    assert "empty.ply" in capsys.readouterr().err


def test_raycast_scan_and_reconstruct_from_disk(tmp_path, capsys):
    out = tmp_path / "r"
    args = ["scan", "suzanne", "--out", str(out), "--preset", "quick", "--frames", "24", "--resolution", "15",
            "--engine", "raycast"]
    assert cli.run(args) == 0
    first = json.loads((out / "report.json").read_text())
    text = capsys.readouterr()
    assert "forward" in text.out and "frame 24/24" in text.err
    assert cli.run(args) == 2  # the same --out again without --resume
    assert "--resume" in capsys.readouterr().err
    assert cli.run(["reconstruct", str(out), "--preset", "quick"]) == 0
    again = json.loads((out / "report.json").read_text())
    assert again["accuracy"]["forward_pct"] == first["accuracy"]["forward_pct"]
    assert again["mesh"] == first["mesh"]


def test_blender_command_handler_is_the_same_parser(monkeypatch, capsys):
    """`blender --command turntable_scanner ...` calls the handler registered on enable."""
    import bpy
    import turntable_scanner as extension
    captured = {}

    def fake_register(name, handler):
        captured[name] = handler
        return ("handle", name)

    monkeypatch.setattr(bpy.utils, "register_cli_command", fake_register, raising=False)
    monkeypatch.setattr(bpy.utils, "unregister_cli_command", lambda handle: None, raising=False)
    extension.register()
    try:
        handler = captured["turntable_scanner"]
        assert handler(["presets"]) == 0
        assert "report-2020" in capsys.readouterr().out
        assert handler(["scan"]) == cli.EXIT_INPUT
    finally:
        extension.unregister()


def test_real_register_cli_command_accepts_the_handler():
    import bpy
    from turntable_scanner.addon.cli import blender_command
    handle = bpy.utils.register_cli_command("turntable_scanner_probe", blender_command)
    bpy.utils.unregister_cli_command(handle)


def test_internal_errors_exit_1_with_one_line(monkeypatch, capsys, tmp_path):
    from turntable_scanner.core import pipeline

    def boom(*a, **k):
        raise RuntimeError("kaboom")

    monkeypatch.setattr(pipeline, "reconstruct", boom)
    (tmp_path / "scan.json").write_text("{}")
    assert cli.run(["reconstruct", str(tmp_path)]) == cli.EXIT_INTERNAL
    err = capsys.readouterr().err
    assert "kaboom" in err and "--debug" in err and "Traceback" not in err
    assert cli.run(["--debug", "reconstruct", str(tmp_path)]) == cli.EXIT_INTERNAL
    assert "Traceback" in capsys.readouterr().err


def test_driver_modes_flags_and_csv(tmp_path, capsys):
    """frames -> clouds only, clouds -> mesh only, report flags and the verification CSV."""
    import open3d as o3d
    out = tmp_path / "s"
    assert cli.run(["scan", "suzanne", "--out", str(out), "--preset", "quick", "--frames", "72",
                    "--resolution", "15", "--engine", "raycast", "--no-reconstruct"]) == 0
    clouds = tmp_path / "clouds"
    csv = tmp_path / "results.csv"
    assert cli.run(["reconstruct", str(out), "--preset", "quick", "--until", "cloud", "--out", str(clouds),
                    "--pixel-skip", "2", "--threshold", "0.1"]) == 0
    assert (clouds / "cloud.ply").exists() and not (clouds / "mesh.ply").exists()
    attrs = o3d.t.io.read_point_cloud(str(clouds / "cloud.ply")).point
    assert "confidence" in attrs and "laser_id" in attrs and "normals" in attrs
    report = json.loads((clouds / "report.json").read_text())
    assert report["preset"]["reconstruct"]["pixel_skip"] == 2 and report["preset"]["reconstruct"]["threshold"] == 0.1
    for mesher in ("poisson", "ball_pivoting"):
        rc = cli.run(["mesh", str(clouds / "cloud.ply"), "--out", str(tmp_path / mesher), "--mesher", mesher,
                      "--truth", str(out / "truth.ply"), "--csv", str(csv)])
        assert rc in (cli.EXIT_OK, cli.EXIT_FLAGGED)
        acc = json.loads((tmp_path / mesher / "report.json").read_text())["accuracy"]
        print(mesher, acc["forward_pct"], acc["backward_pct"])
        assert acc["forward_pct"] > 90
    rows = csv.read_text().splitlines()
    assert len(rows) == 3 and rows[0].startswith("object,preset,detector,mesher")
    assert ",poisson," in rows[1] and ",ball_pivoting," in rows[2]
    assert cli.run(["mesh", str(clouds / "cloud.ply"), "--out", str(tmp_path / "g"), "--mesher", "grid"]) == 2
    assert "grid mesher needs the scan" in capsys.readouterr().err


def test_poses_flag_scans_registers_and_reports_each_pose(tmp_path, capsys):
    assert cli.run(["scan", "suzanne", "--out", str(tmp_path / "bad"), "--engine", "raycast", "--poses", "q90"]) == 2
    assert "--poses" in capsys.readouterr().err
    out = tmp_path / "two"
    rc = cli.run(["scan", "suzanne", "--out", str(out), "--engine", "raycast", "--preset", "quick", "--frames", "90",
                  "--resolution", "25", "--poses", "x180", "--pose-seed", "2"])
    report = json.loads((out / "report.json").read_text())
    poses = report["registration"]["poses"]
    assert [p["scan"] for p in poses] == ["scan_00", "scan_01"] and poses[1]["status"] == "ok"
    assert rc == cli.EXIT_OK and poses[1]["rotation_error_deg"] < 0.5
    printed = capsys.readouterr()
    assert "pose scan_01: ok" in printed.out
    assert report["scans"][1]["pose"]["label"] == "x180"
    # progress lines name the pose; the summary says where the result is and how to open it
    assert "pose 1/2  frame 90/90" in printed.err and "pose 2/2  frame 90/90" in printed.err
    assert f"Open the report in a browser: {(out / 'report.html').resolve().as_uri()}" in printed.out
    assert f"Import Result, with the output folder {out}" in printed.out
    assert "points: pose 1: " in printed.out and "{'" not in printed.out  # counts in words, no Python dict


def test_scan_without_reconstruction_names_every_pose_folder(tmp_path, capsys):
    out = tmp_path / "s"
    assert cli.run(["scan", "suzanne", "--out", str(out), "--preset", "quick", "--frames", "8", "--resolution", "10",
                    "--engine", "raycast", "--poses", "2", "--no-reconstruct"]) == 0
    said = capsys.readouterr().out
    assert str(out / "scan_00") in said and str(out / "scan_01") in said
