"""The virtual scanner in Blender: the object on a turntable, a line laser and a camera.

Geometry comes from core.rig_geometry; this module only turns it into Blender objects in their own
collection ("Turntable Scanner Rig").
"""

from __future__ import annotations

import math
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from ..core.mesh_io import read_mesh, set_up_axis
from ..core.rig_geometry import RigGeometry, build_rig, cv_to_blender_camera
from .compat import eevee_engine_id, node_tree

COLLECTION = "Turntable Scanner Rig"
TURNTABLE = "Scanner Turntable"
CAMERA = "Scanner Camera"
LASER = "Scanner Laser"
LASER_SHEET = "Scanner Laser Sheet"
MAX_LASERS = 2


def mesh_from_trimesh(tri, name: str) -> bpy.types.Mesh:
    """A new Blender mesh from a core TriMesh (vertices and triangles)."""
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(tri.vertices))
    me.vertices.foreach_set("co", tri.vertices.astype(np.float32).ravel())
    me.loops.add(tri.faces.size)
    me.loops.foreach_set("vertex_index", tri.faces.astype(np.int32).ravel())
    me.polygons.add(len(tri.faces))
    me.polygons.foreach_set("loop_start", np.arange(0, tri.faces.size, 3, dtype=np.int32))
    me.update(calc_edges=True)
    me.validate(clean_customdata=False)
    return me


def object_from_trimesh(tri, name: str, collection=None) -> bpy.types.Object:
    """A new mesh object from a core TriMesh, linked to collection (default: the scene's)."""
    ob = bpy.data.objects.new(name, mesh_from_trimesh(tri, name))
    (collection or bpy.context.scene.collection).objects.link(ob)
    return ob


def mesh_object_from_file(spec: str, name: str | None = None, up: str = "+Z") -> bpy.types.Object:
    """A new mesh object from a PLY/OBJ/STL/glTF file, or Blender's Suzanne for 'suzanne';
    `up` names the file's axis that points up (it is turned to +Z)."""
    if spec.lower() != "suzanne":
        return object_from_trimesh(set_up_axis(read_mesh(spec), up), name or Path(spec).stem)
    import bmesh
    me = bpy.data.meshes.new("Suzanne")
    bm = bmesh.new()
    bmesh.ops.create_monkey(bm)
    bmesh.ops.triangulate(bm, faces=bm.faces)
    bm.to_mesh(me)
    bm.free()
    ob = bpy.data.objects.new(name or "Suzanne", me)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def world_vertices(ob: bpy.types.Object) -> np.ndarray:
    me = ob.data
    co = np.empty(len(me.vertices) * 3, np.float64)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    m = np.array(ob.matrix_world)
    return co @ m[:3, :3].T + m[:3, 3]


def mesh_arrays(ob: bpy.types.Object) -> tuple[np.ndarray, np.ndarray]:
    """World-space vertices and triangles of a mesh object (triangulating its polygons)."""
    me = ob.data
    me.calc_loop_triangles()
    tris = np.empty(len(me.loop_triangles) * 3, np.int32)
    me.loop_triangles.foreach_get("vertices", tris)
    return world_vertices(ob), tris.reshape(-1, 3).astype(np.int64)


def place_on_turntable(ob: bpy.types.Object) -> tuple[float, float]:
    """Rest the object on the turntable (lowest point at z = 0) centred on the axis.

    Returns the radius and height of its bounding cylinder about the axis.
    """
    v = world_vertices(ob)
    lo, hi = v.min(axis=0), v.max(axis=0)
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    ob.matrix_world = Matrix.Translation(shift.tolist()) @ ob.matrix_world
    v = v + shift
    radius = float(np.linalg.norm(v[:, :2], axis=1).max())
    return radius, float(hi[2] - lo[2])


def _matte(name: str, albedo: float, color=(1.0, 1.0, 1.0)) -> bpy.types.Material:
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    rgba = (albedo * color[0], albedo * color[1], albedo * color[2], 1.0)
    mat.diffuse_color = rgba
    nt = node_tree(mat)
    bsdf = next((n for n in nt.nodes if n.type == "BSDF_PRINCIPLED"), None)
    if bsdf is not None:
        bsdf.inputs["Base Color"].default_value = rgba
        bsdf.inputs["Roughness"].default_value = 1.0
        for key in ("Specular IOR Level", "Specular"):
            if key in bsdf.inputs:
                bsdf.inputs[key].default_value = 0.0
    return mat


def ensure_collection(scene, name: str = COLLECTION) -> bpy.types.Collection:
    """The collection of that name, created if needed and linked under the scene."""
    coll = bpy.data.collections.get(name)
    if coll is None:
        coll = bpy.data.collections.new(name)
    if coll.name not in scene.collection.children:
        scene.collection.children.link(coll)
    return coll


def _link(coll, ob):
    for c in list(ob.users_collection):
        c.objects.unlink(ob)
    coll.objects.link(ob)


def create_rig(scene, ob: bpy.types.Object, preset: dict, size: tuple[float, float] | None = None) -> RigGeometry:
    """Build turntable, laser and camera around `ob` (placed on the turntable first); `size`
    (radius, height): sized to that cylinder instead of the object's (core.one_rig)."""
    place_on_turntable(ob)
    return apply_rig(scene, ob, preset, size)


def rig_target(scene=None) -> bpy.types.Object | None:
    """The object the rig was built around (the turntable's mesh child), or None without a rig."""
    tt = bpy.data.objects.get(TURNTABLE)
    if tt is None:
        return None
    name = tt.get("scan_target")
    ob = bpy.data.objects.get(name) if name else None
    return ob if ob is not None and ob.parent == tt else None


def update_rig(scene, preset: dict) -> RigGeometry | None:
    """Re-apply the settings to the rig already in the scene (the properties' update callback):
    the object stays where it is; camera, laser, sheet, turntable and render settings follow."""
    ob = rig_target(scene)
    if ob is None:
        return None
    tt = bpy.data.objects[TURNTABLE]
    angle = tt.rotation_euler.z  # the cylinder about the axis does not depend on it
    geo = apply_rig(scene, ob, preset)
    tt.rotation_euler.z = angle
    return geo


def object_cylinder(ob: bpy.types.Object) -> tuple[float, float]:
    """Radius and height of the object's bounding cylinder about the turntable axis (world z)."""
    v = world_vertices(ob)
    return float(np.linalg.norm(v[:, :2], axis=1).max()), float(v[:, 2].max() - v[:, 2].min())


def apply_rig(scene, ob: bpy.types.Object, preset: dict, size: tuple[float, float] | None = None) -> RigGeometry:
    """Size and place turntable, laser (with its viewport sheet) and camera for `ob`, already on
    the turntable (or for the cylinder `size`, radius and height); the objects are made on first
    use and updated in place after that."""
    from ..core.rig_geometry import image_size
    rig = preset["rig"]
    radius, height = object_cylinder(ob) if size is None else (float(size[0]), float(size[1]))
    w, h = image_size(preset)
    geo = build_rig(radius, height, w, h, rig)
    coll = ensure_collection(scene)

    # Turntable: an empty that turns (the object is its child) and a dark disc for the eye.
    tt = bpy.data.objects.get(TURNTABLE) or bpy.data.objects.new(TURNTABLE, None)
    _link(coll, tt)
    tt.matrix_world = Matrix.Identity(4)
    tt.rotation_mode = "XYZ"
    disc_name = TURNTABLE + " Disc"
    disc = bpy.data.objects.get(disc_name)
    if disc is None:
        import bmesh
        me = bpy.data.meshes.new(disc_name)
        bm = bmesh.new()
        bmesh.ops.create_cone(bm, cap_ends=True, segments=64, radius1=1.0, radius2=1.0, depth=1.0)
        bm.to_mesh(me)
        bm.free()
        disc = bpy.data.objects.new(disc_name, me)
        disc.data.materials.append(_matte("Scanner Turntable", 0.05))
    _link(coll, disc)
    thick = 0.02 * height
    disc.scale = (geo.turntable_disc_radius, geo.turntable_disc_radius, thick)
    disc.location = (0.0, 0.0, -thick / 2 - 1e-4 * height)
    disc.parent = tt
    if ob.parent != tt:
        ob.parent = tt
        ob.matrix_parent_inverse = Matrix.Identity(4)
    tt["scan_target"] = ob.name
    _object_material(ob, preset, float(rig.get("albedo", 0.8)))

    cam_data = bpy.data.cameras.get(CAMERA) or bpy.data.cameras.new(CAMERA)
    cam_data.lens = geo.focal_mm
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.sensor_width = geo.sensor_mm
    cam_data.clip_start = 0.01 * height
    cam_data.clip_end = 100.0 * (radius + height)
    cam = bpy.data.objects.get(CAMERA) or bpy.data.objects.new(CAMERA, cam_data)
    _link(coll, cam)
    cam.matrix_world = Matrix(cv_to_blender_camera(geo.camera.cam_to_table).tolist())
    scene.camera = cam
    # the viewport draws the camera's own frustum: make it reach the object's centre
    dist = float(np.linalg.norm(geo.camera.center - np.array([0.0, 0.0, height / 2])))
    cam_data.display_size = dist * geo.sensor_mm / geo.focal_mm
    cam_data.show_limits = False
    cam_data.passepartout_alpha = 0.8

    lasers = geo.lasers or (geo.laser,)
    matrices = geo.laser_matrices or (geo.laser_matrix,)
    for k, (la, lm) in enumerate(zip(lasers, matrices)):
        name = laser_name(k)
        light = bpy.data.lights.get(name) or bpy.data.lights.new(name, "SPOT")
        light.color = la.color
        light.energy = geo.laser_power_w
        light.shadow_soft_size = 0.0
        light.use_shadow = True
        laser = bpy.data.objects.get(name) or bpy.data.objects.new(name, light)
        _link(coll, laser)
        laser.matrix_world = Matrix(lm.tolist())
        shape_sheet(laser, geo)
        laser["laser_id"] = int(la.id)
        _laser_sheet(coll, laser, geo, float(np.linalg.norm(la.point - np.array([0.0, 0.0, height / 2]))),
                     LASER_SHEET if k == 0 else f"{LASER_SHEET} {k + 1}")
    for k in range(len(lasers), MAX_LASERS):  # a laser the settings no longer have
        for name in (laser_name(k), f"{LASER_SHEET} {k + 1}"):
            if name in bpy.data.objects:
                bpy.data.objects.remove(bpy.data.objects[name])

    world = scene.world or bpy.data.worlds.new("Scanner World")
    scene.world = world
    a = float(rig.get("ambient", 0.02))
    world.color = (a, a, a)
    nt = node_tree(world)
    if nt is not None:
        bg = next((n for n in nt.nodes if n.type == "BACKGROUND"), None)
        if bg is not None:
            bg.inputs["Color"].default_value = (a, a, a, 1.0)
            bg.inputs["Strength"].default_value = 1.0
    if hasattr(world, "probe_resolution"):
        world.probe_resolution = "128"  # faster Eevee world lighting; the laser is direct light
    configure_render(scene, preset, w, h)
    return geo


def shape_sheet(laser, geo: RigGeometry, blend: float | None = None, scale_x: float | None = None,
                scale_y: float | None = None) -> None:
    """The laser's sheet: the spot's cone, its blend (hard-edged to smooth across) and its scale
    (thin along local X, spread along the fan's Y), as `geo` has them unless given."""
    laser.data.spot_size = geo.spot_size_rad
    laser.data.spot_blend = geo.laser_blend if blend is None else blend
    laser.scale = (geo.laser_scale_x if scale_x is None else scale_x,
                   geo.laser_scale_y if scale_y is None else scale_y, 1.0)


def laser_name(k: int) -> str:
    """The light object of the rig's k-th laser ("Scanner Laser", "Scanner Laser 2")."""
    return LASER if k == 0 else f"{LASER} {k + 1}"


def laser_objects() -> list:
    """The rig's laser lights, laser 0 first."""
    return [bpy.data.objects[laser_name(k)] for k in range(MAX_LASERS) if laser_name(k) in bpy.data.objects]


CHECKER_ATTRIBUTE = "scanner_albedo"
CHECKER_MATERIAL = "Scanner Checker"


def _own_materials(ob) -> bool:
    """Whether the object has materials of its own (not the rig's matte or checker)."""
    names = {m.name for m in ob.data.materials if m is not None}
    return bool(names - {"Scanner Object", CHECKER_MATERIAL})


def _object_material(ob, preset: dict, albedo: float) -> None:
    """An object without materials of its own gets the rig's: capture.texture 'checker' (the
    analytic renderer's per-face checker) or a grey matte of `albedo`. Its own materials are kept
    (its own colours are its texture)."""
    me = ob.data
    if _own_materials(ob):
        return
    texture = preset["capture"].get("texture", "none")
    if texture == "checker":
        _checker_texture(me, preset, albedo)
    elif texture == "mesh" and CHECKER_ATTRIBUTE in me.attributes:  # the file's colours (set_face_colors)
        _face_color_material(me)
    elif not me.materials or me.materials[0].name == CHECKER_MATERIAL:
        me.materials.clear()
        me.materials.append(_matte("Scanner Object", albedo))


def _checker_texture(me, preset: dict, albedo: float) -> None:
    """core.simulate.checker_colors at the polygon centres, in the object's own coordinates, as a
    face colour attribute, shown by a matte material that reads it."""
    from ..core.simulate import checker_colors
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    n = len(me.polygons)
    centres = np.empty(n * 3)
    me.polygons.foreach_get("center", centres)
    longest = float((co.max(axis=0) - co.min(axis=0)).max()) if len(co) else 1.0
    set_face_colors(me, checker_colors(centres.reshape(-1, 3), longest, preset, albedo))
    _face_color_material(me)


def set_face_colors(me, colors: np.ndarray) -> None:
    """A linear RGB albedo per polygon as the face colour attribute the rig's material reads (the
    analytic renderer's face_colors; a mesh made by mesh_from_trimesh has one polygon per face)."""
    n = len(me.polygons)
    attr = me.attributes.get(CHECKER_ATTRIBUTE) or me.attributes.new(CHECKER_ATTRIBUTE, "FLOAT_COLOR", "FACE")
    rgba = np.concatenate([np.asarray(colors, np.float32).reshape(n, 3), np.ones((n, 1), np.float32)], axis=1)
    attr.data.foreach_set("color", rgba.ravel())


def _face_color_material(me) -> None:
    """The rig's matte material whose base colour is the face colour attribute."""
    mat = bpy.data.materials.get(CHECKER_MATERIAL) or _matte(CHECKER_MATERIAL, 1.0)
    nt = node_tree(mat)
    bsdf = next((nd for nd in nt.nodes if nd.type == "BSDF_PRINCIPLED"), None)
    if bsdf is not None and not bsdf.inputs["Base Color"].is_linked:
        node = nt.nodes.new("ShaderNodeAttribute")
        node.attribute_type = "GEOMETRY"
        node.attribute_name = CHECKER_ATTRIBUTE
        nt.links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
    me.materials.clear()
    me.materials.append(mat)


def _laser_sheet(coll, laser, geo: RigGeometry, reach: float, name: str = LASER_SHEET) -> bpy.types.Object:
    """A translucent fan in the laser's plane, for the viewport only (never rendered): the sheet of
    light the spot makes (its local YZ plane, shining along -Z, opening spot_size)."""
    me = bpy.data.meshes.get(name) or bpy.data.meshes.new(name)
    n = 24
    a = np.linspace(-geo.spot_size_rad / 2, geo.spot_size_rad / 2, n + 1)
    r = 1.25 * reach
    verts = np.vstack([[0.0, 0.0, 0.0], np.stack([np.zeros_like(a), r * np.sin(a), -r * np.cos(a)], 1)])
    faces = [(0, i + 1, i + 2) for i in range(n)]
    me.clear_geometry()
    me.from_pydata(verts.tolist(), [], faces)
    me.update()
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    mat.diffuse_color = (*geo.laser.color, 0.25)  # solid-mode viewport colour, translucent
    if not me.materials:
        me.materials.append(mat)
    sheet = bpy.data.objects.get(name) or bpy.data.objects.new(name, me)
    _link(coll, sheet)
    sheet.parent = laser
    sheet.matrix_parent_inverse = Matrix.Identity(4)
    # the sheet lies in the light's YZ plane: the thin X scale leaves it be, the fan's spread along Y is undone
    sheet.matrix_basis = Matrix.Diagonal((1.0, 1.0 / geo.laser_scale_y, 1.0, 1.0))
    sheet.hide_render = True
    sheet.hide_select = True
    sheet.display_type = "SOLID"
    sheet.color = (*geo.laser.color, 0.25)
    sheet.show_in_front = False
    for attr in ("visible_camera", "visible_shadow", "visible_diffuse", "visible_glossy"):
        if hasattr(sheet, attr):
            setattr(sheet, attr, False)
    return sheet


# Eevee's shadow atlas sizes (MB). The rig's shadows are one laser's view of one object: the
# smallest pool holds them (the same stripe, pixel for pixel), and Blender's default 512 MB pool
# costs about 0.4 s of CPU a frame more on software OpenGL (docs/performance.md, Eevee).
SHADOW_POOLS_MB = (16, 32, 64, 128, 256, 512, 1024)


def configure_render(scene, preset: dict, w: int, h: int) -> None:
    cap = preset["capture"]
    r = scene.render
    engine = cap.get("engine", "eevee")
    r.engine = eevee_engine_id() if engine == "eevee" else "CYCLES"
    r.resolution_x, r.resolution_y, r.resolution_percentage = w, h, 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    r.film_transparent = False
    r.use_compositing = False
    r.use_sequencer = False
    r.use_file_extension = False
    r.use_persistent_data = True
    # Linear output: the laser is measured in scene-linear light, not through AgX or Filmic.
    scene.view_settings.view_transform = "Raw"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    img = r.image_settings
    img.file_format = "TIFF"
    img.color_mode = "RGB"
    img.color_depth = "16"
    # deflate: a third of the disk for clean renders; none: frames read back without decoding
    img.tiff_codec = "NONE" if cap.get("frame_compression", "deflate") == "none" else "DEFLATE"
    samples = int(cap.get("samples", 4))
    if engine == "eevee":
        ee = scene.eevee
        ee.taa_render_samples = samples
        for attr, value in (("use_raytracing", False), ("use_gtao", False), ("use_bloom", False),
                            ("use_ssr", False), ("use_shadows", True), ("use_volumetric_shadows", False),
                            ("shadow_pool_size", _pool(cap.get("shadow_pool_mb", 16)))):
            if hasattr(ee, attr):
                setattr(ee, attr, value)
    else:
        cy = scene.cycles
        cy.samples = samples
        cy.use_denoising = False
        cy.max_bounces = 0  # direct light only: the stripe, not its inter-reflections
        cy.device = "CPU"
        cy.use_adaptive_sampling = False
        # one sample: at the pixel's centre, as Eevee's single sample (a random point in a 1.5 px
        # filter would jitter the stripe's profile from pixel to pixel); more: Cycles' 1.5 px filter
        cy.filter_width = 0.01 if samples == 1 else 1.5
        cy.seed = 0


def _pool(mb: int) -> str:
    """Eevee's shadow pool enum: the smallest size of at least `mb` MB."""
    return str(next((p for p in SHADOW_POOLS_MB if p >= int(mb)), SHADOW_POOLS_MB[-1]))


def set_turntable_angle(angle_deg: float) -> None:
    tt = bpy.data.objects[TURNTABLE]
    tt.rotation_euler = (0.0, 0.0, math.radians(angle_deg))


def set_laser(on: bool, laser_id: int | None = 0) -> None:
    """Switch laser `laser_id` on (every other laser off) or every laser off, for the next render
    (laser-off frames see only ambient light)."""
    for ob in laser_objects():
        ob.hide_render = not (on and int(ob.get("laser_id", 0)) == laser_id)
