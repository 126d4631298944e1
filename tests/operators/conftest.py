"""Fixtures of the operator tests: the extension registered, Suzanne active in an empty scene."""

import bpy
import pytest


@pytest.fixture
def registered():
    import turntable_scanner as extension
    extension.register()
    yield
    extension.unregister()


@pytest.fixture
def suzanne():
    """A callable: a new empty scene with Blender's Suzanne as the active object."""
    def make():
        from turntable_scanner.addon.capture import reset_scene
        from turntable_scanner.addon.rig import mesh_object_from_file
        reset_scene()
        ob = mesh_object_from_file("suzanne")
        bpy.context.view_layer.objects.active = ob
        return ob
    return make
