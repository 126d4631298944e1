"""scanner.create_rig and scanner.scan: the UI's way to the same functions the command line runs."""

from __future__ import annotations

import bpy

from ..core.errors import InputError


def _active_mesh(context):
    ob = context.active_object
    if ob is None or ob.type != "MESH":
        return None
    return ob


class SCANNER_OT_create_rig(bpy.types.Operator):
    bl_idname = "scanner.create_rig"
    bl_label = "Create Rig"
    bl_description = "Place the active mesh on a virtual turntable with a line laser and a camera"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        from ..addon.rig import create_rig
        ob = _active_mesh(context)
        if ob is None:
            self.report({"ERROR"}, "Select a mesh object to scan")
            return {"CANCELLED"}
        try:
            create_rig(context.scene, ob, context.scene.turntable_scanner.preset_dict())
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        return {"FINISHED"}


class SCANNER_OT_scan(bpy.types.Operator):
    bl_idname = "scanner.scan"
    bl_label = "Scan"
    bl_description = "Render the turntable sequence of the active mesh, reconstruct it and measure it"
    bl_options = {"REGISTER"}

    resume: bpy.props.BoolProperty(name="Resume", default=False,
                                   description="Continue a scan from the frames already in the output")

    def execute(self, context):
        from ..addon.capture import ScanJob
        ob = _active_mesh(context)
        if ob is None:
            self.report({"ERROR"}, "Select a mesh object to scan")
            return {"CANCELLED"}
        s = context.scene.turntable_scanner
        if s.output_dir.startswith("//") and not bpy.data.filepath:
            self.report({"ERROR"}, f"Output '{s.output_dir}' is relative to the .blend file, which is not saved: "
                                   "save the file or choose an absolute Output folder")
            return {"CANCELLED"}
        out = bpy.path.abspath(s.output_dir)
        try:
            job = ScanJob(context.scene, ob, out, s.preset_dict(), resume=self.resume)
            job.run()
            report = job.reconstruct()
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        acc = report.get("accuracy") or {}
        s.forward_pct = acc.get("forward_pct", -1.0)
        s.backward_pct = acc.get("backward_pct", -1.0)
        s.total_pct = acc.get("total_pct", -1.0)
        s.last_report = str(job.out_dir / "report.html")
        self.report({"INFO"}, f"Scanned {ob.name}: forward {s.forward_pct:.2f} %, report {s.last_report}")
        return {"FINISHED"}


CLASSES = (SCANNER_OT_create_rig, SCANNER_OT_scan)
