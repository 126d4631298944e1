"""What differs between the Blender versions the extension supports (4.2 LTS to 5.2 LTS), in one place.

Everything else in addon/ calls these instead of testing `bpy.app.version` itself."""

from __future__ import annotations

import bpy


def eevee_engine_id() -> str:
    """Eevee's id differs across versions (BLENDER_EEVEE_NEXT in 4.2-4.4, BLENDER_EEVEE from 4.5/5.0)."""
    ids = [e.identifier for e in bpy.types.RenderSettings.bl_rna.properties["engine"].enum_items]
    for candidate in ("BLENDER_EEVEE_NEXT", "BLENDER_EEVEE"):
        if candidate in ids:
            return candidate
    raise RuntimeError(f"no Eevee render engine in this Blender (engines: {ids})")


def node_tree(idblock):
    """The node tree of a material or world: Blender 4.x makes it on request (`use_nodes`, deprecated
    in 5.0, where every material and world has one)."""
    if idblock.node_tree is None:
        idblock.use_nodes = True
    return idblock.node_tree


def set_modifier_input(mod, identifier: str, value) -> None:
    """Set a Geometry Nodes modifier's group input: an RNA property under `mod.properties.inputs` from
    Blender 5.1 (modifiers take no ID properties there), an ID property `mod[identifier]` before."""
    props = getattr(mod, "properties", None)
    if props is not None and hasattr(props, "inputs"):
        getattr(props.inputs, identifier).value = value
    else:
        mod[identifier] = value


# A "//"-relative path property: Blender 5.0 warns unless it says it supports them (4.2 lacks the option).
BLEND_RELATIVE_PATH = {"options": {"PATH_SUPPORTS_BLEND_RELATIVE"}} if bpy.app.version >= (5, 0, 0) else {}
