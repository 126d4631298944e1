"""Point objects in the viewport: the live preview of a running scan, and the teaching view's points.

A point object is a mesh of loose vertices drawn as small spheres by a Geometry Nodes "Mesh to
Points" modifier (loose vertices alone are not drawn in object mode), never rendered.

The live preview (PREVIEW) holds the object-frame points of every frame so far and is a child of
the turntable, so it turns with the object and lies on its surface while the scan runs: holes show
where they are, and the user adds a pose to fill them.
"""

from __future__ import annotations

import bpy
import numpy as np

from . import rig as rigmod
from .compat import set_modifier_input

PREVIEW = "Scanner Live Cloud"
NODES = "Scanner Points"


def _node_group() -> bpy.types.NodeTree:
    ng = bpy.data.node_groups.get(NODES)
    if ng is None:
        ng = bpy.data.node_groups.new(NODES, "GeometryNodeTree")
        ng.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
        ng.interface.new_socket("Radius", in_out="INPUT", socket_type="NodeSocketFloat")
        ng.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
        gin, gout = ng.nodes.new("NodeGroupInput"), ng.nodes.new("NodeGroupOutput")
        pts = ng.nodes.new("GeometryNodeMeshToPoints")
        ng.links.new(gin.outputs[0], pts.inputs["Mesh"])
        ng.links.new(gin.outputs[1], pts.inputs["Radius"])
        ng.links.new(pts.outputs[0], gout.inputs[0])
    return ng


def point_object(name: str, coll, points: np.ndarray, radius: float, color=(0.1, 0.9, 1.0),
                 parent=None) -> bpy.types.Object:
    """The point object `name` in `coll` (made on first use) holding exactly `points` (local coordinates)."""
    ob = bpy.data.objects.get(name)
    if ob is None:
        ob = bpy.data.objects.new(name, bpy.data.meshes.new(name))
        ob.hide_render = True
    if ob.name not in coll.objects:
        for c in list(ob.users_collection):
            c.objects.unlink(ob)
        coll.objects.link(ob)
    if parent is not None and ob.parent != parent:
        ob.parent = parent
        ob.matrix_parent_inverse.identity()
    me = ob.data
    me.clear_geometry()
    if len(points):
        me.vertices.add(len(points))
        me.vertices.foreach_set("co", np.asarray(points, np.float32).ravel())
    me.update()
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    mat.diffuse_color = (*color, 1.0)
    if not me.materials:
        me.materials.append(mat)
    mod = ob.modifiers.get(NODES) or ob.modifiers.new(NODES, "NODES")
    mod.node_group = _node_group()
    key = mod.node_group.interface.items_tree["Radius"].identifier
    set_modifier_input(mod, key, float(radius))
    return ob


def update_preview(scene, points: np.ndarray, radius: float) -> bpy.types.Object:
    """The live preview holds `points` (object frame, N x 3), turning with the turntable."""
    return point_object(PREVIEW, rigmod.ensure_collection(scene), points, radius,
                        parent=bpy.data.objects.get(rigmod.TURNTABLE))


def remove_preview() -> None:
    ob = bpy.data.objects.get(PREVIEW)
    if ob is not None:
        me = ob.data
        bpy.data.objects.remove(ob)
        bpy.data.meshes.remove(me)
