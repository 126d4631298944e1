"""scanner.teach_frame: the teaching view of one frame (laser image, stripe pixels, rays, points)."""

from __future__ import annotations

import bpy

from ..core.errors import InputError


class SCANNER_OT_teach_frame(bpy.types.Operator):
    bl_idname = "scanner.teach_frame"
    bl_label = "Show Frame"
    bl_description = ("Show one frame stage by stage: its laser image, the detected stripe pixels, the "
                      "camera rays through them to the laser plane, and the points they give")
    bl_options = {"REGISTER", "UNDO"}

    step: bpy.props.IntProperty(name="Step", default=0, description="Move the frame slider by this much first")

    def execute(self, context):
        from ..addon.properties import _batch
        from ..addon.teaching import show_frame
        from ..core.scan_format import find_scans
        s = context.scene.turntable_scanner
        try:
            if self.step:
                from pathlib import Path
                from ..core.scan_format import load_scan
                n = len(load_scan(find_scans(Path(bpy.path.abspath(s.output_dir)))[0]).frames)
                with _batch():  # one rebuild, below
                    s.teach_frame = (s.teach_frame + self.step) % n
            info = show_frame(context.scene, s.teach_frame)
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"Frame {info['frame']} at {info['angle_deg']:.1f} deg: {info['stripe_pixels']} "
                              f"stripe pixels, {info['points']} points ({info['rays']} rays drawn)")
        return {"FINISHED"}


class SCANNER_OT_teach_clear(bpy.types.Operator):
    bl_idname = "scanner.teach_clear"
    bl_label = "Clear"
    bl_description = "Remove the teaching view's objects"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from ..addon.teaching import clear_teaching_view
        clear_teaching_view()
        return {"FINISHED"}


CLASSES = (SCANNER_OT_teach_frame, SCANNER_OT_teach_clear)
