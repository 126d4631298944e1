"""One scan as the UI runs it: the command line's ScanJob, one frame per tick, with progress, live
preview, cancel and resume. The modal operator calls tick() from a timer; in background mode (no
timers) the operator's execute() calls the same tick() in a loop."""

from __future__ import annotations

import time
from pathlib import Path

from .capture import ScanJob
from .live_preview import update_preview


class ScanSession:
    def __init__(self, scene, ob, out_dir, preset: dict, resume: bool = False, live_preview: bool = True):
        self.scene, self.settings = scene, scene.turntable_scanner
        self.job = ScanJob(scene, ob, out_dir, preset, resume=resume)
        self.live_preview = live_preview
        self.started = time.perf_counter()
        self.cancelled = False
        self.preview_points = 0
        tt = self.job.scan.turntable
        self._point_radius = 0.004 * max(2 * tt.radius, tt.height)
        self.settings.scan_running = True
        self._show(f"Frame 0/{self.total}")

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
        return f"Frame {self.index}/{self.total}{eta_text}, {points} points"

    def _show(self, text: str) -> None:
        self.settings.scan_progress = self.index / max(1, self.total)
        self.settings.scan_status = text

    def tick(self) -> bool:
        """Render (or reuse) one frame, feed it to the cloud, update the preview and the progress.
        False once every frame is done."""
        more = self.job.step()
        pts = self.job.builder.cloud().points
        if self.live_preview:
            update_preview(self.scene, pts, self._point_radius)
            self.preview_points = len(pts)
        self._show(self.status(len(pts)))
        return more

    def cancel(self) -> None:
        """Stop: the frames rendered so far stay on disk, and Resume continues from them."""
        self.cancelled = True
        self.settings.scan_running = False
        self._show(f"Cancelled at frame {self.index}/{self.total}: {self.index} frames kept, Resume continues")

    def finish(self) -> dict:
        """Reconstruct and measure (after the last frame); the report, also shown in the Results panel."""
        self._show("Reconstructing...")
        try:
            report = self.job.reconstruct()
        finally:
            self.settings.scan_running = False
        show_report(self.settings, report, self.job.out_dir)
        self._show(f"Done: {self.total} frames, {report['points'].get('after_cluster_filter', '?')} points")
        return report


def show_report(settings, report: dict, out_dir=None) -> None:
    """The Results panel's numbers from a report (None where there is no ground truth)."""
    acc = report.get("accuracy") or {}
    settings.forward_pct = acc.get("forward_pct", -1.0)
    settings.backward_pct = acc.get("backward_pct", -1.0)
    settings.total_pct = acc.get("total_pct", -1.0)
    settings.max_forward_pct_L = (acc.get("forward") or {}).get("max_pct_L", -1.0) or -1.0
    settings.fscore_pct = acc.get("fscore_0_5pct", -1.0) if acc.get("fscore_0_5pct") is not None else -1.0
    if out_dir is not None:
        settings.last_report = str(Path(out_dir) / "report.html")
