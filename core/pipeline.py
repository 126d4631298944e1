"""The reconstruction of a scan directory: frames -> raw cloud (core.cloud_builder) -> cleaned
cloud (core.cleanup) -> mesh (core.meshing) -> result files and report (core.result_dir). A
directory of several scan_NN/ poses goes to core.multipose, which registers and merges them; one
scan is reconstructed here (`reconstruct`), and a cloud file can be meshed alone (`mesh_cloud`).
"""

from __future__ import annotations

import time
from pathlib import Path

from . import cloud as cloudmod
from .cleanup import (LocalGap, cloud_normals, fill_spacing, filter_raw, frame_step_rad, full_turn, laser_consistency,
                      self_calibrate, stripe_support)
from .cloud_builder import CloudBuilder
from .errors import InputError
from .meshing import build_mesh
from .multipose import reconstruct_poses
from .progress import Progress
from .result_dir import (REPORT_FORMAT, REPORT_VERSION, base_report, finish, machine_info, resolve_truth, write_clouds,
                         write_meshes)
from .scan_format import find_scans, load_scan, write_json_atomic
from .timing import StageTimer
from .validate import OutputSet, check_frames, check_truth_fits


def reconstruct(source, preset: dict, out_dir=None, truth_path=None, progress_stream=None,
                timer: StageTimer | None = None, builder: CloudBuilder | list | None = None,
                until: str = "mesh", extra: dict | None = None, registration: dict | None = None) -> dict:
    """Reconstruct the scan(s) in `source`, write cloud, mesh and report into out_dir; return the report.

    `builder` lets the capture side pass a CloudBuilder it already fed in-process while rendering
    (for several scan_NN/: a list, one a pose); otherwise the frames are read from disk.
    `until="cloud"` stops after writing the cloud (the 2020 report's "images to point clouds only"
    mode; `mesh_cloud` is the other half). `extra` adds sections to report.json (the capture side's
    render statistics). Several scan_NN/ are registered and merged (core.multipose;
    `registration`: mode, strict, seed).
    """
    settings = preset["reconstruct"]
    timer = timer or StageTimer()
    scan_dirs = find_scans(source)
    if len(scan_dirs) > 1:
        return reconstruct_poses(scan_dirs, preset, out_dir, truth_path, progress_stream, timer, until, extra, registration,
                                 builders=builder if isinstance(builder, list) else None)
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
        cloud, counts, scale, link = filter_raw(raw, scan, settings, int(settings.get("image_skip", 1)))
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
            outputs = write_clouds(cloud, normals, staged.dir)
            report = {**base_report(scan, scan_dir, out_dir, preset, builder, counts, scale, None, timer,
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
                          support=stripe_support(cloud.points, cloud.frame, cloud.cut, normals, gap.along, link,
                                                 settings, cloud.row))
    if len(mesh.faces) == 0:
        raise InputError(f"the mesher '{settings.get('mesher')}' produced no triangles from {len(cloud)} points", scan_dir)
    with OutputSet(out_dir) as staged:  # all result files move in together, or none
        with timer.stage("write"):
            outputs = {**write_clouds(cloud, normals, staged.dir), **write_meshes(mesh, staged.dir)}
        reconstruct_s = time.perf_counter() - t_start
        truth_path = resolve_truth(truth_path, out_dir, scan)
        report = base_report(scan, scan_dir, out_dir, preset, builder, counts, scale, mesh, timer, reconstruct_s, outputs)
        report = finish(mesh, truth_path, {**report, **extra}, staged.dir, timer, scans=[scan])
    return report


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
