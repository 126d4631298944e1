"""The default Eevee capture's speed settings: a smooth laser sheet that one sample per pixel
measures, a small shadow pool, and the wait `bench --eevee` compares between presets."""

import json
import math

import pytest


def _rig(preset_name, percent=10):
    from turntable_scanner.addon import eevee_bench
    from turntable_scanner.core.presets import load_preset, with_overrides
    preset = with_overrides(load_preset(preset_name), **{"capture.resolution_percent": percent})
    return eevee_bench._suzanne_rig(preset)


def test_the_default_laser_is_a_smooth_sheet_spread_along_its_fan():
    import bpy
    from turntable_scanner.addon import rig as rigmod
    from turntable_scanner.core.rig_geometry import SHEET_SPREAD
    scene, geo, _ = _rig("default")
    laser = rigmod.laser_objects()[0]
    assert laser.data.spot_blend == pytest.approx(1.0) and geo.laser_blend == 1.0
    assert tuple(laser.scale)[1] == pytest.approx(SHEET_SPREAD)
    # the sheet is as thick as the preset says, edge to edge: 2 d tan(spot / 2) sx = width d / fx
    assert 2 * math.tan(laser.data.spot_size / 2) * laser.scale[0] * geo.camera.fx == pytest.approx(4.0)
    # the viewport fan keeps its shape in the world: the spread along Y is undone on it
    bpy.context.view_layer.update()
    sheet = bpy.data.objects[rigmod.LASER_SHEET]
    reach = max(abs((sheet.matrix_world @ v.co - laser.matrix_world.translation).length) for v in sheet.data.vertices)
    assert reach == pytest.approx(max(v.co.length for v in sheet.data.vertices), rel=1e-4)
    assert scene.eevee.shadow_pool_size == "16"


def test_the_dense_preset_keeps_the_hard_edged_sheet_and_blenders_shadow_pool():
    from turntable_scanner.addon import rig as rigmod
    scene, geo, _ = _rig("dense")
    laser = rigmod.laser_objects()[0]
    assert laser.data.spot_blend == 0.0 and tuple(laser.scale)[1] == pytest.approx(1.0)
    assert scene.eevee.shadow_pool_size == "512"


def test_the_shadow_pool_is_the_smallest_eevee_size_that_holds_the_preset_s():
    from turntable_scanner.addon.rig import _pool
    assert [_pool(x) for x in (16, 17, 100, 512, 1024)] == ["16", "32", "128", "512", "1024"]


@pytest.mark.render
def test_one_sample_measures_the_smooth_sheet_closer_to_the_analytic_stripe_than_the_hard_edged_one(tmp_path):
    """One sample per pixel reads the sheet at pixel centres: a hard-edged sheet is all or nothing
    there, so its centre snaps to half pixels; a smooth one's edge pixels say where it lies."""
    from turntable_scanner.addon import cli
    rms = {}
    for name, width, blend in (("hard", 3.0, 0.0), ("smooth", 4.0, 1.0)):
        preset = tmp_path / f"{name}.json"
        preset.write_text(json.dumps({"name": name, "capture": {"engine": "eevee", "samples": 1},
                                      "rig": {"stripe_width_px": width, "laser_profile_blend": blend}}))
        out = tmp_path / name
        assert cli.run(["compare-renderers", "suzanne", "--out", str(out), "--preset", str(preset), "--frames", "3",
                        "--resolution", "20", "--crops", "0"]) == cli.EXIT_OK
        s = json.loads((out / "renderers.json").read_text())["rows"][0]["summary"]
        assert s["matched"] > 0.8 * s["points_b"]
        rms[name] = s["du_px"]["rms"]
    assert rms["smooth"] < 0.75 * rms["hard"]


@pytest.mark.render
def test_scan_wait_renders_a_few_frames_of_each_pose_in_a_fresh_process_and_adds_up_the_render(tmp_path):
    from turntable_scanner.addon.eevee_bench import scan_wait
    preset = tmp_path / "tiny.json"
    preset.write_text(json.dumps({"name": "tiny", "capture": {"engine": "eevee", "samples": 1, "frames": 40,
                                                              "resolution_percent": 5, "poses": 2}}))
    w = scan_wait(str(preset), "suzanne", sample=2)
    assert w["preset"] == "tiny" and w["poses"] == 2 and w["frames"] == 80 and w["sampled_frames_per_pose"] == 2
    assert len(w["seconds_per_frame_by_pose"]) == 2 and all(s > 0 for s in w["seconds_per_frame_by_pose"])
    want = w["shader_compile_s"] + 40 * sum(w["seconds_per_frame_by_pose"])
    assert w["render_s"] == pytest.approx(want, abs=0.2)
    assert w["image"] == [96, 54] and w["device"] and "unknown" not in w["device"]


def test_one_cycles_sample_is_taken_at_the_pixel_centre_more_through_cycles_filter():
    from turntable_scanner.addon import rig as rigmod
    from turntable_scanner.core.presets import load_preset, with_overrides
    scene, geo, _ = _rig("demo")
    for samples, width in ((1, 0.01), (4, 1.5)):
        preset = with_overrides(load_preset("demo"), **{"capture.samples": samples, "capture.resolution_percent": 10})
        rigmod.configure_render(scene, preset, geo.camera.width, geo.camera.height)
        assert scene.render.engine == "CYCLES" and scene.cycles.samples == samples
        assert scene.cycles.filter_width == pytest.approx(width)


@pytest.mark.render
def test_compare_renderers_measures_cycles_against_the_analytic_renderer(tmp_path):
    from turntable_scanner.addon import cli
    out = tmp_path / "cy"
    assert cli.run(["compare-renderers", "suzanne", "--out", str(out), "--engine", "cycles", "--samples", "1",
                    "--frames", "3", "--resolution", "20", "--crops", "1"]) == cli.EXIT_OK
    data = json.loads((out / "renderers.json").read_text())
    row = data["rows"][0]
    assert data["engine"] == "cycles" and row["renderers"]["a"] == "cycles" and (out / "suzanne" / "cycles").is_dir()
    s = row["summary"]
    assert s["matched"] > 0.8 * s["points_b"] and s["du_px"]["median"] < 0.15
    assert "points cycles / raycast" in (out / "renderers.md").read_text()
