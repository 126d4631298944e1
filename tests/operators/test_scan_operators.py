"""The operators are thin: they run the same ScanJob as the command line."""

import json

import bpy
import pytest

pytestmark = pytest.mark.render


def test_create_rig_builds_its_collection(registered, suzanne):
    ob = suzanne()
    assert bpy.ops.scanner.create_rig() == {"FINISHED"}
    coll = bpy.data.collections["Turntable Scanner Rig"]
    names = {o.name for o in coll.objects}
    assert {"Scanner Camera", "Scanner Laser", "Scanner Turntable"} <= names
    assert bpy.context.scene.camera.name == "Scanner Camera"
    assert ob.parent.name == "Scanner Turntable"
    assert min((ob.matrix_world @ v.co).z for v in ob.data.vertices) == pytest.approx(0.0, abs=1e-6)


def _tiny_settings(out):
    s = bpy.context.scene.turntable_scanner
    s.preset, s.frames, s.resolution_percent, s.engine = "quick", 4, 10, "cycles"
    s.output_dir = str(out)
    return s


def test_scan_operator_matches_the_command_line(registered, tmp_path, suzanne):
    from turntable_scanner.addon import cli
    suzanne()
    s = _tiny_settings(tmp_path / "ui")
    assert bpy.ops.scanner.scan() == {"FINISHED"}
    ui = json.loads((tmp_path / "ui/report.json").read_text())
    assert s.forward_pct == pytest.approx(ui["accuracy"]["forward_pct"])
    assert s.last_report.endswith("report.html")
    assert len(list((tmp_path / "ui/scan_00/frames").glob("*.tif"))) == 4

    # Resume (the panel's second button): frames on disk are reused; a plain Scan refuses to overwrite
    suzanne()
    _tiny_settings(tmp_path / "ui")
    (tmp_path / "ui/scan_00/frames/laser_0003.tif").unlink()
    assert bpy.ops.scanner.scan(resume=True) == {"FINISHED"}
    resumed = json.loads((tmp_path / "ui/report.json").read_text())
    assert (resumed["capture"]["frames_rendered"], resumed["capture"]["frames_reused"]) == (1, 3)
    suzanne()
    _tiny_settings(tmp_path / "ui")
    with pytest.raises(RuntimeError, match="already holds a scan"):
        bpy.ops.scanner.scan()
    # the default output is relative to the .blend file: refused while the file is unsaved
    suzanne()
    bpy.context.scene.turntable_scanner.output_dir = "//scan_result"
    with pytest.raises(RuntimeError, match="not saved"):
        bpy.ops.scanner.scan()

    rc = cli.run(["scan", "suzanne", "--out", str(tmp_path / "cli"), "--preset", "quick", "--frames", "4",
                  "--resolution", "10", "--engine", "cycles"])
    assert rc in (cli.EXIT_OK, cli.EXIT_FLAGGED)
    headless = json.loads((tmp_path / "cli/report.json").read_text())
    assert headless["points"] == ui["points"]
    assert headless["accuracy"]["forward_pct"] == pytest.approx(ui["accuracy"]["forward_pct"], abs=0.01)


def test_scan_operator_without_a_mesh_reports_an_error(registered):
    from turntable_scanner.addon.capture import reset_scene
    reset_scene()
    with pytest.raises(RuntimeError, match="Select a mesh"):
        bpy.ops.scanner.scan()
