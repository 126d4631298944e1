"""The Blender UI: rig updates, presets, the per-tick scan (cancel, resume, live preview), the thin
Reconstruct/Evaluate operators against the command line's functions, the teaching view."""

import json
import shutil

import bpy
import numpy as np
import pytest

pytestmark = pytest.mark.render


def _tiny(out, frames=6):
    s = bpy.context.scene.turntable_scanner
    s.preset, s.frames, s.resolution_percent, s.engine = "quick", frames, 10, "cycles"
    s.output_dir = str(out)
    return s


def test_every_panel_draws(registered, suzanne):
    from turntable_scanner.addon import panels
    from turntable_scanner.addon.panel_picture import record_panels
    suzanne()
    bpy.ops.scanner.create_rig()
    drawn = record_panels(bpy.context)
    assert [p.bl_label for p, _ in drawn] == [c.bl_label for c in panels.CLASSES]
    labels = {item.text for _, items in drawn for item in items}
    assert {"Create Rig", "Scan", "Resume", "Reconstruct", "Evaluate", "Import Result", "Open Report"} <= labels


def test_editing_a_setting_updates_the_rig(registered, suzanne):
    ob = suzanne()
    s = bpy.context.scene.turntable_scanner
    assert bpy.ops.scanner.create_rig() == {"FINISHED"}
    assert "UNDO" in bpy.types.SCANNER_OT_create_rig.bl_options
    laser, cam = bpy.data.objects["Scanner Laser"], bpy.data.objects["Scanner Camera"]
    sheet, disc = bpy.data.objects["Scanner Laser Sheet"], bpy.data.objects["Scanner Turntable Disc"]
    assert sheet.parent == laser and sheet.hide_render and len(sheet.data.polygons) > 10
    # the sheet's fan lies in the laser plane the scan records
    from turntable_scanner.core.rig_geometry import build_rig
    geo = build_rig(*_cylinder(ob), 1152, 648, s.preset_dict()["rig"])
    fan = np.array([sheet.matrix_world @ v.co for v in sheet.data.vertices])
    assert np.abs((fan - geo.laser.point) @ geo.laser.normal).max() < 1e-4

    before = laser.matrix_world.translation.copy()
    s.laser_angle_deg = 50.0
    assert (laser.matrix_world.translation - before).length > 0.5
    azimuth = np.degrees(np.arctan2(laser.matrix_world.translation.y, laser.matrix_world.translation.x)
                         - np.arctan2(cam.matrix_world.translation.y, cam.matrix_world.translation.x))
    assert azimuth == pytest.approx(50.0, abs=1e-3)
    s.focal_mm = 85.0
    assert cam.data.lens == pytest.approx(85.0)
    d0 = disc.scale.x
    s.turntable_margin = 2.0
    assert disc.scale.x == pytest.approx(d0 * 2.0 / 1.3, rel=1e-5)
    s.laser_color = (0.0, 1.0, 0.0)
    assert tuple(bpy.data.lights["Scanner Laser"].color) == pytest.approx((0.0, 1.0, 0.0))
    s.resolution_percent = 20
    assert bpy.context.scene.render.resolution_x == 384
    assert min((ob.matrix_world @ v.co).z for v in ob.data.vertices) == pytest.approx(0.0, abs=1e-6)


def _cylinder(ob):
    from turntable_scanner.addon.rig import object_cylinder
    return object_cylinder(ob)


def test_presets_load_into_the_settings_and_user_presets_round_trip(registered, tmp_path, monkeypatch, suzanne):
    from turntable_scanner.addon import user_presets
    from turntable_scanner.core.presets import available, load_preset
    monkeypatch.setattr(user_presets, "user_preset_dir", lambda create=False: tmp_path / "presets")
    suzanne()
    s = bpy.context.scene.turntable_scanner
    for name in available():  # what a loaded preset runs is the preset (every key it gives)
        s.preset = name
        ref, got = load_preset(name), s.preset_dict()
        for section in ("capture", "rig", "reconstruct"):
            assert {k: got[section][k] for k in ref[section]} == ref[section], (name, section)
    s.preset = "report-2020"
    assert (s.detector, s.threshold, s.pixel_skip, s.mesher) == ("report2020", 140.0, 4, "delaunay")

    s.preset = "quick"
    s.frames, s.threshold, s.laser_color, s.poses = 123, 0.1, (1.0, 0.2, 0.0), "auto"
    assert bpy.ops.scanner.save_preset(name="my scan") == {"FINISHED"}
    saved = load_preset(tmp_path / "presets/my scan.json")  # validated by core.presets
    assert saved["capture"]["frames"] == 123 and saved["capture"]["poses"] == "auto"
    assert saved["rig"]["laser_color"] == [1.0, 0.2, 0.0] and saved["reconstruct"]["threshold"] == 0.1
    assert s.preset == "user:my scan"
    assert "user:my scan" in {i for i, _, _ in user_presets.preset_choices()}
    s.preset = "default"
    assert s.frames == load_preset("default")["capture"]["frames"]
    assert bpy.ops.scanner.load_preset(name="user:my scan") == {"FINISHED"}
    assert (s.frames, s.poses, s.threshold) == (123, "auto", pytest.approx(0.1))
    with pytest.raises(RuntimeError, match="not usable as a file name"):
        bpy.ops.scanner.save_preset(name="../escape")
    # a broken user preset is refused with the file and field named
    (tmp_path / "presets/broken.json").write_text(json.dumps({"capture": {"frames": -1}}))
    with pytest.raises(RuntimeError, match="capture.frames"):
        bpy.ops.scanner.load_preset(name="user:broken")


def test_cancelled_scan_resumes_to_the_uninterrupted_result(registered, tmp_path, suzanne):
    from turntable_scanner.addon.live_preview import PREVIEW
    from turntable_scanner.addon.scan_session import ScanSession
    # uninterrupted, through the operator (background mode: execute runs the ticks in a loop)
    suzanne()
    s = _tiny(tmp_path / "whole")
    assert bpy.ops.scanner.scan() == {"FINISHED"}
    whole = json.loads((tmp_path / "whole/report.json").read_text())
    assert s.forward_pct == pytest.approx(whole["accuracy"]["forward_pct"]) and not s.scan_running

    # the modal operator's per-tick function, cancelled after 2 frames, live preview on
    ob = suzanne()
    s = _tiny(tmp_path / "cut")
    session = ScanSession(bpy.context.scene, ob, tmp_path / "cut", s.preset_dict(), live_preview=True)
    counts = []
    for _ in range(2):
        assert session.tick()
        counts.append(len(bpy.data.objects[PREVIEW].data.vertices))
        assert counts[-1] == len(session.job.builder.cloud())
    assert 0 < counts[0] < counts[1]  # the cloud grows as frames arrive
    assert s.scan_progress == pytest.approx(2 / 6) and s.scan_status.startswith("Frame 2/6, ETA")
    session.cancel()
    assert not s.scan_running and "Resume continues" in s.scan_status
    assert len(list((tmp_path / "cut/scan_00/frames").glob("*.tif"))) == 2  # kept on disk
    assert not (tmp_path / "cut/report.json").exists()
    assert bpy.data.objects[PREVIEW].parent.name == "Scanner Turntable"

    # Resume (the panel's button) renders the 4 missing frames and gives the same result
    suzanne()
    _tiny(tmp_path / "cut")
    assert bpy.ops.scanner.scan(resume=True) == {"FINISHED"}
    resumed = json.loads((tmp_path / "cut/report.json").read_text())
    assert (resumed["capture"]["frames_rendered"], resumed["capture"]["frames_reused"]) == (4, 2)
    assert resumed["points"] == whole["points"] and resumed["mesh"] == whole["mesh"]
    assert resumed["accuracy"] == whole["accuracy"]
    assert (tmp_path / "cut/mesh.ply").read_bytes() == (tmp_path / "whole/mesh.ply").read_bytes()

    # Import Result: the heat-map attribute and material
    assert bpy.ops.scanner.import_result(directory=str(tmp_path / "cut")) == {"FINISHED"}
    from turntable_scanner.addon import result_import as ri
    recon, truth = ri.result_objects()
    assert ri.ATTR_ERROR in recon.data.attributes and ri.ATTR_ERROR in truth.data.attributes
    assert recon.data.materials[0].name == ri.MATERIAL

    # the teaching view of a frame: image, stripe pixels, rays, points
    from turntable_scanner.addon import teaching
    s = bpy.context.scene.turntable_scanner
    s.teach_rays = 25
    s.teach_frame = 3  # the slider's update builds the view
    coll = bpy.data.collections[teaching.COLLECTION]
    assert {teaching.PLANE, teaching.PIXELS, teaching.RAYS, teaching.POINTS} <= {o.name for o in coll.objects}
    info = teaching.show_frame(bpy.context.scene, 3)
    assert info["stripe_pixels"] > 20 and info["points"] > 20 and info["rays"] == 25
    assert len(bpy.data.objects[teaching.RAYS].data.edges) == 25
    assert len(bpy.data.objects[teaching.POINTS].data.vertices) == info["points"]
    img = bpy.data.images[teaching.IMAGE]
    assert tuple(img.size) == (192, 108)
    px = np.empty(192 * 108 * 4, np.float32)
    img.pixels.foreach_get(px)
    green = (px[0::4] == 0) & (px[1::4] == 1) & (px[2::4] == 0)
    assert green.sum() == info["stripe_pixels"]
    assert bpy.data.objects["Scanner Turntable"].rotation_euler.z == pytest.approx(np.radians(180.0))
    pts = bpy.data.objects[teaching.POINTS]
    world = np.array([pts.matrix_world @ v.co for v in pts.data.vertices])
    from turntable_scanner.core.evaluate import point_to_mesh
    from turntable_scanner.core.mesh_io import read_mesh
    from turntable_scanner.core.triangulate import rotation_about_axis
    truth_turned = read_mesh(tmp_path / "cut/truth.ply")
    truth_turned.vertices[:] = truth_turned.vertices @ rotation_about_axis(180.0, np.array([0, 0, 1.0])).T
    assert np.median(point_to_mesh(world, truth_turned)) < 0.01 * truth_turned.longest_axis
    assert bpy.ops.scanner.teach_frame(step=1) == {"FINISHED"} and s.teach_frame == 4
    from turntable_scanner.core.errors import InputError
    with pytest.raises(InputError, match="out of range"):
        teaching.show_frame(bpy.context.scene, 6)


def test_reconstruct_and_evaluate_operators_match_the_command_line_functions(registered, tmp_path, icosphere,
                                                                                tiny_preset, suzanne):
    from turntable_scanner.core.evaluate import evaluate
    from turntable_scanner.core.mesh_io import read_mesh
    from turntable_scanner.core.pipeline import reconstruct
    from turntable_scanner.core.raycast_render import RaycastSettings
    from turntable_scanner.core.simulate import simulate_scan
    simulate_scan(icosphere, tmp_path / "a", tiny_preset, RaycastSettings(noise=2 / 255), object_name="sphere")
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    suzanne()
    s = bpy.context.scene.turntable_scanner
    s.preset = "quick"
    s.frames, s.resolution_percent, s.mesher = 60, 20, "grid"
    s.output_dir = str(tmp_path / "a")
    assert bpy.ops.scanner.reconstruct() == {"FINISHED"}
    ui = json.loads((tmp_path / "a/report.json").read_text())
    cli = reconstruct(tmp_path / "b", s.preset_dict(), out_dir=tmp_path / "b")
    assert ui["points"] == cli["points"] and ui["mesh"] == cli["mesh"] and ui["accuracy"] == cli["accuracy"]
    assert ui["preset"]["reconstruct"]["mesher"] == "grid"
    assert s.forward_pct == pytest.approx(cli["accuracy"]["forward_pct"])

    assert bpy.ops.scanner.evaluate(json_path=str(tmp_path / "acc.json")) == {"FINISHED"}
    direct = evaluate(read_mesh(tmp_path / "b/truth.ply"), read_mesh(tmp_path / "b/mesh.ply"))
    assert json.loads((tmp_path / "acc.json").read_text()) == json.loads(json.dumps(direct))
    assert s.backward_pct == pytest.approx(direct["backward_pct"])


def test_two_pose_scan_from_the_panel_cancelled_in_its_second_pose_resumes_to_the_uninterrupted_result(
        registered, tmp_path, suzanne):
    """Poses 2 in the Scan panel runs the command line's multi-pose scan (ObjectScan); Esc in the
    second pose keeps its frames and puts the object back; Resume continues at pose 2, frame 3."""
    from turntable_scanner.addon import result_import as ri
    from turntable_scanner.addon.live_preview import PREVIEW
    from turntable_scanner.addon.scan_session import ScanSession
    suzanne()
    s = _tiny(tmp_path / "whole", frames=8)
    s.poses = "2"
    assert bpy.ops.scanner.scan() == {"FINISHED"}
    whole = json.loads((tmp_path / "whole/report.json").read_text())
    assert [p["scan"] for p in whole["registration"]["poses"]] == ["scan_00", "scan_01"]
    assert whole["scans"][1]["pose"]["label"] == "x180"  # placed as `scan --poses 2` places it
    assert [r.scan for r in s.registration_poses] == ["scan_00", "scan_01"]  # the Results panel's table
    assert s.registration_poses[0].status == "reference" and s.registration_poses[1].status
    recon, truth = ri.result_objects()  # imported with its heat map
    assert ri.ATTR_ERROR in recon.data.attributes and recon.data.materials[0].name == ri.MATERIAL

    ob = suzanne()
    before = np.array(ob.matrix_world)
    s = _tiny(tmp_path / "cut", frames=8)
    s.poses = "2"
    session = ScanSession(bpy.context.scene, ob, tmp_path / "cut", s.preset_dict(), live_preview=True)
    assert session.total == 16
    for _ in range(8 + 3):
        assert session.tick()
    assert s.scan_status.startswith("Pose 2/2, Frame 3/8, ETA")
    assert s.scan_progress == pytest.approx(11 / 16)
    assert len(bpy.data.objects[PREVIEW].data.vertices) == len(session.job.builder.cloud()) > 0  # pose 2's points
    assert not np.allclose(np.array(ob.matrix_world), before)  # upside down for pose 2
    session.cancel()
    assert np.allclose(np.array(ob.matrix_world), before)  # Esc puts the object back
    assert "pose 2/2, frame 3/8" in s.scan_status and "Resume continues" in s.scan_status
    assert len(list((tmp_path / "cut/scan_00/frames").glob("*.tif"))) == 8
    assert len(list((tmp_path / "cut/scan_01/frames").glob("*.tif"))) == 3
    assert not (tmp_path / "cut/report.json").exists()

    suzanne()
    s = _tiny(tmp_path / "cut", frames=8)
    s.poses = "2"
    assert bpy.ops.scanner.scan(resume=True) == {"FINISHED"}
    resumed = json.loads((tmp_path / "cut/report.json").read_text())
    assert [(p["frames_rendered"], p["frames_reused"]) for p in resumed["capture"]["poses"]] == [(0, 8), (5, 3)]
    assert resumed["registration"]["poses"] == whole["registration"]["poses"]
    assert resumed["points"] == whole["points"] and resumed["accuracy"] == whole["accuracy"]
    for name in ("cloud.ply", "mesh.ply"):
        assert (tmp_path / "cut" / name).read_bytes() == (tmp_path / "whole" / name).read_bytes()


def test_realistic_settings_go_back_off_with_another_preset(registered, suzanne):
    from turntable_scanner.core.sensor_effects import calibration_error, effects_from_preset
    suzanne()
    s = bpy.context.scene.turntable_scanner
    s.preset = "realistic"
    p = s.preset_dict()
    assert effects_from_preset(p).frame_format == "jpeg" and calibration_error(p) == {"calib_laser_tilt_deg": 0.3}
    assert (s.frame_format, s.texture, s.blur_px) == ("jpeg", "checker", 1.0)
    s.preset = "default"
    p = s.preset_dict()
    assert not effects_from_preset(p).active and calibration_error(p) == {} and p["capture"]["texture"] == "none"
    s.lasers = 2  # the rig follows: a second laser and its sheet
    assert bpy.ops.scanner.create_rig() == {"FINISHED"}
    assert {"Scanner Laser", "Scanner Laser 2", "Scanner Laser Sheet 2"} <= set(bpy.data.objects.keys())
    s.lasers = 1
    assert "Scanner Laser 2" not in bpy.data.objects and "Scanner Laser Sheet 2" not in bpy.data.objects
