"""scanner.calibrate: the Calibrate panel's capture (addon.calibration_rig.CalibrationCapture, as
`calibrate --engine eevee` runs it), one frame per timer tick, Esc to stop; the scores go into the
panel's table and its calibration.json into the Scan's "Use This Calibration"."""

from __future__ import annotations

import bpy

from ..core.errors import InputError
from .scan import _mesh_and_output, begin_modal, end_modal

CALIBRATION_DIR = "calibration"


class SCANNER_OT_calibrate(bpy.types.Operator):
    bl_idname = "scanner.calibrate"
    bl_label = "Calibrate"
    bl_description = ("Render a chessboard on the turntable with the Scan's rig and engine, calibrate from it with "
                      "OpenCV and score the calibration against the rig (Output/calibration); Esc stops")
    bl_options = {"REGISTER"}

    _capture = None
    _timer = None

    def _start(self, context):
        from ..addon.calibration_rig import capture_from_settings
        found = _mesh_and_output(self, context, "Select the mesh object to calibrate the rig for")
        if found is None:
            return None
        ob, out = found
        s = context.scene.turntable_scanner
        try:
            capture = capture_from_settings(context.scene, ob, s, out / CALIBRATION_DIR)
        except InputError as exc:
            self.report({"ERROR"}, str(exc))
            return None
        s.calib_running, s.calib_progress = True, 0.0
        s.calib_status = f"Frame 0/{capture.total}"
        return capture

    def _tick(self, context, capture) -> bool:
        more = capture.step()
        s = context.scene.turntable_scanner
        s.calib_progress = capture.index / capture.total
        s.calib_status = f"Frame {capture.index}/{capture.total}"
        return more

    def _finish(self, context, capture) -> set:
        from ..addon.calibration_rig import show_calibration
        s = context.scene.turntable_scanner
        s.calib_status = "Calibrating..."
        try:
            data, result = capture.finish()
        except InputError as exc:
            s.calib_running, s.calib_status = False, "Failed: see the message"
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        s.calib_running = False
        show_calibration(s, data, capture.out_dir / "calibration.json")
        sc = data["scores"]
        s.calib_status = (f"Done: reprojection {sc['reprojection_rms_px']:.3f} px, {len(result.views)} views"
                          + (f", {len(result.skipped)} skipped" if result.skipped else ""))
        self.report({"INFO"}, f"Calibrated: {capture.out_dir / 'calibration.json'}")
        return {"FINISHED"}

    def _cancel(self, context, capture, why: str) -> None:
        capture.cancel()
        s = context.scene.turntable_scanner
        s.calib_running = False
        s.calib_status = f"{why} at frame {capture.index}/{capture.total}"

    def execute(self, context):
        """Background mode (no timers) and scripts: the same per-frame tick, in a loop."""
        capture = self._start(context)
        if capture is None:
            return {"CANCELLED"}
        try:
            while self._tick(context, capture):
                pass
        except BaseException:
            self._cancel(context, capture, "Stopped")
            raise
        return self._finish(context, capture)

    def invoke(self, context, event):
        if bpy.app.background:
            return self.execute(context)
        capture = self._start(context)
        if capture is None:
            return {"CANCELLED"}
        self._capture = capture
        begin_modal(self, context, capture.total)
        return {"RUNNING_MODAL"}

    def _end(self, context):
        end_modal(self, context)

    def modal(self, context, event):
        capture = self._capture
        if event.type == "ESC":
            self._cancel(context, capture, "Cancelled")
            self._end(context)
            self.report({"WARNING"}, context.scene.turntable_scanner.calib_status)
            return {"CANCELLED"}
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        try:
            more = self._tick(context, capture)
        except Exception as exc:
            self._cancel(context, capture, "Stopped")
            self._end(context)
            self.report({"ERROR"}, f"Calibration stopped at frame {capture.index}: {exc}")
            return {"CANCELLED"}
        context.window_manager.progress_update(capture.index)
        context.workspace.status_text_set(f"Calibrating: {context.scene.turntable_scanner.calib_status}  (Esc: stop)")
        _tag_redraw(context)
        if more:
            return {"RUNNING_MODAL"}
        self._end(context)
        return self._finish(context, capture)


CLASSES = (SCANNER_OT_calibrate,)
