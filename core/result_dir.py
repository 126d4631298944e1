"""The result directory's files: the clouds and meshes, report.json (the scans, the rig, the
point counts, the timings, the machine) and, with a ground truth, the evaluation and report.html.
"""

from __future__ import annotations

import platform
import time
from pathlib import Path

import numpy as np

from .cloud_builder import Cloud
from .evaluate import distances, evaluate
from .mesh_io import TriMesh, obj_lines, read_mesh, write_cloud, write_mesh, write_obj
from .scan_format import Scan, write_json_atomic
from .timing import StageTimer

REPORT_FORMAT = "turntable-report"
REPORT_VERSION = 1


def write_clouds(cloud: Cloud, normals, out_dir: Path) -> dict:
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


def write_meshes(mesh: TriMesh, out_dir: Path, pool=None) -> dict:
    """mesh.ply, mesh.obj and mesh.stl; with `pool` (core.workers), the OBJ's vertex and face lines
    are made there, one half a worker, while this process writes the PLY and the STL."""
    suffixes = ("ply", "obj", "stl")
    if pool is None:
        return {f"mesh_{suffix}": write_mesh(mesh, out_dir / f"mesh.{suffix}").name for suffix in suffixes}
    lines = [pool.submit(obj_lines, "v", mesh.vertices), pool.submit(obj_lines, "f", mesh.faces)]
    written = {suffix: write_mesh(mesh, out_dir / f"mesh.{suffix}") for suffix in ("ply", "stl")}
    written["obj"] = write_obj(mesh, out_dir / "mesh.obj", tuple(f.result() for f in lines))
    return {f"mesh_{suffix}": written[suffix].name for suffix in suffixes}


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


def base_report(scan, scan_dir, out_dir, preset, builder, counts, scale, mesh, timer, reconstruct_s, outputs) -> dict:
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


def scan_entry(scan_dir: Path, scan: Scan, builder, out_dir: Path) -> dict:
    """report.json `scans[]` entry of one scan: where, how many frames, image, render, rig.
    `builder`: what read its frames (its `frames_done`): a CloudBuilder, or multipose's CleanedPose."""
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
