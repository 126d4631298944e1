"""One scan as the UI runs it: the command line's ObjectScan (every pose of the object), one frame
per tick, with progress, live preview, cancel and resume. The modal operator calls tick() from a
timer; in background mode (no timers) the operator's execute() calls the same tick() in a loop.
After the last frame: registration and merge (several poses), mesh, report, and the result
imported beside the ground truth with its heat map."""

from __future__ import annotations

import time
from pathlib import Path

from .capture import ObjectScan
from .live_preview import update_preview

REUSED_TICK_S = 0.2  # frames found on disk (Resume) are read in batches of about this long per tick


class ScanSession:
    def __init__(self, scene, ob, out_dir, preset: dict, resume: bool = False, live_preview: bool = True,
                 import_result: bool = True, calibration=None):
        """`calibration`: a calibration.json to reconstruct with (as `scan --calibration`), checked
        against the preset's image size before anything renders."""
        self.scene, self.settings = scene, scene.turntable_scanner
        self.calibration = None if calibration is None else Path(calibration)
        one_rig = None
        if self.calibration is not None:  # one rig for every pose, the calibration's (core.one_rig)
            data = _check_calibration(self.calibration, preset)
            from ..core.one_rig import check_calibration_rig
            one_rig = lambda sizing: check_calibration_rig(data, sizing, self.calibration)  # noqa: E731
        self.job = ObjectScan(scene, ob, out_dir, preset, resume=resume, one_rig=one_rig)
        self.live_preview = live_preview
        self.import_result = import_result
        self.started = time.perf_counter()
        self.cancelled = False
        self.preview_points = 0
        tt = self.job.job.scan.turntable
        self._point_radius = 0.004 * max(2 * tt.radius, tt.height)
        self.settings.scan_running = True
        self._show(self.status(0))

    @property
    def total(self) -> int:
        return self.job.total

    @property
    def index(self) -> int:
        return self.job.index

    def eta_s(self) -> float | None:
        """Seconds left at the pace of the frames rendered (or reused) in this session."""
        done = self.job.rendered + self.job.reused
        if done == 0:
            return None
        return (time.perf_counter() - self.started) / done * (self.total - self.index)

    def status(self, points: int) -> str:
        eta = self.eta_s()
        eta_text = "" if eta is None else f", ETA {int(eta) // 60}:{int(eta) % 60:02d}"
        j = self.job
        pose = f"Pose {j.pose + 1}/{j.n_poses}, " if j.n_poses > 1 else ""
        return f"{pose}Frame {j.job.index}/{j.job.total}{eta_text}, {points} points"

    def _show(self, text: str) -> None:
        self.settings.scan_progress = self.index / max(1, self.total)
        self.settings.scan_status = text

    def tick(self) -> bool:
        """Render one frame (frames on disk: read them, for up to REUSED_TICK_S), feed them to the
        current pose's cloud, update the preview and the progress. False once every pose is done."""
        t0 = time.perf_counter()
        while True:
            reused = self.job.reused
            more = self.job.step()
            if not more or self.job.reused == reused or time.perf_counter() - t0 > REUSED_TICK_S:
                break
        pts = self.job.builder.cloud().points  # the current pose's points, in its own turntable frame
        if self.live_preview:
            update_preview(self.scene, pts, self._point_radius)
            self.preview_points = len(pts)
        self._show(self.status(len(pts)))
        return more

    def cancel(self) -> None:
        """Stop: the frames rendered so far stay on disk, the object goes back where it was, and
        Resume continues from them."""
        self.cancelled = True
        self.job.cancel()
        self.settings.scan_running = False
        j = self.job
        where = f"pose {j.pose + 1}/{j.n_poses}, " if j.n_poses > 1 else ""
        self._show(f"Cancelled at {where}frame {j.job.index}/{j.job.total}: {self.index} frames kept, "
                   "Resume continues")

    def finish(self) -> dict:
        """Reconstruct (registering and merging the poses) and measure, after the last frame; the
        report, also shown in the Results panel; the result imported with its heat map."""
        self._show("Registering and merging the poses..." if self.job.n_poses > 1 else "Reconstructing...")
        try:
            if self.calibration is None:
                report = self.job.reconstruct()
            else:  # scan.json told the calibrated rig, the frames read again with it
                from ..core.calibration_output import apply_calibration
                from ..core.pipeline import reconstruct
                for job in self.job.jobs:
                    apply_calibration(job.scan_dir, self.calibration)
                if self.job.n_poses > 1:
                    self.job._place(0)  # the result's frame: the first pose
                report = reconstruct(self.job.out_dir, self.job.preset, out_dir=self.job.out_dir)
        finally:
            self.settings.scan_running = False
        out = self.job.out_dir
        show_report(self.settings, report, out)
        if self.live_preview and self.job.n_poses > 1:  # the merged, registered cloud, in the first pose's frame
            from ..core.mesh_io import read_cloud
            update_preview(self.scene, read_cloud(out / report["outputs"]["cloud"])[0], self._point_radius)
        if self.import_result and report.get("accuracy") and (out / "truth.ply").exists():
            from .result_import import import_result
            import_result(self.scene, out, self.settings.result_layout)
        points = report.get("points") or {}  # a merge's count, else one pose's after clean-up
        self._show(f"Done: {self.job.n_poses} pose(s), {self.total} frames, "
                   f"{points.get('merged', points.get('after_cluster_filter', '?'))} points")
        return report


def _check_calibration(path: Path, preset: dict) -> dict:
    """A calibration the scan can take: its file readable and its image the preset's size; its data
    (the poses are checked against its rig once planned: core.one_rig.check_calibration_rig)."""
    from ..core.calibration_output import load_calibration
    from ..core.errors import InputError
    from ..core.rig_geometry import image_size
    camera, _, _, data = load_calibration(path)
    w, h = image_size(preset)
    if (camera.width, camera.height) != (w, h):
        raise InputError(f"calibrated for {camera.width}x{camera.height} frames, the scan's are {w}x{h}: calibrate "
                         "with the scan's resolution", path, "image")
    return data


def show_report(settings, report: dict, out_dir=None) -> None:
    """The Results panel's numbers from a report (None where there is no ground truth), and the
    per-pose registration table of a multi-pose result."""
    acc = report.get("accuracy") or {}
    settings.forward_pct = acc.get("forward_pct", -1.0)
    settings.backward_pct = acc.get("backward_pct", -1.0)
    settings.total_pct = acc.get("total_pct", -1.0)
    settings.max_forward_pct_L = (acc.get("forward") or {}).get("max_pct_L", -1.0) or -1.0
    settings.fscore_pct = acc.get("fscore_0_5pct", -1.0) if acc.get("fscore_0_5pct") is not None else -1.0
    settings.registration_poses.clear()
    for p in (report.get("registration") or {}).get("poses", []):
        row = settings.registration_poses.add()
        row.scan = str(p.get("scan", ""))
        row.status = str(p.get("status", ""))
        row.fitness = float(p.get("fitness") or 0.0)
        row.rmse_pct_L = float(p.get("rmse_pct_L") or 0.0)
        row.rotation_error_deg = float(p["rotation_error_deg"]) if p.get("rotation_error_deg") is not None else -1.0
        row.message = str(p.get("message") or "")
    if out_dir is not None:
        settings.last_report = str(Path(out_dir) / "report.html")
