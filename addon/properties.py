"""Scanner settings: one PropertyGroup on the Scene (`scene.turntable_scanner`)."""

from __future__ import annotations

import bpy
from bpy.props import EnumProperty, FloatProperty, IntProperty, StringProperty
from bpy.props import BoolProperty


def _preset_items(self, context):
    from ..core.presets import available
    return [(n, n, f"Preset presets/{n}.json") for n in available()]


def _update_truth_display(self, context):
    from .result_import import result_objects, set_truth_display
    set_truth_display(result_objects()[1], self.truth_display)


def _update_show_legend(self, context):
    from . import overlay
    overlay.set_enabled(self.show_legend)


# Blender 5.0 warns about "//" paths unless the property says it supports them (4.2 lacks the option).
_BLEND_RELATIVE = {"options": {"PATH_SUPPORTS_BLEND_RELATIVE"}} if bpy.app.version >= (5, 0, 0) else {}


class ScannerSettings(bpy.types.PropertyGroup):
    preset: EnumProperty(name="Preset", items=_preset_items, description="Rig and pipeline preset")
    frames: IntProperty(name="Frames", default=0, min=0, max=100000,
                        description="Frames per turn (0: the preset's)")
    resolution_percent: IntProperty(name="Resolution %", default=0, min=0, max=100, subtype="PERCENTAGE",
                                    description="Resolution percentage (0: the preset's)")
    engine: EnumProperty(name="Engine", items=[("PRESET", "Preset", "The preset's engine"),
                                               ("eevee", "Eevee", "Render with Eevee"),
                                               ("cycles", "Cycles", "Render with Cycles on the CPU")],
                         default="PRESET")
    output_dir: StringProperty(name="Output", subtype="DIR_PATH", default="//scan_result", **_BLEND_RELATIVE,
                               description="Result directory: scan_00/ frames, cloud, mesh, report")
    last_report: StringProperty(name="Report", subtype="FILE_PATH", default="")
    forward_pct: FloatProperty(name="Forward %", default=-1.0)
    backward_pct: FloatProperty(name="Backward %", default=-1.0)
    total_pct: FloatProperty(name="Total %", default=-1.0)
    result_layout: EnumProperty(name="Layout", default="side_by_side",
                                items=[("side_by_side", "Side by Side", "The ground truth beside the reconstruction (+X)"),
                                       ("overlay", "Overlay", "The ground truth in place, over the reconstruction")],
                                description="Where the imported ground truth goes")
    truth_display: EnumProperty(name="Truth", default="SOLID", update=_update_truth_display,
                                items=[("SOLID", "Solid", "The ground truth with its heat map"),
                                       ("WIRE", "Wire", "The ground truth as a wireframe in front"),
                                       ("HIDDEN", "Hidden", "The ground truth hidden")],
                                description="How the imported ground truth is shown")
    show_legend: BoolProperty(name="Legend", default=False, update=_update_show_legend,
                              description="Draw the heat map's colour scale in the 3D views")

    def preset_dict(self) -> dict:
        from ..core.presets import load_preset, with_overrides
        return with_overrides(load_preset(self.preset), **{
            "capture.frames": self.frames or None,
            "capture.resolution_percent": self.resolution_percent or None,
            "capture.engine": None if self.engine == "PRESET" else self.engine,
        })


CLASSES = (ScannerSettings,)


def attach():
    bpy.types.Scene.turntable_scanner = bpy.props.PointerProperty(type=ScannerSettings)


def detach():
    if hasattr(bpy.types.Scene, "turntable_scanner"):
        del bpy.types.Scene.turntable_scanner
