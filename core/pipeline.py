"""The reconstruction pipeline: scan directory -> cloud -> mesh -> report.

Frames are processed one at a time (`CloudBuilder.add_frame`), keeping only the detected stripe
points, so memory does not grow with the number of images and the capture side can feed frames
in-process as they are rendered.
"""

from __future__ import annotations

import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import cloud as cloudmod
from .detect import detect_frame
from .errors import InputError
from .evaluate import distances, evaluate
from .images import RawFrame, read_raw
from .mesh_io import TriMesh, read_mesh, write_cloud, write_mesh
from .meshing import build_mesh
from .progress import Progress
from .scan_format import SCAN_JSON, Scan, load_scan, write_json_atomic
from .timing import StageTimer
from .triangulate import axial_radial, inside_volume, triangulate
from .validate import FrameChecks, OutputSet, check_frames, check_truth_fits

REPORT_FORMAT = "turntable-report"
# report.json laser_consistency warns when the median nearest-neighbour distance between two lasers'
# clouds exceeds this many sampling scales (the spacing of the merged cloud): two lasers that agree
# interleave their stripes on one surface, so their clouds lie within about one spacing of each other.
LASER_CONSISTENCY_WARN_RATIO = 1.5
MM_PER_UNIT = {"m": 1000.0, "cm": 10.0, "mm": 1.0}
REPORT_VERSION = 1


@dataclass
class Cloud:
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    viewpoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    confidence: np.ndarray = field(default_factory=lambda: np.zeros(0))
    laser_id: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int16))
    frame: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    row: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))  # image row of the stripe point
    cut: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))  # from a stripe run cut by an edge

    def subset(self, keep: np.ndarray) -> "Cloud":
        return Cloud(self.points[keep], self.viewpoints[keep], self.confidence[keep],
                     self.laser_id[keep], self.frame[keep], self.row[keep], self.cut[keep])

    def __len__(self):
        return len(self.points)


def floor_margin(scan: Scan, settings: dict) -> float:
    """Height above the turntable under which stripe points count as the plate (`floor_margin_pct`
    of the turntable's working cylinder size)."""
    tt = scan.turntable
    return float(settings.get("floor_margin_pct", 0.5)) / 100.0 * max(2 * tt.radius, tt.height)


class CloudBuilder:
    """Turns frames into object-frame points, one frame at a time."""

    def __init__(self, scan: Scan, settings: dict, timer: StageTimer | None = None, layouts: dict | None = None,
                 merge: bool = False):
        """`layouts`: the frames' TIFF layouts by path, from validate.check_frames (headers read once).
        `merge`: this pose's cloud joins a multi-pose merge: `cut_flank_drop` applies (a single
        pose keeps those cut runs: there they are the only measurement of what they see)."""
        self.scan, self.settings = scan, settings
        self._detect_settings = settings if merge else {**settings, "cut_flank_drop": 0.0}
        self.layouts = layouts or {}
        self.timer = timer or StageTimer()
        self.floor = floor_margin(scan, settings)
        self._parts: list[tuple] = []
        self._pending: list[tuple] = []  # (frame, stripe points) detected, not yet triangulated
        self._pending_points = 0
        self.frames_done = 0
        self.points_detected = 0
        self._laser_off = {f.index: f for f in scan.laser_off}
        self._laser_off_at = {_angle_key(f.angle_deg): f for f in scan.laser_off}
        self.checks = FrameChecks(threshold=settings.get("threshold"))

    def background(self, frame, timer: StageTimer | None = None):
        """The laser-off frame taken at the same turntable step (same angle, else same index):
        ambient light and the object's own colour, subtracted before detection. None when the scan
        has none for it. With several lasers, one laser-off frame serves every laser of its step."""
        off = self._laser_off_at.get(_angle_key(frame.angle_deg)) or self._laser_off.get(frame.index)
        if off is None:
            return None
        with (timer or self.timer).stage("decode"):
            return self.load(off)

    def laser_color(self, frame):
        return self.scan.laser(frame.laser_id).color if frame.laser_id is not None else (1.0, 0.0, 0.0)

    def detect(self, frame, image: RawFrame, timer: StageTimer | None = None):
        """The stripe points of one frame (laser-off frame subtracted); pure, so frames can be
        detected in worker threads. `timer` collects that thread's stage times."""
        timer = timer or self.timer
        background = self.background(frame, timer)
        with timer.stage("detect"):
            return detect_frame(image, self._detect_settings, background, self.laser_color(frame))

    def add_frame(self, frame, image: RawFrame | np.ndarray) -> int:
        """Detect the stripe in one frame: as stored (RawFrame, from disk) or as linear float RGB
        (in-process, from a renderer). Only the stripe points are kept; they are triangulated in
        batches (one vectorised pass over many frames). Returns the number of stripe points."""
        if not isinstance(image, RawFrame):
            image = RawFrame(np.asarray(image), 1.0)
        return self._accept(frame, image, self.detect(frame, image))

    def _accept(self, frame, image: RawFrame | None, stripes, saturated: float | None = None,
                peak: float | None = None) -> int:
        """Book one detected frame, in frame order: content checks, points pending triangulation."""
        self.checks.frame(frame, self.scan.frame_path(frame), image, len(stripes), self.laser_color(frame), saturated, peak)
        self.points_detected += len(stripes)
        if len(stripes):
            self._pending.append((frame, stripes))
            self._pending_points += len(stripes)
            if self._pending_points >= self.BATCH_POINTS:
                self._triangulate_pending()
        self.frames_done += 1
        return len(stripes)

    BATCH_POINTS = 100_000

    def _triangulate_pending(self) -> None:
        if not self._pending:
            return
        with self.timer.stage("triangulate"):
            for laser_id in sorted({f.laser_id for f, _ in self._pending}):
                part = [(f, s) for f, s in self._pending if f.laser_id == laser_id]
                laser = self.scan.laser(laser_id)
                rows = np.concatenate([s.rows for _, s in part])
                u = np.concatenate([s.u for _, s in part])
                conf = np.concatenate([s.confidence for _, s in part])
                cut = np.concatenate([s.cut_flags() for _, s in part])
                index = np.concatenate([np.full(len(s), f.index, np.int32) for f, s in part])
                angle = np.concatenate([np.full(len(s), f.angle_deg) for f, s in part])
                pts, ok, eye = triangulate(u, rows + 0.5, angle, self.scan.camera, laser, self.scan.turntable)
                inside = inside_volume(pts, self.scan.turntable, self.floor)
                above = axial_radial(pts, self.scan.turntable)[0] > self.floor
                self.checks.points(above.sum(), (above & ~inside).sum())
                n = int(inside.sum())
                if n:
                    self._parts.append((pts[inside], eye[inside], conf[ok][inside], np.full(n, laser.id, np.int16),
                                        index[ok][inside], rows[ok][inside].astype(np.int32), cut[ok][inside]))
        self._pending, self._pending_points = [], 0

    def load(self, frame) -> RawFrame:
        """The frame's stored pixels from disk (checked against the scan's image size)."""
        cam = self.scan.camera
        path = self.scan.frame_path(frame)
        return read_raw(path, cam.width, cam.height, self.scan.encoding, self.scan.orient, self.layouts.get(path))

    def read_and_add(self, frame) -> int:
        with self.timer.stage("decode"):
            image = self.load(frame)
        return self.add_frame(frame, image)

    def read_and_add_all(self, frames, progress: Progress | None = None, workers: int = 2) -> None:
        """Add frames from disk: `workers` threads read and detect the next frames (read_and_detect;
        file reads, zlib and numpy release the GIL) while this thread books them in order; at most
        2 x workers frames are in flight. The decode, detect and checks stage times are summed over
        the threads; `wait` is the time this thread spent waiting for them. (Worker processes
        instead of threads read the 3 x 400 frames of `make bench` in 4.2 s instead of 8.0, but
        gained nothing in the whole reconstruction, where the previous pose's clean-up shares
        the two cores: measured 2026-12-16.)"""
        results = self._threaded(frames, workers)
        while True:
            with self.timer.stage("wait"):
                item = next(results, None)
            if item is None:
                break
            frame, stripes, saturated, peak, seconds = item
            for name, s in seconds.items():
                self.timer.add(name, s)
            self._accept(frame, None, stripes, saturated, peak)
            if progress is not None:
                progress.step()

    def _threaded(self, frames, workers: int):
        """read_and_detect of each frame in `workers` threads: (frame, its results), in frame order."""
        from collections import deque
        from concurrent.futures import ThreadPoolExecutor
        pending = deque()
        todo = iter(frames)
        with ThreadPoolExecutor(max_workers=workers) as pool:
            for f in todo:
                pending.append((f, pool.submit(read_and_detect, self, f)))
                if len(pending) >= 2 * workers:
                    break
            while pending:
                frame, future = pending.popleft()
                nxt = next(todo, None)
                if nxt is not None:
                    pending.append((nxt, pool.submit(read_and_detect, self, nxt)))
                yield (frame, *future.result())

    def cloud(self) -> Cloud:
        self._triangulate_pending()
        if not self._parts:
            return Cloud()
        cols = list(zip(*self._parts))
        return Cloud(*(np.concatenate(c) for c in cols))


def read_and_detect(builder: CloudBuilder, frame):
    """One frame from disk: its stripe points, its saturated fraction and (when it has no stripe)
    its brightest laser intensity, with the stage times (decode, detect, checks)."""
    from .validate import brightest_laser, saturated_fraction
    timer = StageTimer()
    with timer.stage("decode"):
        image = builder.load(frame)
    stripes = builder.detect(frame, image, timer)
    with timer.stage("checks"):
        saturated = saturated_fraction(image)
        peak = brightest_laser(image, builder.laser_color(frame)) if len(stripes) == 0 else None
    return stripes, saturated, peak, dict(timer.seconds)


def _angle_key(angle_deg: float) -> float:
    return round(float(angle_deg) % 360.0, 6)


class LocalGap:
    """Sampling distance at a position: half the gap between consecutive frames' stripes there
    (radius from the axis x angular step / 2), at least the spacing along a stripe; with `fill`
    (fill_spacing: the gaps are filled with support points that far apart), at most that."""

    def __init__(self, scan: Scan, along: float, step_rad: float, fill: float | None = None):
        self.turntable, self.along, self.step, self.fill = scan.turntable, along, step_rad, fill

    def __call__(self, x: np.ndarray, nearest=None) -> np.ndarray:
        gap = np.maximum(self.along, 0.5 * axial_radial(x, self.turntable)[1] * self.step)
        return gap if self.fill is None else np.minimum(gap, max(self.along, self.fill))


def fill_spacing(points, along: float, settings: dict) -> float | None:
    """Spacing of the support points between stripes (`reconstruct.fill_between`, Poisson only):
    the finest Poisson cell (closer points constrain the surface no further), at least the spacing
    along a stripe; None when off. Where the gaps are filled, the trim measures from these points,
    and where they are not (a depth edge, a fold, a rim), a wider trim would keep a surface that
    Poisson bridged over the gap without data."""
    if not settings.get("fill_between", False) or settings.get("mesher", "poisson") != "poisson":
        return None
    from .meshing import poisson_cell
    return max(along, poisson_cell(points, int(settings.get("poisson_depth", 9))))


def stripe_support(points, frame, cut, normals, spacing: float, link: float, settings: dict):
    """(points, normals) along each frame's stripe between samples more than 2 spacings apart
    (cloud.along_stripes; segments up to `link`, the distance that joins neighbouring stripes), for
    the Poisson mesher (`reconstruct.fill_stripes`), and between consecutive frames' stripes where
    their tangent planes agree (cloud.across_stripes, `fill_between`, fill_spacing apart); with
    `fill_clean_only`, only between points not from cut stripe runs; None when both are off."""
    fill = fill_spacing(points, spacing, settings)
    if not (settings.get("fill_stripes", False) or fill) or settings.get("mesher", "poisson") != "poisson":
        return None
    trusted = ~np.asarray(cut, bool) if settings.get("fill_clean_only", False) else None
    parts = [cloudmod.along_stripes(points, frame, spacing, link, normals, trusted)] if settings.get("fill_stripes") else []
    if fill:  # and between consecutive frames' stripes (`fill_between`)
        parts.append(cloudmod.across_stripes(points, frame, normals, fill, link, trusted))
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def cloud_normals(c: Cloud, settings: dict, scale: float) -> np.ndarray:
    """Normals of a cleaned pose cloud, oriented towards each point's camera position
    (`normal_k` neighbours within `normal_radius` x the sampling scale: cloud.oriented_normals)."""
    return cloudmod.oriented_normals(c.points, c.viewpoints, k=int(settings.get("normal_k", 16)),
                                     radius=float(settings.get("normal_radius", 1.5)) * scale)


def frame_step_rad(scan: Scan, image_skip: int = 1) -> float:
    if len(scan.frames) < 2:
        return 0.0
    return float(np.radians(abs(scan.frames[1].angle_deg - scan.frames[0].angle_deg) * image_skip))


def full_turn(scan: Scan) -> bool:
    """Whether the frames cover a whole turn evenly (the last frame's next step is the first)."""
    if len(scan.frames) < 2:
        return False
    step = scan.frames[1].angle_deg - scan.frames[0].angle_deg
    return abs(scan.frames[-1].angle_deg + step - scan.frames[0].angle_deg - 360.0) < 1e-6


def sampling_distances(c: Cloud, scan: Scan, image_skip: int = 1) -> tuple[float, float]:
    """(scale, link) of a turntable cloud, which is dense along each stripe and sparse between
    frames, the gap between stripes growing with the distance from the axis:

    - scale: the larger of the spacing along a stripe (nearest neighbour) and the gap between
      consecutive frames' stripes at the median radius; normals and filters use it (scaled by the
      nearest-neighbour distance alone, they cut the surface into strips);
    - link: twice that gap at the 95th percentile radius, which joins a point to the neighbouring
      stripes almost everywhere (the median gap would cut the outer parts into islands).
    """
    along = cloudmod.mean_spacing(c.points)
    step = frame_step_rad(scan, image_skip)
    if step == 0 or len(c) == 0:
        return along, 2.0 * along
    radial = axial_radial(c.points, scan.turntable)[1]
    return float(max(along, np.median(radial) * step)), float(2.0 * max(along, np.percentile(radial, 95) * step))


def laser_consistency(c: Cloud, normals: np.ndarray, units: str = "m") -> dict | None:
    """How well two lasers' clouds agree ("mesh inside mesh" when a laser plane is off).

    From each laser's points to the other laser's nearest point (both directions pooled): the
    nearest-neighbour distance, and its component along that neighbour's surface normal (the gap
    between the two surfaces, free of the spacing between stripes); median and 95th percentile, in
    mm. Warns when the median surface gap exceeds LASER_CONSISTENCY_WARN_RATIO x the point spacing
    along a stripe (the median nearest-neighbour distance within one laser's cloud). None with fewer
    than two lasers' points.
    """
    from scipy.spatial import cKDTree
    ids = [int(i) for i in np.unique(c.laser_id)]
    if len(ids) < 2:
        return None
    sel = [np.flatnonzero(c.laser_id == i) for i in ids[:2]]
    nn, gap = [], []
    for a, b in ((sel[0], sel[1]), (sel[1], sel[0])):
        d, j = cKDTree(c.points[b]).query(c.points[a], k=1)
        nn.append(d)
        gap.append(np.abs(np.einsum("ij,ij->i", c.points[a] - c.points[b[j]], normals[b[j]])))
    nn, gap = np.concatenate(nn), np.concatenate(gap)
    spacing = float(np.median([cloudmod.mean_spacing(c.points[i]) for i in sel]))
    mm = MM_PER_UNIT.get(units)
    stats = {"nn_median": float(np.median(nn)), "nn_p95": float(np.percentile(nn, 95)),
             "gap_median": float(np.median(gap)), "gap_p95": float(np.percentile(gap, 95)), "spacing": spacing}
    ratio = stats["gap_median"] / spacing if spacing > 0 else float("inf")
    out = {"lasers": ids[:2], "points": {str(i): int(len(k)) for i, k in zip(ids, sel)}, "units": units,
           **stats, **{f"{k}_mm": (v * mm if mm else None) for k, v in stats.items()},
           "gap_to_spacing": ratio, "warn_ratio": LASER_CONSISTENCY_WARN_RATIO, "warning": None}
    if ratio > LASER_CONSISTENCY_WARN_RATIO:
        out["warning"] = (f"the two lasers' surfaces lie {stats['gap_median']:.4g} {units} apart (median), "
                          f"{ratio:.1f} point spacings: a laser plane's calibration is off, so the lasers see two "
                          "offset surfaces (\"mesh inside mesh\"); recalibrate the lasers")
    return out


def self_calibrate(c: Cloud, normals: np.ndarray, scan: Scan, settings: dict, scale: float, raw: Cloud,
                   link: float | None = None):
    """Two-laser self-calibration of one pass (core.self_calibration), estimated on the cleaned
    cloud `c`: (cloud, normals, report section, filter counts or None). When the correction clearly
    reduces the median gap between the two lasers' surfaces (laser_consistency) and stays small,
    the raw cloud is re-triangulated with the corrected planes and cleaned again (the filters saw
    two offset surfaces the first time). Section None with fewer than two lasers;
    `reconstruct.self_calibration` false turns it off."""
    from . import self_calibration as sc
    if len(np.unique(c.laser_id)) < 2:
        return c, normals, None, None
    if not settings.get("self_calibration", True):
        return c, normals, {"applied": False, "reason": "off (reconstruct.self_calibration false, --no-self-calibration)"}, None
    angle = {f.index: f.angle_deg for f in scan.frames}
    angles = np.array([angle[int(i)] for i in c.frame], float)
    est = sc.estimate(c.points, normals, c.laser_id, angles, scan, scale, trusted=~c.cut)
    if est.note:
        return c, normals, {"applied": False, "reason": f"no estimate: {est.note}"}, None
    before = laser_consistency(c, normals, scan.units)
    mm = MM_PER_UNIT.get(scan.units)
    common = {"units": scan.units, "gap_median_before": before["gap_median"], "gap_median_before_mm": before["gap_median_mm"],
              "fit_pairs": est.pairs, "fit_gap_median_before": est.cost_before, "fit_gap_median_after": est.cost_after,
              "planes": [p.as_dict(scan.units) for p in est.planes],
              "limits": {"apply_ratio": sc.APPLY_RATIO, "warn_tilt_deg": sc.WARN_TILT_DEG, "warn_shift_mm": sc.WARN_SHIFT_MM,
                         "max_tilt_deg": sc.MAX_TILT_DEG, "max_shift_mm": sc.MAX_SHIFT_MM},
              **({} if mm else {"note": f"units '{scan.units}': mm limits read as 1/1000 of a unit"})}
    if not est.cost_after <= sc.APPLY_RATIO * est.cost_before:  # the fit itself does not close the gap: not re-measured
        return c, normals, {
            "applied": False, "warning": None,
            "reason": (f"not applied: the fit's median gap goes from {est.cost_before * (mm or 1):.4g} to "
                       f"{est.cost_after * (mm or 1):.4g} {'mm' if mm else scan.units}, not below {sc.APPLY_RATIO:g} x "
                       "(the planes already agree)"), **common}, None
    raw_angles = np.array([angle[int(i)] for i in raw.frame], float)
    fixed = Cloud(sc.retriangulate(raw.points, raw.laser_id, raw_angles, scan, est.lasers()), raw.viewpoints,
                  raw.confidence, raw.laser_id, raw.frame, raw.row, raw.cut)
    fixed, counts = clean_cloud(fixed, settings, scale, link)
    fixed_normals = cloud_normals(fixed, settings, scale)
    after = laser_consistency(fixed, fixed_normals, scan.units)
    apply, why, warning = sc.judge(est, before["gap_median"], after["gap_median"], scan.units)
    section = {"applied": apply, "reason": why, "warning": warning, **common, "gap_median_after": after["gap_median"],
               "gap_median_after_mm": after["gap_median_mm"]}
    return (fixed, fixed_normals, section, counts) if apply else (c, normals, section, None)


def clean_cloud(c: Cloud, settings: dict, scale: float, link: float | None = None) -> tuple[Cloud, dict]:
    """The report's k-NN density outlier removal (with `outlier_relative`, relative to each point's
    spacing along its stripe), optional statistical removal, then removal of
    small isolated clusters (components linked within `link`, default 2 x the sampling scale), but
    for those seen in at least `cluster_min_frames` frames (cloud.small_clusters)."""
    counts = {"in_volume": len(c)}
    k = int(settings.get("outlier_k", 8))
    if k > 0 and len(c) > k:
        along = None
        if settings.get("outlier_relative", False):  # relative to each point's spacing along its stripe
            spacing = cloudmod.mean_spacing(c.points)
            along = np.maximum(cloudmod.stripe_neighbours(c.points, c.frame)[1], spacing)
            along[~np.isfinite(along)] = spacing
        c = c.subset(cloudmod.density_outliers(c.points, k=k, std_ratio=float(settings.get("outlier_std", 3.0)),
                                               scale=along))
    counts["after_density_filter"] = len(c)
    ks = int(settings.get("statistical_k", 0))
    if ks > 0 and len(c) > ks:
        c = c.subset(cloudmod.statistical_outliers(c.points, k=ks, std_ratio=float(settings.get("statistical_std", 2.0))))
        counts["after_statistical_filter"] = len(c)
    frac = float(settings.get("cluster_min_fraction", 0.0))
    if frac > 0 and len(c):
        c = c.subset(cloudmod.small_clusters(c.points, radius=link or 2.0 * scale, min_fraction=frac, frames=c.frame,
                                             min_frames=int(settings.get("cluster_min_frames", 0))))
    counts["after_cluster_filter"] = len(c)
    return c, counts


def find_scans(source) -> list[Path]:
    """Scan directories under source: source itself if it holds scan.json, else its scan_NN/."""
    source = Path(source)
    if not source.exists():
        raise InputError("directory not found", source)
    if (source / SCAN_JSON).exists():
        return [source]
    scans = sorted(p for p in source.glob("scan_*") if (p / SCAN_JSON).exists())
    if not scans:
        raise InputError("no scan here: expected scan.json, or scan_NN/ folders each holding one", source)
    return scans


def reconstruct(source, preset: dict, out_dir=None, truth_path=None, progress_stream=None,
                timer: StageTimer | None = None, builder: CloudBuilder | None = None,
                until: str = "mesh", extra: dict | None = None, registration: dict | None = None) -> dict:
    """Reconstruct the scan(s) in `source`, write cloud, mesh and report into out_dir; return the report.

    `builder` lets the capture side pass a CloudBuilder it already fed in-process while rendering;
    otherwise the frames are read from disk. `until="cloud"` stops after writing the cloud (the
    2020 report's "images to point clouds only" mode; `mesh_cloud` is the other half). `extra`
    adds sections to report.json (the capture side's render statistics). Several scan_NN/ are
    registered and merged (core.multipose; `registration`: mode, strict, seed).
    """
    settings = preset["reconstruct"]
    timer = timer or StageTimer()
    scan_dirs = find_scans(source)
    if len(scan_dirs) > 1:
        from .multipose import reconstruct_poses
        return reconstruct_poses(scan_dirs, preset, out_dir, truth_path, progress_stream, timer, until, extra, registration)
    scan_dir = scan_dirs[0]
    scan = load_scan(scan_dir)
    layouts = None
    if builder is None:  # frames from disk: the whole sequence is checked before any is decoded
        layouts = check_frames(scan)
        check_truth_fits(scan)
    out_dir = Path(out_dir) if out_dir else (scan_dir.parent if scan_dir != Path(source) else scan_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()

    if builder is None:
        builder = CloudBuilder(scan, settings, timer, layouts)
        frames = scan.frames[:: int(settings.get("image_skip", 1))]
        prog = Progress(len(frames), "reconstruct frame", progress_stream, every=max(1, len(frames) // 10))
        builder.read_and_add_all(frames, prog)
    raw = builder.cloud()
    if len(raw) == 0:
        raise InputError(
            f"no laser stripe found in any of {builder.frames_done} frames (detector "
            f"'{settings.get('detector')}', threshold {settings.get('threshold')}): check that the laser "
            "hits the object, its power, and the threshold", scan_dir)

    with timer.stage("filter"):
        scale, link = sampling_distances(raw, scan, int(settings.get("image_skip", 1)))
        cloud, counts = clean_cloud(raw, settings, scale, link)
    counts = {"detected": builder.points_detected, **counts}
    extra = {"checks": builder.checks.summary(scan), **(extra or {})}
    with timer.stage("normals"):
        normals = cloud_normals(cloud, settings, scale)
    with timer.stage("lasers"):
        cloud, normals, selfcal, recleaned = self_calibrate(cloud, normals, scan, settings, scale, raw, link)
        if recleaned:
            counts = {"detected": counts["detected"], **recleaned}
        consistency = laser_consistency(cloud, normals, scan.units)
    extra = {**({"laser_consistency": consistency} if consistency else {}),
             **({"self_calibration": [{"scan": scan_dir.name, **selfcal}]} if selfcal else {}), **(extra or {})}
    if until == "cloud":
        with OutputSet(out_dir) as staged, timer.stage("write"):
            outputs = _write_clouds(cloud, normals, staged.dir)
            report = {**_report(scan, scan_dir, out_dir, preset, builder, counts, scale, None, timer,
                                time.perf_counter() - t_start, outputs), **(extra or {})}
            write_json_atomic(staged.dir / "report.json", report)
        return report
    with timer.stage("mesh"):
        skip = int(settings.get("image_skip", 1))
        along = cloudmod.mean_spacing(cloud.points)
        gap = LocalGap(scan, along, frame_step_rad(scan, skip), fill_spacing(cloud.points, along, settings))
        order = [f.index for f in scan.frames[::skip]]
        mesh = build_mesh(cloud.points, normals, settings, gap,
                          grid=(cloud.frame, cloud.row, order, int(settings.get("pixel_skip", 1)), full_turn(scan)),
                          support=stripe_support(cloud.points, cloud.frame, cloud.cut, normals, gap.along, link, settings))
    if len(mesh.faces) == 0:
        raise InputError(f"the mesher '{settings.get('mesher')}' produced no triangles from {len(cloud)} points", scan_dir)
    with OutputSet(out_dir) as staged:  # all result files move in together, or none
        with timer.stage("write"):
            outputs = {**_write_clouds(cloud, normals, staged.dir), **write_meshes(mesh, staged.dir)}
        reconstruct_s = time.perf_counter() - t_start
        truth_path = resolve_truth(truth_path, out_dir, scan)
        report = _report(scan, scan_dir, out_dir, preset, builder, counts, scale, mesh, timer, reconstruct_s, outputs)
        report = finish(mesh, truth_path, {**report, **extra}, staged.dir, timer, scans=[scan])
    return report


def _write_clouds(cloud: Cloud, normals, out_dir: Path) -> dict:
    """The merged cloud (PLY, PCD) with a laser id per point, and with several lasers one PLY per laser."""
    attrs = {"confidence": cloud.confidence, "laser_id": cloud.laser_id, "frame": cloud.frame}
    out = {"cloud": write_cloud(cloud.points, out_dir / "cloud.ply", normals, **attrs).name,
           "cloud_pcd": write_cloud(cloud.points, out_dir / "cloud.pcd", normals, **attrs).name}
    ids = np.unique(cloud.laser_id)
    for i in ids if len(ids) > 1 else ():
        keep = cloud.laser_id == i
        out[f"cloud_laser_{int(i)}"] = write_cloud(cloud.points[keep], out_dir / f"cloud_laser_{int(i)}.ply", normals[keep],
                                                   **{k: v[keep] for k, v in attrs.items()}).name
    return out


def write_meshes(mesh: TriMesh, out_dir: Path) -> dict:
    return {f"mesh_{suffix}": write_mesh(mesh, out_dir / f"mesh.{suffix}").name for suffix in ("ply", "obj", "stl")}


def finish(mesh: TriMesh, truth_path, report: dict, out_dir: Path, timer: StageTimer, scans=None) -> dict:
    """Evaluate against the truth (when there is one), write report.html and report.json. With the
    scans (their scan.json truth.pose), backward accuracy on the scannable surface too."""
    truth = dist = None
    if truth_path is not None:
        with timer.stage("evaluate"):
            truth = read_mesh(truth_path)
            seen = None
            if scans:
                from .scannable import scannable
                seen = scannable(truth, scans)
            dist = distances(truth, mesh)  # the report's histograms and heat maps show the same distances
            report["accuracy"] = evaluate(truth, mesh, scannable=seen, dist=dist)
            report["truth"] = str(truth_path)
    with timer.stage("report"):
        from .report import write_report
        write_report(report, out_dir, truth=truth, mesh=mesh, dist=dist)
    report["timings_s"] = {**timer.as_dict(), "reconstruct_total": report["timings_s"]["reconstruct_total"]}
    write_json_atomic(out_dir / "report.json", report)
    return report


def _report(scan, scan_dir, out_dir, preset, builder, counts, scale, mesh, timer, reconstruct_s, outputs) -> dict:
    """report.json before evaluation (finish() adds truth and accuracy)."""
    settings = preset["reconstruct"]
    return {
        "format": REPORT_FORMAT,
        "version": REPORT_VERSION,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "object": scan.source.get("object", scan_dir.name),
        "units": scan.units,
        "preset": {"name": preset.get("name"), "reconstruct": settings, "capture": preset.get("capture", {}),
                   "rig": preset.get("rig", {})},
        "scans": [scan_entry(scan_dir, scan, builder, out_dir)],
        "points": counts,
        "sampling_scale": scale,
        "mesh": {"vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces))} if mesh is not None else None,
        "truth": None,
        "accuracy": None,
        "timings_s": {**timer.as_dict(), "reconstruct_total": round(reconstruct_s, 4)},
        "outputs": {**outputs, "report_json": "report.json", "report_html": "report.html"},
        "machine": machine_info(),
    }


def scan_entry(scan_dir: Path, scan: Scan, builder: CloudBuilder, out_dir: Path) -> dict:
    """report.json `scans[]` entry of one scan: where, how many frames, image, render, rig."""
    return {"dir": str(scan_dir.relative_to(out_dir)) if scan_dir.is_relative_to(out_dir) else str(scan_dir),
            "frames": len(scan.frames), "frames_used": builder.frames_done,
            "image": [scan.camera.width, scan.camera.height], "render": scan.render, "rig": rig_summary(scan)}


def rig_summary(scan: Scan) -> dict:
    """The scanner as a person would describe it: camera distance, height and lens; each laser's
    angle to the camera's view; the turntable's size (scan.json holds the full matrices)."""
    cam, tt = scan.camera, scan.turntable
    centre = cam.center - tt.center
    view = cam.rotation[:, 2]
    horizontal = float(np.hypot(centre[0], centre[1]))
    lasers = []
    for laser in scan.lasers:
        # angle between the camera's optical axis and the laser sheet (the triangulation angle)
        angle = float(np.degrees(np.arcsin(min(1.0, abs(float(view @ laser.normal))))))
        lasers.append({"id": laser.id, "angle_to_view_deg": round(angle, 3), "color": list(laser.color),
                       "wavelength_nm": laser.wavelength_nm})
    return {"camera": {"image": [cam.width, cam.height], "focal_px": [round(cam.fx, 3), round(cam.fy, 3)],
                       "horizontal_fov_deg": round(float(np.degrees(2 * np.arctan(cam.width / (2 * cam.fx)))), 3),
                       "distance_from_axis": round(horizontal, 6), "height": round(float(centre[2]), 6),
                       "elevation_deg": round(float(np.degrees(np.arctan2(-view[2], np.hypot(view[0], view[1])))), 3),
                       "distortion": list(cam.distortion)},
            "lasers": lasers,
            "turntable": {"radius": tt.radius, "height": tt.height, "units": scan.units,
                          "steps_per_turn": len(scan.frames), "laser_off_frames": len(scan.laser_off)}}


def mesh_cloud(cloud_path, preset: dict, out_dir, truth_path=None) -> dict:
    """The 2020 report's "point clouds to mesh only" mode: a PLY/PCD cloud with normals to a mesh.

    Without the scan there is no stripe gap to trim by: the sampling distance is the 16th
    nearest-neighbour distance of the cloud.
    """
    settings = preset["reconstruct"]
    timer = StageTimer()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    points, normals = read_mesh_input_cloud(cloud_path, settings)
    scale = cloudmod.knn_distance(points, 16)
    with timer.stage("mesh"):
        if settings.get("mesher", "poisson") == "grid":
            raise InputError("the grid mesher needs the scan (frames and rows); use 'reconstruct' instead", cloud_path)
        mesh = build_mesh(points, normals, settings, scale)
    if len(mesh.faces) == 0:
        raise InputError(f"the mesher '{settings.get('mesher')}' produced no triangles from {len(points)} points", cloud_path)
    with OutputSet(out_dir) as staged:
        with timer.stage("write"):
            outputs = write_meshes(mesh, staged.dir)
        report = {"format": REPORT_FORMAT, "version": REPORT_VERSION, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                  "object": Path(cloud_path).stem, "preset": {"name": preset.get("name"), "reconstruct": settings},
                  "scans": [], "points": {"input": int(len(points))}, "sampling_scale": scale,
                  "mesh": {"vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces))}, "truth": None,
                  "accuracy": None, "timings_s": {"reconstruct_total": round(time.perf_counter() - t0, 4)},
                  "outputs": {**outputs, "report_json": "report.json", "report_html": "report.html"},
                  "machine": machine_info()}
        report = finish(mesh, Path(truth_path) if truth_path else None, report, staged.dir, timer)
    return report


def read_mesh_input_cloud(cloud_path, settings):
    from .mesh_io import read_cloud
    points, normals = read_cloud(cloud_path)
    if normals is None and settings.get("mesher", "poisson") in ("poisson", "ball_pivoting"):
        raise InputError(f"the '{settings.get('mesher')}' mesher needs oriented normals and this cloud has none; "
                         "write clouds with 'reconstruct --until cloud' (they carry normals)", cloud_path)
    return points, normals


def resolve_truth(truth_path, out_dir: Path, scan: Scan):
    if truth_path:
        return Path(truth_path)
    if (out_dir / "truth.ply").exists():
        return out_dir / "truth.ply"
    if scan.truth and scan.truth.get("mesh"):
        p = (scan.root / scan.truth["mesh"]).resolve()
        if p.exists():
            return p
    return None


def machine_info() -> dict:
    import os
    cpu = platform.processor()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "system": platform.platform(), "python": platform.python_version()}
