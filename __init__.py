"""Turntable Scanner: a Blender extension that simulates a laser-stripe turntable 3D scanner.

This file registers: it sits on top of addon/ (properties, panels, the `blender --command` entry)
and operators/, and holds the one list of what the extension adds to Blender. Everything heavy is
imported inside register() so that enabling the extension, and `import turntable_scanner` outside
Blender, stay cheap.
"""

_cli_handle = None


def _classes():
    from . import operators
    from .addon import panels, properties
    return (*properties.CLASSES, *operators.CLASSES, *panels.CLASSES)


def register():
    global _cli_handle
    import bpy
    from .addon import properties
    from .addon.cli import blender_command
    for cls in _classes():
        bpy.utils.register_class(cls)
    properties.attach()
    if _cli_handle is None and hasattr(bpy.utils, "register_cli_command"):
        _cli_handle = bpy.utils.register_cli_command("turntable_scanner", blender_command)


def unregister():
    global _cli_handle
    import bpy
    from .addon import overlay, properties
    if _cli_handle is not None:
        bpy.utils.unregister_cli_command(_cli_handle)
        _cli_handle = None
    overlay.disable()
    properties.detach()
    for cls in reversed(_classes()):
        bpy.utils.unregister_class(cls)
