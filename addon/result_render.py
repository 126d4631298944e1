"""A heat-map picture of a scan result rendered by Blender itself (Eevee, headless).

`render_heatmap_png(result_dir, png_path)` builds a scene of its own (the current scene is left
alone), imports the result side by side (reconstruction left, ground truth right, both with the
heat-map material), frames both with a camera and renders a PNG with the "Standard" view transform
(so the ramp's colours come out as they are). The 3D-view legend (addon/overlay.py) is UI and does
not render, so the colour scale is built from scene objects parented to the camera: a bar with the
same ColorRamp material, ticks, and text objects for 0, 1 % L and 2 % L with their millimetres, a
title and a label under each object.

    python -m turntable_scanner.addon.result_render RESULT_DIR OUT.png [WIDTH HEIGHT]
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import bpy
import numpy as np
from mathutils import Euler, Vector

from . import result_import as ri
from .compat import eevee_engine_id, node_tree

SCENE = "Turntable Scanner Heat Map"
COLLECTION = "Turntable Scanner Heat Map Render"
BACKGROUND = (0.018, 0.02, 0.026)  # linear; about #25272d on screen
TEXT_COLOR = (0.85, 0.85, 0.85)
VIEW_AZIMUTH_DEG = 0.0  # camera around +Z from straight in front (-Y)
VIEW_ELEVATION_DEG = 12.0
LENS_MM = 85.0
SENSOR_MM = 36.0


def _emission_material(name: str, rgb) -> bpy.types.Material:
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    nt = node_tree(mat)
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (*rgb, 1.0)
    em.inputs["Strength"].default_value = 1.0
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    mat.diffuse_color = (*rgb, 1.0)
    return mat


def _world(name: str) -> bpy.types.World:
    w = bpy.data.worlds.get(name) or bpy.data.worlds.new(name)
    w.color = BACKGROUND
    nt = node_tree(w)
    bg = next((n for n in nt.nodes if n.type == "BACKGROUND"), None)
    if bg is None:
        nt.nodes.clear()
        out = nt.nodes.new("ShaderNodeOutputWorld")
        bg = nt.nodes.new("ShaderNodeBackground")
        nt.links.new(bg.outputs["Background"], out.inputs["Surface"])
    bg.inputs["Color"].default_value = (*BACKGROUND, 1.0)
    bg.inputs["Strength"].default_value = 1.0
    return w


def _world_bbox(obs) -> np.ndarray:
    pts = [np.array([tuple(ob.matrix_world @ Vector(c)) for c in ob.bound_box]) for ob in obs]
    return np.vstack(pts)


class _Screen:
    """Places camera-parented objects by normalised screen coordinates (u, v in -1..1, v up) on a
    plane at `depth` in front of the camera."""

    def __init__(self, cam: bpy.types.Object, coll, depth: float, aspect: float):
        self.cam, self.coll, self.depth, self.aspect = cam, coll, depth, aspect
        self.half_w = depth * (SENSOR_MM / 2) / LENS_MM  # sensor fit: the image's wider side
        self.half_h = self.half_w / aspect if aspect >= 1 else self.half_w
        if aspect < 1:
            self.half_w = self.half_h * aspect

    def local(self, u: float, v: float) -> Vector:
        # the lens shift moves the frame by shift * (the frame's wider side)
        wide = 2 * max(self.half_w, self.half_h)
        cx, cy = self.cam.data.shift_x * wide, self.cam.data.shift_y * wide
        return Vector((cx + u * self.half_w, cy + v * self.half_h, -self.depth))

    def _add(self, ob):
        self.coll.objects.link(ob)
        ob.parent = self.cam
        ob.hide_select = True
        return ob

    def text(self, name: str, body: str, u: float, v: float, height: float, mat, align="CENTER"):
        """Text whose capital height is about `height` (in units of the half screen height)."""
        cu = bpy.data.curves.new(name, type="FONT")
        cu.body = body
        cu.align_x = align
        cu.align_y = "CENTER"
        cu.size = height * self.half_h * 1.4
        cu.materials.append(mat)
        ob = self._add(bpy.data.objects.new(name, cu))
        ob.location = self.local(u, v)
        return ob

    def quad(self, name: str, u0, v0, u1, v1, mat, values=None):
        """A rectangle; `values` (left, right) become a scan_error_pct_L attribute along u."""
        me = bpy.data.meshes.new(name)
        corners = [self.local(u0, v0), self.local(u1, v0), self.local(u1, v1), self.local(u0, v1)]
        me.from_pydata([tuple(c) for c in corners], [], [(0, 1, 2, 3)])
        if values is not None:
            a = me.attributes.new(ri.ATTR_PCT, "FLOAT", "POINT")
            a.data.foreach_set("value", [values[0], values[1], values[1], values[0]])
        me.materials.append(mat)
        return self._add(bpy.data.objects.new(name, me))


#: Where the objects go in the picture, in normalised screen coordinates (u, v in -1..1, v up):
#: the title above, their labels and the colour scale below.
OBJECT_BAND_U = (-0.94, 0.94)
OBJECT_BAND_V = (-0.42, 0.76)


def _project(cam, pts: np.ndarray, aspect: float, location) -> np.ndarray:
    """(u, v) of world points for the camera at `location` (rotation and lens from `cam`), no shift."""
    R = np.array(cam.rotation_euler.to_matrix())
    local = (pts - np.asarray(location)) @ R  # world -> camera axes (x right, y up, -z forward)
    depth = -local[:, 2]
    tan_w = (SENSOR_MM / 2) / LENS_MM if aspect >= 1 else (SENSOR_MM / 2) / LENS_MM * aspect
    tan_h = tan_w / aspect
    return np.stack([local[:, 0] / depth / tan_w, local[:, 1] / depth / tan_h], axis=1)


def _frame(cam, box: np.ndarray, aspect: float) -> None:
    """Place the camera along its view axis and shift its lens so that the box's corners fill
    OBJECT_BAND_U x OBJECT_BAND_V."""
    centre = 0.5 * (box.min(axis=0) + box.max(axis=0))
    view = np.array(cam.rotation_euler.to_matrix()) @ np.array([0.0, 0.0, -1.0])
    diag = float(np.linalg.norm(box.max(axis=0) - box.min(axis=0)))
    bw, bh = OBJECT_BAND_U[1] - OBJECT_BAND_U[0], OBJECT_BAND_V[1] - OBJECT_BAND_V[0]

    def fits(d):
        uv = _project(cam, box, aspect, centre - d * view)
        ext = uv.max(axis=0) - uv.min(axis=0)
        return ext[0] <= bw and ext[1] <= bh

    lo, hi = 0.5 * diag, 200.0 * diag
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if fits(mid) else (mid, hi)
    loc = centre - hi * view
    uv = _project(cam, box, aspect, loc)
    uc, vc = 0.5 * (uv.min(axis=0) + uv.max(axis=0))
    cam.location = tuple(loc)
    # shift is in units of the frame's wider side: content moves by -2 shift (u) or -2 shift * aspect (v).
    cam.data.shift_x = (uc - 0.5 * sum(OBJECT_BAND_U)) / 2
    cam.data.shift_y = (vc - 0.5 * sum(OBJECT_BAND_V)) / (2 * aspect)


def _fmt_len(value: float, units: str, metres_from_mm: float = float("inf")) -> str:
    mm = ri.to_mm(value, units)
    if mm is None:
        return f"{value:.3g} {units}"
    return f"{mm / 1000:.3g} m" if mm >= metres_from_mm else f"{mm:.3g} mm"


def build_heatmap_scene(result_dir, resolution=(960, 540), samples: int = 8) -> bpy.types.Scene:
    """The scene render_heatmap_png renders (a new one, replacing an older one of the same name)."""
    remove_heatmap_scene()
    scene = bpy.data.scenes.new(SCENE)
    recon, truth = ri.import_result(scene, result_dir, "side_by_side", collection_name=COLLECTION)
    coll = bpy.data.collections[COLLECTION]
    info = ri.result_info(COLLECTION)
    L, units = float(info["longest_axis"]), str(info["units"])
    scene.world = _world(SCENE)

    # Render settings: Eevee, PNG, the ramp's colours as they are.
    r = scene.render
    r.engine = eevee_engine_id()
    r.resolution_x, r.resolution_y = int(resolution[0]), int(resolution[1])
    r.resolution_percentage = 100
    r.film_transparent = False
    r.use_file_extension = False
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGB"
    r.image_settings.color_depth = "8"
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    ee = scene.eevee
    ee.taa_render_samples = max(1, int(samples))
    for attr in ("use_raytracing", "use_gtao", "use_bloom", "use_ssr", "use_shadows"):
        if hasattr(ee, attr):
            setattr(ee, attr, False)

    # Camera: a fixed direction, framed on both objects plus room for the title and the scale.
    cam_data = bpy.data.cameras.new("Heat Map Camera")
    cam_data.lens, cam_data.sensor_width, cam_data.sensor_fit = LENS_MM, SENSOR_MM, "AUTO"
    cam = bpy.data.objects.new("Heat Map Camera", cam_data)
    coll.objects.link(cam)
    scene.camera = cam
    cam.rotation_euler = Euler((math.radians(90 - VIEW_ELEVATION_DEG), 0.0, math.radians(VIEW_AZIMUTH_DEG)))
    view_layer = scene.view_layers[0]
    view_layer.update()  # matrix_world of the moved truth, the camera's rotation
    box = _world_bbox((recon, truth))
    aspect = r.resolution_x / r.resolution_y
    _frame(cam, box, aspect)
    dist = float(np.linalg.norm(box.mean(axis=0) - np.array(cam.location)))
    cam_data.clip_start = 0.002 * dist
    cam_data.clip_end = 10 * dist

    # The scale and the labels, in the camera's view (see _Screen).
    scr = _Screen(cam, coll, depth=0.05 * dist, aspect=aspect)
    text_mat = _emission_material("Scanner Heat Map Text", TEXT_COLOR)
    legend_mat = ri.heatmap_material(ri.LEGEND_MATERIAL, shaded=False)
    top = ri.RAMP_TOP_PCT
    u0, u1, v0, v1 = -0.40, 0.50, -0.78, -0.72
    scr.quad("Heat Map Scale Bar", u0, v0, u1, v1, legend_mat, values=(0.0, top))
    tick_u = [u0 + (u1 - u0) * p / top for p in (0.0, 0.5, 1.0, 1.5, 2.0)]
    for k, u in enumerate(tick_u):
        major = k % 2 == 0
        scr.quad(f"Heat Map Tick {k}", u - 0.002, v0 - (0.035 if major else 0.018), u + 0.002, v0, text_mat)
    th = 0.045
    for p, u in ((0.0, tick_u[0]), (1.0, tick_u[2]), (2.0, tick_u[4])):
        label = "0" if p == 0 else f"{p:g} % L"
        if p == top:
            label = "\u2265 " + label
        scr.text(f"Heat Map Tick Label {p:g}", label, u, v0 - 0.07, th * 0.9, text_mat)
        scr.text(f"Heat Map Tick mm {p:g}", "0 mm" if p == 0 else _fmt_len(p / 100 * L, units),
                 u, v0 - 0.14, th * 0.8, text_mat)
    scr.text("Heat Map Scale Title", "distance to the other surface", u0 - 0.03, 0.5 * (v0 + v1), th * 0.85,
             text_mat, align="RIGHT")
    name = str(info.get("object", "scan")).capitalize()
    title = f"{name}: scan error, L = {_fmt_len(L, units, metres_from_mm=1000)}"
    scr.text("Heat Map Title", title, 0.0, 0.88, th * 1.2, text_mat)

    # Labels under each object, where its bottom lands in the picture.
    from bpy_extras.object_utils import world_to_camera_view
    view_layer.update()
    fwd, bwd = info.get("forward_pct"), info.get("backward_pct")
    for ob, text, stat, what in ((recon, "Reconstruction", fwd, "forward: {:.1f} % of its vertices within 2 % L of the truth"),
                                 (truth, "Ground truth", bwd, "backward: {:.1f} % of its vertices within 2 % L of the scan")):
        bb = _world_bbox((ob,))
        c = Vector(((bb[:, 0].min() + bb[:, 0].max()) / 2, bb[:, 1].min(), bb[:, 2].min()))
        u = 2 * world_to_camera_view(scene, cam, c).x - 1
        v = OBJECT_BAND_V[0] - 0.075
        scr.text(f"Heat Map Label {text}", text, u, v, th, text_mat)
        if stat is not None:
            scr.text(f"Heat Map Stat {text}", what.format(stat), u, v - 0.075, th * 0.72, text_mat)
    return scene


def remove_heatmap_scene() -> None:
    """Remove the render scene and everything render_heatmap_png made for it."""
    ri.clear_result(COLLECTION)
    coll = bpy.data.collections.get(COLLECTION)
    if coll is not None:
        bpy.data.collections.remove(coll)
    scene = bpy.data.scenes.get(SCENE)
    if scene is not None:
        bpy.data.scenes.remove(scene)
    world = bpy.data.worlds.get(SCENE)
    if world is not None and world.users == 0:
        bpy.data.worlds.remove(world)


def render_heatmap_png(result_dir, png_path, resolution=(960, 540), samples: int = 8, keep: bool = False) -> Path:
    """Render the heat-map picture of a result directory to `png_path` with Eevee; returns the path.
    The current scene is not touched; the render scene is removed afterwards unless `keep`."""
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    scene = build_heatmap_scene(result_dir, resolution, samples)
    try:
        scene.render.filepath = str(png_path)
        from .capture import _quiet_stdout
        with _quiet_stdout():
            bpy.ops.render.render(write_still=True, scene=scene.name)
        if not png_path.exists():
            raise RuntimeError(f"Blender rendered the heat map but wrote no file {png_path}")
    finally:
        if not keep:
            remove_heatmap_scene()
    return png_path


def add_heatmap_to_report(result_dir) -> dict:
    """Render result_dir/heatmap.png and rewrite report.html with it first; returns the report."""
    import json
    import time
    from ..core.mesh_io import read_mesh
    from ..core.report import write_report
    from ..core.scan_format import write_json_atomic
    result_dir = Path(result_dir)
    t0 = time.perf_counter()
    png = render_heatmap_png(result_dir, result_dir / "heatmap.png")
    report = json.loads((result_dir / "report.json").read_text())
    report["timings_s"]["heatmap_render"] = round(time.perf_counter() - t0, 4)
    report["outputs"]["heatmap"] = png.name
    truth = read_mesh(result_dir / "truth.ply") if (result_dir / "truth.ply").exists() else None
    write_report(report, result_dir, truth=truth, mesh=read_mesh(result_dir / "mesh.ply"),
                 pictures=[("Heat map rendered by Blender: reconstruction (left) and ground truth (right)", png)])
    write_json_atomic(result_dir / "report.json", report)
    return report


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (2, 4):
        print(__doc__.strip().splitlines()[-1].strip(), file=sys.stderr)
        return 2
    res = (int(argv[2]), int(argv[3])) if len(argv) == 4 else (960, 540)
    print(render_heatmap_png(argv[0], argv[1], res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
