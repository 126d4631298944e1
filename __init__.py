"""Turntable Scanner: a Blender extension that simulates a laser-stripe turntable 3D scanner.

This file only registers; everything heavy is imported inside register() so that enabling the
extension, and `import turntable_scanner` outside Blender, stay cheap.
"""


def register():
    from .addon import registration
    registration.register()


def unregister():
    from .addon import registration
    registration.unregister()
