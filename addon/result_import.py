"""Import a scan result (mesh.ply beside truth.ply) into Blender with an accuracy heat map.

Both meshes are read with core.mesh_io.read_mesh (not Blender's importers, so the vertices are the
ones the evaluation measured) into the collection "Turntable Scanner Result"; importing again
replaces what an earlier import made. Every vertex gets its exact distance to the other surface
(core.evaluate.point_to_mesh: reconstruction vertices to the truth surface, truth vertices to the
reconstructed surface), stored as POINT attributes:

- ``scan_error``: the distance, in the result's units;
- ``scan_error_pct_L``: the same in % of the truth's longest axis L;
- ``scan_error_color`` (FLOAT_COLOR): the fixed colour ramp of core.heat_scale, 0 = blue .. 2 % of L (the
  accuracy threshold) and above = red. It is the active colour attribute, so the Solid viewport's
  *Attribute* colour shows it too.

The material "Scanner Error Heat Map" renders the same ramp from ``scan_error_pct_L`` (Attribute ->
Map Range 0..2 % of L -> ColorRamp -> Emission, plus a fixed fake light on the Emission strength so
the shape reads), with no dependence on scene lights; the truth carries it too, so its missed areas
(far from the reconstruction) show red.
"""

from __future__ import annotations

import json
from pathlib import Path

import bpy
import numpy as np

from ..core.errors import InputError
from ..core.evaluate import ACCURACY_FRACTION, point_to_mesh
# the one colour scale of every heat map (the material, the colour attribute, the legends, report.html)
from ..core.heat_scale import RAMP, RAMP_TOP_PCT, error_colors, ramp_colors  # noqa: F401
from ..core.mesh_io import TriMesh, read_mesh
from .compat import node_tree

COLLECTION = "Turntable Scanner Result"
RECON_NAME = "Scan Reconstruction"
TRUTH_NAME = "Scan Ground Truth"
MATERIAL = "Scanner Error Heat Map"
LEGEND_MATERIAL = "Scanner Error Legend"
ATTR_ERROR = "scan_error"
ATTR_PCT = "scan_error_pct_L"
ATTR_COLOR = "scan_error_color"
LAYOUTS = ("side_by_side", "overlay")
SIDE_BY_SIDE_OFFSET = 1.2  # truth shifted along +X by this many L
#: Direction of the material's fixed "light" (world space, towards the light).
LIGHT_DIR = (-0.6, -0.45, 0.65)


def read_result(result_dir) -> dict:
    """The meshes of a result directory, the per-vertex errors both ways, and L (from
    report.json's accuracy when present, else the truth's longest axis)."""
    d = Path(result_dir)
    if not d.is_dir():
        raise InputError("result directory not found", d)
    for name in ("mesh.ply", "truth.ply"):
        if not (d / name).exists():
            raise InputError(f"no {name} in the result directory (expected a `turntable-scanner scan` output)",
                             d / name)
    recon, truth = read_mesh(d / "mesh.ply"), read_mesh(d / "truth.ply")
    report = {}
    if (d / "report.json").exists():
        try:
            report = json.loads((d / "report.json").read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"report.json is not valid JSON: {exc}", d / "report.json") from exc
    acc = report.get("accuracy") or {}
    L = float(acc.get("longest_axis") or truth.longest_axis)
    units = "m"
    scan_json = d / "scan_00" / "scan.json"
    if scan_json.exists():
        try:
            units = json.loads(scan_json.read_text()).get("units", "m")
        except (OSError, ValueError):
            pass
    return {
        "dir": d, "recon": recon, "truth": truth, "L": L, "units": units,
        "threshold": float(acc.get("threshold") or ACCURACY_FRACTION * L),
        "recon_error": point_to_mesh(recon.vertices, truth),
        "truth_error": point_to_mesh(truth.vertices, recon),
        "report": report, "object": report.get("object", d.name),
    }


def to_mm(value: float, units: str) -> float | None:
    """A length in the result's units as millimetres (None for unknown units)."""
    factor = {"m": 1000.0, "cm": 10.0, "mm": 1.0}.get(units)
    return None if factor is None else factor * value


# --- Blender data -----------------------------------------------------------------------------

def _scene_of(context_or_scene):
    if isinstance(context_or_scene, bpy.types.Scene):
        return context_or_scene
    if context_or_scene is None:
        return bpy.context.scene
    return context_or_scene.scene


def _fill_ramp(ramp_node):
    cr = ramp_node.color_ramp
    cr.interpolation = "LINEAR"
    cr.color_mode = "RGB"
    while len(cr.elements) > 1:
        cr.elements.remove(cr.elements[-1])
    cr.elements[0].position = RAMP[0][0]
    cr.elements[0].color = (*RAMP[0][1], 1.0)
    for pos, rgb in RAMP[1:]:
        el = cr.elements.new(pos)
        el.color = (*rgb, 1.0)


def heatmap_material(name: str = MATERIAL, shaded: bool = True) -> bpy.types.Material:
    """The heat-map material (made once, rebuilt in place): Attribute (scan_error_pct_L) -> Map Range
    (0..RAMP_TOP_PCT -> 0..1, clamped) -> ColorRamp -> Emission -> Material Output. With `shaded`, the
    Emission strength follows a fixed fake light (normal . LIGHT_DIR, 0..1 mapped to 0.3..1.0) so the
    shape reads in a render without lamps; the colour stays the ramp's."""
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    nt = node_tree(mat)
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    out.location = (700, 0)
    attr = nt.nodes.new("ShaderNodeAttribute")
    attr.name = attr.label = "Scan Error"
    attr.attribute_type = "GEOMETRY"
    attr.attribute_name = ATTR_PCT
    attr.location = (-600, 0)
    mr = nt.nodes.new("ShaderNodeMapRange")
    mr.name = "Error Range"
    mr.data_type = "FLOAT"
    mr.clamp = True
    mr.inputs["From Min"].default_value = 0.0
    mr.inputs["From Max"].default_value = RAMP_TOP_PCT
    mr.inputs["To Min"].default_value = 0.0
    mr.inputs["To Max"].default_value = 1.0
    mr.location = (-380, 0)
    ramp = nt.nodes.new("ShaderNodeValToRGB")
    ramp.name = "Error Colors"
    _fill_ramp(ramp)
    ramp.location = (-160, 0)
    em = nt.nodes.new("ShaderNodeEmission")
    em.name = "Heat Map Emission"
    em.inputs["Strength"].default_value = 1.0
    em.location = (400, 0)
    nt.links.new(attr.outputs["Fac"], mr.inputs["Value"])
    nt.links.new(mr.outputs["Result"], ramp.inputs["Fac"])
    nt.links.new(ramp.outputs["Color"], em.inputs["Color"])
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    if shaded:
        geo = nt.nodes.new("ShaderNodeNewGeometry")
        geo.location = (-380, -300)
        dot = nt.nodes.new("ShaderNodeVectorMath")
        dot.operation = "DOT_PRODUCT"
        n = np.asarray(LIGHT_DIR, float)
        dot.inputs[1].default_value = tuple(n / np.linalg.norm(n))
        dot.location = (-160, -300)
        shade = nt.nodes.new("ShaderNodeMapRange")
        shade.name = "Fake Light"
        shade.clamp = True
        shade.inputs["From Min"].default_value = 0.0
        shade.inputs["From Max"].default_value = 1.0
        shade.inputs["To Min"].default_value = 0.3
        shade.inputs["To Max"].default_value = 1.0
        shade.location = (100, -300)
        nt.links.new(geo.outputs["Normal"], dot.inputs[0])
        nt.links.new(dot.outputs["Value"], shade.inputs["Value"])
        nt.links.new(shade.outputs["Result"], em.inputs["Strength"])
    mat.diffuse_color = (0.8, 0.8, 0.8, 1.0)
    return mat


def _result_collection(scene, name: str = COLLECTION) -> bpy.types.Collection:
    from .rig import ensure_collection
    return ensure_collection(scene, name)


def clear_result(name: str = COLLECTION) -> None:
    """Remove the objects (and their meshes) of an earlier import."""
    coll = bpy.data.collections.get(name)
    if coll is None:
        return
    for ob in list(coll.objects):
        data = ob.data
        bpy.data.objects.remove(ob, do_unlink=True)
        if data is not None and data.users == 0:
            if isinstance(data, bpy.types.Mesh):
                bpy.data.meshes.remove(data)
            elif isinstance(data, bpy.types.Curve):
                bpy.data.curves.remove(data)
            elif isinstance(data, bpy.types.Camera):
                bpy.data.cameras.remove(data)


def _mesh_from(tri: TriMesh, name: str) -> bpy.types.Mesh:
    from .rig import mesh_from_trimesh
    me = mesh_from_trimesh(tri, name)
    if hasattr(me, "shade_smooth"):
        me.shade_smooth()
    else:
        me.polygons.foreach_set("use_smooth", np.ones(len(me.polygons), bool))
    return me


def set_error_attributes(me: bpy.types.Mesh, error: np.ndarray, L: float) -> None:
    """Store per-vertex errors (and their % of L and colours) on a mesh, replacing older ones."""
    error = np.asarray(error, dtype=np.float64)
    if len(error) != len(me.vertices):
        raise ValueError(f"{len(error)} errors for {len(me.vertices)} vertices of {me.name}")
    pct = 100.0 * error / L
    for name, values in ((ATTR_ERROR, error), (ATTR_PCT, pct)):
        old = me.attributes.get(name)
        if old is not None:
            me.attributes.remove(old)
        a = me.attributes.new(name, "FLOAT", "POINT")
        a.data.foreach_set("value", values.astype(np.float32))
    old = me.color_attributes.get(ATTR_COLOR)
    if old is not None:
        me.color_attributes.remove(old)
    col = me.color_attributes.new(ATTR_COLOR, "FLOAT_COLOR", "POINT")
    col.data.foreach_set("color", error_colors(pct).ravel())
    me.color_attributes.active_color = col
    if hasattr(me.color_attributes, "render_color_index"):
        me.color_attributes.render_color_index = me.color_attributes.active_color_index


def result_objects(name: str = COLLECTION):
    """(reconstruction, truth) of the current import, or (None, None)."""
    coll = bpy.data.collections.get(name)
    if coll is None:
        return None, None
    recon = next((o for o in coll.objects if o.get("scan_role") == "reconstruction"), None)
    truth = next((o for o in coll.objects if o.get("scan_role") == "truth"), None)
    return recon, truth


def result_info(name: str = COLLECTION) -> dict | None:
    """What the legend needs about the current import (L, threshold, units...), or None."""
    coll = bpy.data.collections.get(name)
    if coll is None or "longest_axis" not in coll:
        return None
    return {k: coll[k] for k in coll.keys() if isinstance(coll[k], (int, float, str))}


def set_truth_display(truth: bpy.types.Object | None, mode: str) -> None:
    """SOLID (heat-map coloured), WIRE (wireframe over the reconstruction) or HIDDEN."""
    if truth is None:
        return
    hidden = mode == "HIDDEN"
    truth.hide_viewport = hidden
    truth.hide_render = hidden
    truth.display_type = "WIRE" if mode == "WIRE" else "TEXTURED"
    truth.show_in_front = mode == "WIRE"


def _show_attribute_colors(screen) -> None:
    """Let Solid-shaded 3D views colour objects by their active colour attribute (the heat map)."""
    if screen is None:
        return
    for area in screen.areas:
        if area.type == "VIEW_3D":
            for space in area.spaces:
                if space.type == "VIEW_3D":
                    space.shading.color_type = "VERTEX"


def import_result(context_or_scene, result_dir, layout: str = "side_by_side", *,
                  collection_name: str = COLLECTION):
    """Import mesh.ply and truth.ply of `result_dir` with per-vertex error attributes and the
    heat-map material; returns (recon_obj, truth_obj). side_by_side: the truth moved along +X by
    1.2 L; overlay: both in place, the truth shown as wire (see set_truth_display)."""
    if layout not in LAYOUTS:
        raise InputError(f"layout must be one of {', '.join(LAYOUTS)}, not {layout!r}")
    scene = _scene_of(context_or_scene)
    res = read_result(result_dir)
    L = res["L"]
    clear_result(collection_name)
    coll = _result_collection(scene, collection_name)
    mat = heatmap_material()
    made = []
    for role, name, tri, err in (("reconstruction", RECON_NAME, res["recon"], res["recon_error"]),
                                 ("truth", TRUTH_NAME, res["truth"], res["truth_error"])):
        me = _mesh_from(tri, name)
        set_error_attributes(me, err, L)
        me.materials.append(mat)
        ob = bpy.data.objects.new(name, me)
        ob["scan_role"] = role
        ob["scan_error_max"] = float(err.max()) if len(err) else 0.0
        coll.objects.link(ob)
        made.append(ob)
    recon, truth = made
    if layout == "side_by_side":
        truth.location.x += SIDE_BY_SIDE_OFFSET * L
    coll["result_dir"] = str(res["dir"].resolve())
    coll["layout"] = layout
    coll["longest_axis"] = L
    coll["threshold"] = res["threshold"]
    coll["ramp_top_pct"] = RAMP_TOP_PCT
    coll["units"] = res["units"]
    coll["object"] = str(res["object"])
    acc = res["report"].get("accuracy") or {}
    for key in ("forward_pct", "backward_pct", "total_pct"):
        if acc.get(key) is not None:
            coll[key] = float(acc[key])
    mode = "SOLID" if layout == "side_by_side" else "WIRE"
    settings = getattr(scene, "turntable_scanner", None)
    set_truth_display(truth, mode)
    if settings is not None and hasattr(settings, "truth_display") and collection_name == COLLECTION:
        settings.truth_display = mode  # its update applies the same mode again
    ctx = bpy.context
    _show_attribute_colors(getattr(ctx, "screen", None))
    return recon, truth
