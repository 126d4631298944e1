"""Importing a scan result beside its ground truth, with the accuracy heat map, legend and picture."""

from __future__ import annotations

import json

import numpy as np
import pytest

import bpy  # noqa: E402  (bpy from PyPI is part of the test environment: never skip)

from turntable_scanner.addon import result_import as ri  # noqa: E402


@pytest.fixture(scope="module")
def result_dir(tmp_path_factory):
    from turntable_scanner.addon import cli
    d = tmp_path_factory.mktemp("result") / "suzanne"
    rc = cli.run(["scan", "suzanne", "--out", str(d), "--preset", "quick", "--engine", "raycast",
                  "--frames", "36", "--resolution", "15"])
    assert rc in (cli.EXIT_OK, cli.EXIT_FLAGGED)
    assert (d / "mesh.ply").exists() and (d / "truth.ply").exists()
    return d


@pytest.fixture
def empty_scene():
    from turntable_scanner.addon.capture import reset_scene
    return reset_scene()


@pytest.fixture
def registered(empty_scene):
    import turntable_scanner as extension
    extension.register()
    yield bpy.context.scene
    extension.unregister()


def _float_attr(me, name):
    a = me.attributes[name]
    assert (a.domain, a.data_type) == ("POINT", "FLOAT")
    v = np.zeros(len(a.data), np.float32)
    a.data.foreach_get("value", v)
    return v


def test_attributes_are_the_exact_distances_both_ways(result_dir, empty_scene):
    from turntable_scanner.core.evaluate import point_to_mesh
    from turntable_scanner.core.mesh_io import read_mesh
    recon, truth = ri.import_result(bpy.context, result_dir)
    mesh_tri, truth_tri = read_mesh(result_dir / "mesh.ply"), read_mesh(result_dir / "truth.ply")
    L = ri.result_info()["longest_axis"]
    assert L == pytest.approx(truth_tri.longest_axis)
    for ob, tri, other in ((recon, mesh_tri, truth_tri), (truth, truth_tri, mesh_tri)):
        me = ob.data
        assert len(me.vertices) == len(tri.vertices)
        expected = point_to_mesh(tri.vertices, other)
        err, pct = _float_attr(me, ri.ATTR_ERROR), _float_attr(me, ri.ATTR_PCT)
        assert len(err) == len(pct) == len(tri.vertices)
        np.testing.assert_allclose(err, expected, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(pct, 100 * expected / L, rtol=1e-5, atol=1e-6)
        col = me.color_attributes[ri.ATTR_COLOR]
        assert (col.domain, col.data_type) == ("POINT", "FLOAT_COLOR")
        rgba = np.zeros(len(col.data) * 4, np.float32)
        col.data.foreach_get("color", rgba)
        np.testing.assert_allclose(rgba.reshape(-1, 4), ri.error_colors(100 * expected / L), atol=1e-4)
        assert me.color_attributes.active_color.name == ri.ATTR_COLOR
    # the vertices are the files' own (read through core.mesh_io, not Blender's importer)
    co = np.zeros(len(recon.data.vertices) * 3, np.float32)
    recon.data.vertices.foreach_get("co", co)
    np.testing.assert_allclose(co.reshape(-1, 3), mesh_tri.vertices, atol=1e-6)
    # one pose misses parts of the truth (thin ears, the underside): those truth vertices are red
    assert truth["scan_error_max"] > ri.RAMP_TOP_PCT / 100 * L


def test_colour_ramp_ends():
    c = ri.error_colors([0.0, 1.0, 2.0, 7.0])
    np.testing.assert_allclose(c[0], (0, 0, 1, 1))
    np.testing.assert_allclose(c[1], (0, 1, 0, 1))
    np.testing.assert_allclose(c[2], (1, 0, 0, 1))
    np.testing.assert_allclose(c[3], (1, 0, 0, 1))


def test_material_shows_the_attribute_through_the_ramp(result_dir, empty_scene):
    recon, truth = ri.import_result(empty_scene, result_dir)
    mat = bpy.data.materials[ri.MATERIAL]
    assert recon.active_material == mat and truth.active_material == mat
    nodes = mat.node_tree.nodes
    attr = next(n for n in nodes if n.type == "ATTRIBUTE")
    assert attr.attribute_name == ri.ATTR_PCT and attr.attribute_type == "GEOMETRY"

    mr = next(link.to_node for link in attr.outputs["Fac"].links)
    assert mr.type == "MAP_RANGE"
    assert mr.inputs["From Min"].default_value == 0.0
    assert mr.inputs["From Max"].default_value == pytest.approx(2.0) and mr.clamp
    ramp = next(link.to_node for link in mr.outputs["Result"].links)
    assert ramp.type == "VALTORGB"
    els = ramp.color_ramp.elements
    assert tuple(els[0].color)[:3] == (0.0, 0.0, 1.0) and tuple(els[-1].color)[:3] == (1.0, 0.0, 0.0)
    em = next(link.to_node for link in ramp.outputs["Color"].links)
    assert em.type == "EMISSION"
    out = next(link.to_node for link in em.outputs["Emission"].links)
    assert out.type == "OUTPUT_MATERIAL"


def test_reimport_replaces_and_layouts(result_dir, empty_scene):
    n_meshes = len(bpy.data.meshes)
    recon, truth = ri.import_result(empty_scene, result_dir, "side_by_side")
    L = ri.result_info()["longest_axis"]
    assert truth.location.x == pytest.approx(1.2 * L) and recon.location.x == 0.0
    assert truth.display_type == "TEXTURED" and not truth.hide_viewport
    for layout in ("side_by_side", "overlay", "overlay"):
        recon, truth = ri.import_result(empty_scene, result_dir, layout)
    coll = bpy.data.collections[ri.COLLECTION]
    assert sorted(o.name for o in coll.objects) == sorted([ri.RECON_NAME, ri.TRUTH_NAME])
    assert recon.name == ri.RECON_NAME and truth.name == ri.TRUTH_NAME  # no .001 copies
    assert len(bpy.data.meshes) == n_meshes + 2
    assert len([c for c in bpy.data.collections if c.name.startswith(ri.COLLECTION)]) == 1
    assert tuple(truth.location) == (0.0, 0.0, 0.0)  # overlay: in place, as a wireframe
    assert truth.display_type == "WIRE"
    with pytest.raises(Exception, match="layout"):
        ri.import_result(empty_scene, result_dir, "diagonal")


def test_truth_toggle_and_display_property(result_dir, registered):
    s = registered.turntable_scanner
    recon, truth = ri.import_result(bpy.context, result_dir, "overlay")
    assert s.truth_display == "WIRE"
    assert bpy.ops.scanner.toggle_truth() == {"FINISHED"}
    assert s.truth_display == "HIDDEN" and truth.hide_viewport and truth.hide_render
    assert bpy.ops.scanner.toggle_truth() == {"FINISHED"}
    assert s.truth_display == "WIRE" and not truth.hide_viewport and truth.display_type == "WIRE"
    s.truth_display = "SOLID"
    assert truth.display_type == "TEXTURED" and not truth.hide_viewport
    assert not recon.hide_viewport


def test_result_operators_finish(result_dir, registered):
    from turntable_scanner.addon import overlay
    s = registered.turntable_scanner
    s.output_dir = str(result_dir)
    assert bpy.ops.scanner.import_result() == {"FINISHED"}  # the scene's output directory
    assert ri.result_info()["result_dir"] == str(result_dir.resolve())
    assert ri.result_info()["layout"] == "side_by_side"
    assert bpy.ops.scanner.import_result(directory=str(result_dir), layout="overlay") == {"FINISHED"}
    assert ri.result_info()["layout"] == "overlay"
    assert len(bpy.data.collections[ri.COLLECTION].objects) == 2
    assert bpy.ops.scanner.toggle_truth() == {"FINISHED"}
    assert not overlay.is_enabled()
    assert bpy.ops.scanner.toggle_legend() == {"FINISHED"}
    assert overlay.is_enabled() and s.show_legend
    assert bpy.ops.scanner.toggle_legend() == {"FINISHED"}
    assert not overlay.is_enabled() and not s.show_legend
    assert bpy.ops.scanner.open_report() == {"FINISHED"}  # background: reports the path
    with pytest.raises(RuntimeError, match="not found"):
        bpy.ops.scanner.import_result(directory=str(result_dir / "nope"))
    with pytest.raises(RuntimeError, match="No report"):
        bpy.ops.scanner.open_report(directory=str(result_dir / "scan_00"))


def test_scan_operators_are_unaffected(registered):
    assert hasattr(bpy.types, "SCANNER_OT_scan") and hasattr(bpy.types, "SCANNER_OT_create_rig")
    assert hasattr(bpy.types, "VIEW3D_PT_turntable_scanner")
    with pytest.raises(RuntimeError, match="Select a mesh"):
        bpy.ops.scanner.scan()
    for name in ("preset", "frames", "engine", "output_dir", "forward_pct"):
        assert hasattr(registered.turntable_scanner, name)


def test_legend_never_draws_in_background(result_dir, empty_scene, monkeypatch):
    import gpu

    import turntable_scanner as extension
    from turntable_scanner.addon import overlay
    assert bpy.app.background
    calls = []
    monkeypatch.setattr(gpu.shader, "from_builtin", lambda *a, **k: calls.append(a) or None)
    monkeypatch.setattr(overlay, "_draw", lambda *a, **k: calls.append(a))
    extension.register()
    try:
        ri.import_result(bpy.context, result_dir)
        bpy.context.scene.turntable_scanner.show_legend = True
        assert overlay.is_enabled()
        overlay.draw_callback()  # what the 3D view would call
        assert calls == [] and overlay._shaders == {}
        lay = overlay.legend_layout(ri.result_info())
        L = ri.result_info()["longest_axis"]
        texts = [(p, mm) for _, _, p, mm in lay["labels"]]
        assert texts[1] == ("1 % L", f"{10 * L:.3g} mm") and texts[2][0] == "2 % L"
        assert len(lay["bar"]) == len(ri.RAMP) - 1 and len(lay["ticks"]) == 5
    finally:
        extension.unregister()
    assert not overlay.is_enabled()  # unregister removes the draw handler


@pytest.mark.render
def test_heatmap_png_is_a_real_picture(result_dir, empty_scene, tmp_path):
    from matplotlib.colors import rgb_to_hsv
    from matplotlib.image import imread

    from turntable_scanner.addon.result_render import SCENE, render_heatmap_png
    scenes = {s.name for s in bpy.data.scenes}
    png = render_heatmap_png(result_dir, tmp_path / "heat.png", resolution=(240, 136), samples=1)
    assert {s.name for s in bpy.data.scenes} == scenes and SCENE not in bpy.data.scenes  # cleaned up
    assert bpy.data.collections.get(ri.COLLECTION) is None  # the user's import collection untouched
    img = imread(png)[..., :3].astype(np.float64)
    assert img.shape == (136, 240, 3)
    assert img.std() > 0.05
    hsv = rgb_to_hsv(np.clip(img, 0, 1)).reshape(-1, 3)
    vivid = hsv[(hsv[:, 1] > 0.5) & (hsv[:, 2] > 0.3)]
    assert len(vivid) > 0.03 * len(hsv)  # the heat-mapped objects and the colour bar
    hist, _ = np.histogram(vivid[:, 0], bins=12, range=(0, 1))
    assert (hist > 10).sum() >= 3, hist  # blue, cyan and red at least
    # the left third (the reconstruction) and the right third (the truth) both hold colour
    sat = rgb_to_hsv(np.clip(img, 0, 1))[..., 1] > 0.5
    assert sat[:100, :80].mean() > 0.03 and sat[:100, -80:].mean() > 0.03


def test_panel_has_a_results_box(registered):
    from turntable_scanner.addon.panel_picture import record_panels
    drawn = {cls.bl_label: items for cls, items in record_panels(bpy.context)}
    ops = [i.extra["idname"] for items in drawn.values() for i in items if i.kind == "operator"]
    assert ops.index("scanner.create_rig") < ops.index("scanner.scan")
    results = {i.extra.get("idname") for i in drawn["Results"] if i.kind == "operator"}
    assert {"scanner.import_result", "scanner.toggle_truth", "scanner.toggle_legend",
            "scanner.open_report"} <= results


def test_legend_drawing_code_with_a_stand_in_gpu(result_dir, empty_scene, monkeypatch):
    """The draw code runs only in a UI Blender; here gpu, blf and batch_for_shader are stand-ins
    that check the calls (shader names, vertex/colour counts, blf arguments)."""
    import sys
    import types

    from turntable_scanner.addon import overlay
    ri.import_result(empty_scene, result_dir)
    made, drawn, texts = [], [], []

    class Shader:
        def __init__(self, name):
            self.name = name

        def bind(self):
            pass

        def uniform_float(self, name, value):
            assert name == "color" and len(value) == 4

    class Batch:
        def __init__(self, shader, kind, content):
            assert kind == "TRIS"
            n = len(content["pos"])
            assert n % 3 == 0 and all(len(p) == 2 for p in content["pos"])
            if shader.name == "SMOOTH_COLOR":
                assert len(content["color"]) == n and all(len(c) == 4 for c in content["color"])
            else:
                assert set(content) == {"pos"}
            self.shader = shader

        def draw(self, shader):
            drawn.append(shader.name)

    fake_gpu = types.SimpleNamespace(
        shader=types.SimpleNamespace(from_builtin=lambda name: made.append(name) or Shader(name)),
        state=types.SimpleNamespace(blend_set=lambda mode: None))
    fake_blf = types.SimpleNamespace(
        color=lambda font, r, g, b, a: None, size=lambda font, size: None,
        position=lambda font, x, y, z: None, draw=lambda font, text: texts.append(text),
        dimensions=lambda font, text: (6.0 * len(text), 8.0))
    fake_batch = types.ModuleType("gpu_extras.batch")
    fake_batch.batch_for_shader = lambda shader, kind, content: Batch(shader, kind, content)
    monkeypatch.setitem(sys.modules, "gpu", fake_gpu)
    monkeypatch.setitem(sys.modules, "blf", fake_blf)
    monkeypatch.setitem(sys.modules, "gpu_extras.batch", fake_batch)
    monkeypatch.setattr(overlay, "_shaders", {})
    overlay._draw(overlay.legend_layout(ri.result_info(), ui_scale=1.5))
    assert sorted(set(made)) == ["SMOOTH_COLOR", "UNIFORM_COLOR"] and len(made) == 2  # made once each
    assert drawn == ["UNIFORM_COLOR", "SMOOTH_COLOR", "UNIFORM_COLOR"]
    assert "1 % L" in texts and "2 % L" in texts and any(t.endswith(" mm") for t in texts)


@pytest.mark.render
def test_scan_heatmap_flag_puts_the_blender_picture_in_report_html(tmp_path):
    from turntable_scanner.addon import cli
    out = tmp_path / "hm"
    rc = cli.run(["scan", "suzanne", "--out", str(out), "--preset", "quick", "--engine", "raycast",
                  "--frames", "36", "--resolution", "15", "--heatmap"])
    assert rc in (cli.EXIT_OK, cli.EXIT_FLAGGED)
    assert (out / "heatmap.png").stat().st_size > 10000
    html = (out / "report.html").read_text()
    assert "Heat map rendered by Blender" in html and html.count("src='data:image/png;base64,") == 3
    assert json.loads((out / "report.json").read_text())["outputs"]["heatmap"] == "heatmap.png"
