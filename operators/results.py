"""Result operators: import a scan result with its heat map, show/hide the truth, the legend, the report."""

from __future__ import annotations

from pathlib import Path

import bpy

from ..core.errors import InputError


def _result_dir(context, directory: str) -> Path:
    return Path(bpy.path.abspath(directory or context.scene.turntable_scanner.output_dir))


class SCANNER_OT_import_result(bpy.types.Operator):
    bl_idname = "scanner.import_result"
    bl_label = "Import Result"
    bl_description = ("Import the reconstruction and the ground truth of a result directory, "
                      "coloured by their distance to each other")
    bl_options = {"REGISTER", "UNDO"}

    directory: bpy.props.StringProperty(name="Result", subtype="DIR_PATH", default="",
                                        description="Result directory (empty: the scene's output directory)")
    layout: bpy.props.EnumProperty(name="Layout", default="side_by_side",
                                   items=[("side_by_side", "Side by Side", "The ground truth beside the reconstruction"),
                                          ("overlay", "Overlay", "The ground truth in place, as a wireframe")])

    def invoke(self, context, event):
        s = context.scene.turntable_scanner
        if not self.directory:
            self.directory = s.output_dir
        if not self.properties.is_property_set("layout"):
            self.layout = s.result_layout
        return self.execute(context)

    def execute(self, context):
        from ..addon.result_import import import_result
        d = _result_dir(context, self.directory)
        try:
            recon, truth = import_result(context, d, self.layout)
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Imported {recon.name} ({len(recon.data.vertices)} vertices) and "
                              f"{truth.name} from {d}")
        return {"FINISHED"}


class SCANNER_OT_toggle_truth(bpy.types.Operator):
    bl_idname = "scanner.toggle_truth"
    bl_label = "Show/Hide Truth"
    bl_description = "Show or hide the imported ground truth"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from ..addon.result_import import result_info, result_objects
        truth = result_objects()[1]
        if truth is None:
            self.report({"ERROR"}, "No result imported: use Import Result first")
            return {"CANCELLED"}
        s = context.scene.turntable_scanner
        if s.truth_display != "HIDDEN":
            s.truth_display = "HIDDEN"
        else:
            overlay = (result_info() or {}).get("layout") == "overlay"
            s.truth_display = "WIRE" if overlay else "SOLID"
        self.report({"INFO"}, f"Ground truth: {s.truth_display.lower()}")
        return {"FINISHED"}


class SCANNER_OT_toggle_legend(bpy.types.Operator):
    bl_idname = "scanner.toggle_legend"
    bl_label = "Toggle Legend"
    bl_description = "Draw or hide the heat map's colour scale in the 3D views"

    def execute(self, context):
        s = context.scene.turntable_scanner
        s.show_legend = not s.show_legend  # its update adds/removes the draw handler
        self.report({"INFO"}, f"Legend {'on' if s.show_legend else 'off'}")
        return {"FINISHED"}


class SCANNER_OT_open_report(bpy.types.Operator):
    bl_idname = "scanner.open_report"
    bl_label = "Open Report"
    bl_description = "Open report.html of the result directory in the web browser"

    directory: bpy.props.StringProperty(name="Result", subtype="DIR_PATH", default="",
                                        description="Result directory (empty: the imported result's, "
                                                    "else the scene's output directory)")

    def execute(self, context):
        from ..addon.result_import import result_info
        info = result_info() or {}
        d = Path(bpy.path.abspath(self.directory)) if self.directory else \
            Path(info["result_dir"]) if "result_dir" in info else _result_dir(context, "")
        path = d / "report.html"
        if not path.exists():
            self.report({"ERROR"}, f"No report: {path} does not exist")
            return {"CANCELLED"}
        if bpy.app.background:
            self.report({"INFO"}, f"Report: {path}")
            return {"FINISHED"}
        bpy.ops.wm.url_open(url=path.resolve().as_uri())
        self.report({"INFO"}, f"Opened {path}")
        return {"FINISHED"}


CLASSES = (SCANNER_OT_import_result, SCANNER_OT_toggle_truth, SCANNER_OT_toggle_legend, SCANNER_OT_open_report)
