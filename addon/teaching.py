"""Teaching view: one frame of a scan, stage by stage, in the 3D view (and the image editor).

- the frame's laser image, on a plane in the camera's view at the depth where it is drawn, with the
  detected stripe pixels marked green (and in any image editor);
- the detected stripe pixels as points on that image plane;
- camera rays from the camera centre through (some of) them to the laser plane;
- the points where they meet the plane: the frame's points, on the object's surface (the turntable
  is turned to the frame's angle, as in the image).

The numbers come from core.teaching.frame_stages (the reconstruction's own functions, stage by stage).
"""

from __future__ import annotations

from pathlib import Path

import bpy
import numpy as np

from ..core.errors import InputError
from ..core.cloud_builder import CloudBuilder
from ..core.scan_format import find_scans
from ..core.scan_format import load_scan
from ..core.teaching import FrameStages, frame_stages
from ..core.triangulate import pixel_rays
from . import rig as rigmod
from .compat import node_tree
from .live_preview import point_object

COLLECTION = "Turntable Scanner Teaching"
IMAGE = "Scanner Laser Image"
PLANE = "Scanner Image Plane"
PIXELS = "Scanner Stripe Pixels"
RAYS = "Scanner Camera Rays"
POINTS = "Scanner Frame Points"
STRIPE_MARK = (0.0, 1.0, 0.0)


def scan_dir_of(scene) -> Path:
    s = scene.turntable_scanner
    return find_scans(Path(bpy.path.abspath(s.output_dir)))[0]


def _image(name: str, rgb: np.ndarray, stages: FrameStages) -> bpy.types.Image:
    """The frame as a Blender image (linear), stripe pixels marked green."""
    h, w = rgb.shape[:2]
    img = bpy.data.images.get(name)
    if img is None or tuple(img.size) != (w, h):
        if img is not None:
            bpy.data.images.remove(img)
        img = bpy.data.images.new(name, w, h, float_buffer=True)
    rgba = np.ones((h, w, 4), np.float32)
    rgba[..., :3] = np.clip(rgb, 0, 1)
    st = stages.stripes
    cols = np.clip(np.floor(st.u).astype(int), 0, w - 1)
    rgba[st.rows, cols, :3] = STRIPE_MARK
    img.pixels.foreach_set(rgba[::-1].ravel())  # Blender's rows go bottom-up
    img.update()
    return img


def _plane_material(img) -> bpy.types.Material:
    mat = bpy.data.materials.get(PLANE) or bpy.data.materials.new(PLANE)
    nt = node_tree(mat)
    nt.nodes.clear()
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    tex.interpolation = "Closest"
    emit = nt.nodes.new("ShaderNodeEmission")
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    nt.links.new(tex.outputs["Color"], emit.inputs["Color"])
    nt.links.new(emit.outputs["Emission"], out.inputs["Surface"])
    return mat


def _on_image_plane(stages: FrameStages, scan, u, v, depth: float) -> np.ndarray:
    """Points at `depth` along the camera rays through pixels (u, v): the image drawn in the scene."""
    cam = scan.camera
    d = pixel_rays(np.asarray(u, float), np.asarray(v, float), cam)
    z = d @ cam.rotation[:, 2]  # ray length to reach depth along the optical axis
    return cam.center + d * (depth / z)[:, None]


def _replace(name: str, coll, me) -> bpy.types.Object:
    ob = bpy.data.objects.get(name)
    if ob is None:
        ob = bpy.data.objects.new(name, me)
    else:
        old = ob.data
        ob.data = me
        if old is not None and old.users == 0:
            bpy.data.meshes.remove(old)
    if ob.name not in coll.objects:
        coll.objects.link(ob)
    ob.hide_render = True
    return ob


def build_teaching_view(scene, scan, frame_index: int, settings: dict, n_rays: int = 40) -> dict:
    """Objects of the teaching view for one frame of `scan`; returns what they hold."""
    if not 0 <= frame_index < len(scan.frames):
        raise InputError(f"frame {frame_index} is out of range: the scan has frames 0 to {len(scan.frames) - 1}",
                         scan.root)
    frame = scan.frames[frame_index]
    builder = CloudBuilder(scan, settings)
    rgb = builder.load(frame).linear()
    stages = frame_stages(scan, frame, rgb, settings, builder.background(frame))
    coll = rigmod.ensure_collection(scene, COLLECTION)
    cam = scan.camera
    tt = scan.turntable
    size = max(2 * tt.radius, tt.height)
    depth = 0.35 * float(np.linalg.norm(tt.center - cam.center))  # a third of the way to the axis

    img = _image(IMAGE, rgb, stages)
    corners = _on_image_plane(stages, scan, [0, cam.width, cam.width, 0], [0, 0, cam.height, cam.height], depth)
    me = bpy.data.meshes.new(PLANE)
    me.from_pydata(corners.tolist(), [], [(0, 3, 2, 1)])
    uv = me.uv_layers.new(name="UVMap")
    uv.data.foreach_set("uv", np.array([[0, 1], [0, 0], [1, 0], [1, 1]], np.float32).ravel())
    me.materials.append(_plane_material(img))
    _replace(PLANE, coll, me)

    st = stages.stripes
    on_plane = _on_image_plane(stages, scan, st.u, st.rows + 0.5, depth * 0.999)
    point_object(PIXELS, coll, on_plane, 0.002 * size, color=STRIPE_MARK)

    kept = np.flatnonzero(stages.kept)
    pick = kept[np.unique(np.linspace(0, len(kept) - 1, min(n_rays, len(kept))).round().astype(int))] \
        if len(kept) else kept
    ends = stages.hits[pick]
    verts = np.vstack([cam.center[None], ends]) if len(pick) else cam.center[None]
    me = bpy.data.meshes.new(RAYS)
    me.from_pydata(verts.tolist(), [(0, i + 1) for i in range(len(pick))], [])
    rays = _replace(RAYS, coll, me)
    rays.color = (1.0, 1.0, 0.2, 1.0)

    hits = stages.hits[stages.kept]
    point_object(POINTS, coll, hits, 0.004 * size, color=(1.0, 0.5, 0.0))
    if bpy.data.objects.get(rigmod.TURNTABLE) is not None:
        rigmod.set_turntable_angle(frame.angle_deg)
    for window in getattr(bpy.context.window_manager, "windows", []):
        for area in window.screen.areas:
            if area.type == "IMAGE_EDITOR":
                area.spaces.active.image = img
    return {"frame": frame.index, "angle_deg": frame.angle_deg, "stripe_pixels": len(st),
            "rays": len(pick), "points": int(stages.kept.sum()), "image": img.name, "stages": stages}


def show_frame(scene, frame_index: int) -> dict:
    """The teaching view of frame `frame_index` of the scan in the scene's output folder, with the
    scene's reconstruct settings."""
    s = scene.turntable_scanner
    scan = load_scan(scan_dir_of(scene))
    return build_teaching_view(scene, scan, frame_index, s.preset_dict()["reconstruct"], s.teach_rays)


def clear_teaching_view() -> None:
    coll = bpy.data.collections.get(COLLECTION)
    if coll is None:
        return
    for ob in list(coll.objects):
        me = ob.data
        bpy.data.objects.remove(ob)
        if me is not None and me.users == 0:
            bpy.data.meshes.remove(me)
    bpy.data.collections.remove(coll)
