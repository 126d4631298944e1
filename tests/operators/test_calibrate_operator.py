"""The Calibrate panel's operator (the same CalibrationCapture as `calibrate --engine eevee`; Cycles
here, the faster on a CPU): its scores in the panel's table, the scene put back, and "Use This
Calibration" for the Scan. Tiny frames: the calibration's accuracy is docs/calibration.md's."""

import json

import bpy
import pytest

pytestmark = pytest.mark.render


def _tiny(out):
    s = bpy.context.scene.turntable_scanner
    s.preset, s.frames, s.resolution_percent, s.engine, s.poses = "quick", 4, 15, "cycles", "1"
    s.calib_views, s.calib_sweep_deg, s.calib_held, s.calib_samples = 3, 30.0, False, 16
    s.output_dir = str(out)
    return s


def test_calibrate_fills_the_table_and_the_scan_uses_it(registered, tmp_path, suzanne):
    from turntable_scanner.addon.calibration_rig import BOARD
    ob = suzanne()
    s = _tiny(tmp_path / "ui")
    assert bpy.ops.scanner.calibrate() == {"FINISHED"}
    cal = tmp_path / "ui" / "calibration" / "calibration.json"
    assert s.calibration_file == str(cal) and cal.exists()
    rows = {r.name: r for r in s.calibration_scores}
    assert {"reprojection_rms_px", "fx_pct", "cx_px", "axis_deg", "laser_0_normal_deg", "distortion_px"} <= set(rows)
    assert rows["reprojection_rms_px"].value < 0.2 and rows["reprojection_rms_px"].ok
    assert s.calib_status.startswith("Done") and not s.calib_running
    assert BOARD not in bpy.data.objects and not ob.hide_render  # the scene as it was
    data = json.loads(cal.read_text())
    assert data["source"]["engine"] == "cycles" and len(data["frames"]) == 6
    assert bpy.context.scene.cycles.samples == 1  # the Scan's samples back (the lit frames had 16)

    s.use_calibration, s.poses = True, "2"  # two poses: one rig for both, the calibration's
    with pytest.raises(RuntimeError, match="rig_size.height': pose 1 \\(x180\\)|rig_size.radius': pose 1 \\(x180\\)"):
        bpy.ops.scanner.scan()  # calibrated with the object standing only (the panel's poses were 1)
    assert bpy.ops.scanner.calibrate() == {"FINISHED"}  # calibrated for the two poses now
    data = json.loads(cal.read_text())
    assert data["rig_size"]["pose_labels"] == ["identity", "x180"]
    assert bpy.ops.scanner.scan() == {"FINISHED"}
    for k in (0, 1):
        scan = json.loads((tmp_path / "ui" / f"scan_{k:02d}" / "scan.json").read_text())
        assert scan["camera"] == data["camera"] and "calibration" in scan["truth"]
        assert scan["truth"]["calibration"]["camera"] == data["truth"]["calibration"]["camera"]  # rendered with it
        assert scan["render"]["rig_size"] == {"radius": data["rig_size"]["radius"], "height": data["rig_size"]["height"]}
    assert s.forward_pct > 0


def _small_calibration(path, width=100, height=50):
    """A calibration.json of a 100x50 camera (default): readable, and of another size than any scan here."""
    import numpy as np
    from turntable_scanner.core.calibration_output import FORMAT, VERSION, rig_blocks
    from turntable_scanner.core.scan_format import Camera, Laser, Turntable
    m = np.eye(4)
    m[2, 3] = -5.0
    blocks = rig_blocks(Camera(width, height, 100.0, 100.0, width / 2, height / 2, (0.0,) * 5, m),
                        [Laser(0, np.array([1.0, 0.0, 0.0]), np.array([1.0, 0.0, 0.0]))], Turntable(1.0, 1.0))
    path.write_text(json.dumps({"format": FORMAT, "version": VERSION, "units": "m", **blocks}))
    return path


def test_a_calibration_of_another_size_is_refused_before_the_scan_renders(registered, tmp_path, suzanne):
    suzanne()
    s = _tiny(tmp_path / "ui")
    cal = _small_calibration(tmp_path / "calibration.json")
    s.calibration_file, s.use_calibration = str(cal), True
    with pytest.raises(RuntimeError, match="calibrated for 100x50 frames"):
        bpy.ops.scanner.scan()
    assert not list((tmp_path / "ui").glob("scan_00/frames/*"))


def test_a_calibration_without_its_rig_size_is_refused_for_several_poses(registered, tmp_path, suzanne):
    """Several poses render with one rig, the calibration's: one that does not record what its rig
    was sized for (written by an earlier version) is refused before anything renders."""
    from turntable_scanner.core.rig_geometry import image_size
    suzanne()
    s = _tiny(tmp_path / "ui")
    s.poses = "auto"
    w, h = image_size(s.preset_dict())
    cal = _small_calibration(tmp_path / "calibration.json", w, h)
    s.calibration_file, s.use_calibration = str(cal), True
    with pytest.raises(RuntimeError, match="does not record the rig it was sized for"):
        bpy.ops.scanner.scan()
    assert not list((tmp_path / "ui").glob("scan_00/frames/*"))


def test_calibrate_without_a_mesh_reports_an_error(registered):
    from turntable_scanner.addon.capture import reset_scene
    reset_scene()
    with pytest.raises(RuntimeError, match="Select the mesh"):
        bpy.ops.scanner.calibrate()


def test_the_calibrate_panel_draws_its_table(registered, suzanne):
    from turntable_scanner.addon.panel_picture import record_panels
    suzanne()
    s = bpy.context.scene.turntable_scanner
    row = s.calibration_scores.add()
    row.name, row.value, row.bar, row.ok = "cx_px", 0.2, 1.5, True
    s.calibration_file = "/tmp/CAL/calibration.json"
    drawn = dict((p.bl_label, items) for p, items in record_panels(bpy.context))
    labels = {item.text for item in drawn["Calibrate"]}
    assert {"Calibrate", "Score", "cx px", "0.2", "1.5"} <= labels
