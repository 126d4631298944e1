"""Register and unregister everything the extension adds to Blender."""

from __future__ import annotations

import bpy

_cli_handle = None


def _classes():
    from . import panels, properties
    from ..operators import presets as preset_ops
    from ..operators import scan as scan_ops
    from ..operators import teaching as teaching_ops
    return (*properties.CLASSES, *scan_ops.CLASSES, *preset_ops.CLASSES, *teaching_ops.CLASSES, *panels.CLASSES)


def _result_classes():
    from ..operators import results as results_ops
    return results_ops.CLASSES


def register():
    global _cli_handle
    from . import properties
    from .cli import blender_command
    for cls in _classes():
        bpy.utils.register_class(cls)
    for cls in _result_classes():
        bpy.utils.register_class(cls)
    properties.attach()
    if _cli_handle is None and hasattr(bpy.utils, "register_cli_command"):
        _cli_handle = bpy.utils.register_cli_command("turntable_scanner", blender_command)


def unregister():
    global _cli_handle
    from . import properties
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    from . import overlay
    overlay.disable()
    for cls in reversed(_result_classes()):
        bpy.utils.unregister_class(cls)
    properties.detach()
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
