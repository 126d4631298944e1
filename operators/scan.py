"""scanner.create_rig, scanner.scan, scanner.reconstruct, scanner.evaluate: the UI's way to the same
functions the command line runs (addon.rig, addon.capture via ScanSession, core.pipeline.reconstruct,
core.evaluate.evaluate)."""

from __future__ import annotations

from pathlib import Path

import bpy

from ..core.errors import InputError


def _active_mesh(context):
    ob = context.active_object
    if ob is None or ob.type != "MESH":
        return None
    return ob


def _output_dir(op, context) -> Path | None:
    s = context.scene.turntable_scanner
    if s.output_dir.startswith("//") and not bpy.data.filepath:
        op.report({"ERROR"}, f"Output '{s.output_dir}' is relative to the .blend file, which is not saved: "
                             "save the file or choose an absolute Output folder")
        return None
    return Path(bpy.path.abspath(s.output_dir))


def _tag_redraw(context) -> None:
    for window in context.window_manager.windows:
        for area in window.screen.areas:
            if area.type in ("VIEW_3D", "STATUSBAR"):
                area.tag_redraw()


def _mesh_and_output(op, context, missing: str):
    """(the active mesh, the output folder) for an operator that renders, or None (reported)."""
    ob = _active_mesh(context)
    if ob is None:
        op.report({"ERROR"}, missing)
        return None
    out = _output_dir(op, context)
    return None if out is None else (ob, out)


def begin_modal(op, context, total: int) -> None:
    """A modal operator's progress bar and timer (op._timer)."""
    wm = context.window_manager
    wm.progress_begin(0, total)
    op._timer = wm.event_timer_add(0.01, window=context.window)
    wm.modal_handler_add(op)


def end_modal(op, context) -> None:
    """The timer, progress bar and status text of begin_modal gone."""
    wm = context.window_manager
    if op._timer is not None:
        wm.event_timer_remove(op._timer)
        op._timer = None
    wm.progress_end()
    context.workspace.status_text_set(None)
    _tag_redraw(context)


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
    bl_description = ("Render the turntable sequence of the active mesh, reconstruct it and measure it; "
                      "Esc stops and keeps the frames so far (Resume continues)")
    bl_options = {"REGISTER"}

    resume: bpy.props.BoolProperty(name="Resume", default=False,
                                   description="Continue a scan from the frames already in the output")

    _session = None
    _timer = None

    def _start(self, context):
        from ..addon.scan_session import ScanSession
        found = _mesh_and_output(self, context, "Select a mesh object to scan")
        if found is None:
            return None
        ob, out = found
        s = context.scene.turntable_scanner
        try:
            calibration = bpy.path.abspath(s.calibration_file) if s.use_calibration and s.calibration_file else None
            return ScanSession(context.scene, ob, out, s.preset_dict(), resume=self.resume,
                               live_preview=s.live_preview and not bpy.app.background, calibration=calibration)
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return None

    def _finish(self, context, session) -> set:
        try:
            report = session.finish()
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        s = context.scene.turntable_scanner
        self.report({"INFO"}, f"Scanned {session.job.ob.name}: forward {s.forward_pct:.2f} %, "
                              f"report {s.last_report}")
        return {"FINISHED"}

    def execute(self, context):
        """Background mode (no timers) and scripts: the same per-frame tick, in a loop."""
        session = self._start(context)
        if session is None:
            return {"CANCELLED"}
        try:
            while session.tick():
                pass
        except BaseException:
            session.cancel()
            raise
        return self._finish(context, session)

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        session = self._start(context)
        if session is None:
            return {"CANCELLED"}
        self._session = session
        begin_modal(self, context, session.total)
        context.workspace.status_text_set(f"Scanning: {context.scene.turntable_scanner.scan_status}  (Esc: stop)")
        return {"RUNNING_MODAL"}

    def _end(self, context):
        end_modal(self, context)

    def modal(self, context, event):
        session = self._session
        if event.type == "ESC":
            session.cancel()
            self._end(context)
            self.report({"WARNING"}, context.scene.turntable_scanner.scan_status)
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            more = session.tick()
        except Exception as exc:  # a frame that cannot be rendered or read: stop, keep what is on disk
            session.cancel()
            self._end(context)
            self.report({"ERROR"}, f"Scan stopped at frame {session.index}: {exc}")
            return {"CANCELLED"}
        context.window_manager.progress_update(session.index)
        context.workspace.status_text_set(f"Scanning: {context.scene.turntable_scanner.scan_status}  (Esc: stop)")
        _tag_redraw(context)
        if more:
            return {"RUNNING_MODAL"}
        self._end(context)
        return self._finish(context, session)


class SCANNER_OT_reconstruct(bpy.types.Operator):
    bl_idname = "scanner.reconstruct"
    bl_label = "Reconstruct"
    bl_description = ("Reconstruct the frames in the output folder again with the Reconstruct settings "
                      "(cloud, mesh, report), as `turntable-scanner reconstruct` does")
    bl_options = {"REGISTER"}

    def execute(self, context):
        from ..addon.scan_session import show_report
        from ..core.pipeline import reconstruct
        out = _output_dir(self, context)
        if out is None:
            return {"CANCELLED"}
        s = context.scene.turntable_scanner
        try:
            report = reconstruct(out, s.preset_dict(), out_dir=out)
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        show_report(s, report, out)
        self.report({"INFO"}, f"Reconstructed {out}: {report['mesh']['vertices']} vertices"
                              + (f", forward {s.forward_pct:.2f} %" if s.forward_pct >= 0 else ""))
        return {"FINISHED"}


class SCANNER_OT_evaluate(bpy.types.Operator):
    bl_idname = "scanner.evaluate"
    bl_label = "Evaluate"
    bl_description = "Measure a mesh against its ground truth, as `turntable-scanner evaluate` does"
    bl_options = {"REGISTER"}

    truth: bpy.props.StringProperty(name="Truth", subtype="FILE_PATH", default="",
                                    description="Ground-truth mesh (empty: truth.ply in the output folder)")
    mesh: bpy.props.StringProperty(name="Mesh", subtype="FILE_PATH", default="",
                                   description="Reconstructed mesh (empty: mesh.ply in the output folder)")
    json_path: bpy.props.StringProperty(name="JSON", subtype="FILE_PATH", default="",
                                        description="Also write the numbers to this JSON file")

    def execute(self, context):
        from ..addon.scan_session import show_report
        from ..core.evaluate import evaluate
        from ..core.mesh_io import read_mesh
        from ..core.scan_format import write_json_atomic
        out = None
        if not (self.truth and self.mesh):
            out = _output_dir(self, context)
            if out is None:
                return {"CANCELLED"}
        truth = Path(bpy.path.abspath(self.truth)) if self.truth else out / "truth.ply"
        mesh = Path(bpy.path.abspath(self.mesh)) if self.mesh else out / "mesh.ply"
        try:
            acc = evaluate(read_mesh(truth), read_mesh(mesh))
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        if self.json_path:
            write_json_atomic(bpy.path.abspath(self.json_path), acc)
        s = context.scene.turntable_scanner
        show_report(s, {"accuracy": acc})
        self.report({"INFO"}, f"{mesh.name} against {truth.name}: forward {acc['forward_pct']:.2f} %, "
                              f"backward {acc['backward_pct']:.2f} %, total {acc['total_pct']:.2f} %")
        return {"FINISHED"}


CLASSES = (SCANNER_OT_create_rig, SCANNER_OT_scan, SCANNER_OT_reconstruct, SCANNER_OT_evaluate)
