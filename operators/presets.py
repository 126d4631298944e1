"""Presets menu operators: load a preset into the scene's settings, save the settings as the user's own."""

from __future__ import annotations

import bpy

from ..core.errors import InputError


class SCANNER_OT_load_preset(bpy.types.Operator):
    bl_idname = "scanner.load_preset"
    bl_label = "Load Preset"
    bl_description = "Set every scanner setting from a preset (validated on load)"
    bl_options = {"REGISTER", "UNDO"}

    name: bpy.props.StringProperty(name="Preset", description="A preset in presets/, or user:NAME for a saved one")

    def execute(self, context):
        from ..addon.user_presets import preset_choices, preset_path
        from ..core.presets import load_preset
        if self.name not in {i for i, _, _ in preset_choices()}:
            self.report({"ERROR"}, f"No preset {self.name!r}")
            return {"CANCELLED"}
        try:
            load_preset(preset_path(self.name))  # refused here, with file and field, if it is invalid
            context.scene.turntable_scanner.preset = self.name  # its update loads it and updates the rig
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Loaded preset {self.name}")
        return {"FINISHED"}


class SCANNER_OT_save_preset(bpy.types.Operator):
    bl_idname = "scanner.save_preset"
    bl_label = "Save Preset"
    bl_description = "Save the current settings as a preset of your own (Blender's user config folder)"

    name: bpy.props.StringProperty(name="Name", default="my-preset")
    description: bpy.props.StringProperty(name="Description", default="")

    def invoke(self, context, event):
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        from ..addon.user_presets import USER_PREFIX, save_user_preset
        s = context.scene.turntable_scanner
        try:
            path = save_user_preset(self.name, s.preset_dict(), self.description)
            s.preset = USER_PREFIX + self.name
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Saved preset {path}")
        return {"FINISHED"}


class SCANNER_MT_presets(bpy.types.Menu):
    bl_idname = "SCANNER_MT_presets"
    bl_label = "Scanner Presets"

    def draw(self, context):
        from ..addon.user_presets import preset_choices
        for ident, label, _ in preset_choices():
            self.layout.operator("scanner.load_preset", text=label).name = ident
        self.layout.separator()
        self.layout.operator("scanner.save_preset", icon="ADD")


CLASSES = (SCANNER_OT_load_preset, SCANNER_OT_save_preset, SCANNER_MT_presets)
