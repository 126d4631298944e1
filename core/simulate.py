"""Simulated scans without Blender: place a mesh on the turntable and render it with the
analytic ray-cast renderer into a scan directory (frames + scan.json + truth.ply).

The same scan contract as the Blender rig, so tests, benchmarks and `scan --engine raycast` feed
the reconstruction exactly as Eevee frames do.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .mesh_io import TriMesh, write_mesh
from .progress import Progress
from .raycast_render import RaycastRenderer, RaycastSettings
from .rig_geometry import build_rig, image_size, place_on_turntable
from .scan_format import FRAME_DIR, SCAN_JSON, Scan, check_output, chunk_steps, save_scan, turntable_frames
from .sensor_effects import (apply_effects, calibration_error, calibration_record, effects_from_preset,
                             perturb_calibration, write_encoded_frame)
from .validate import frame_ok, remove_stale_temporaries


def simulate_poses(mesh: TriMesh, out_dir, preset: dict, spec="1", seed: int = 0,
                   settings: RaycastSettings = RaycastSettings(), progress_stream=None, object_name: str = "object",
                   resume: bool = False, units: str = "m", pose: int | None = None,
                   steps: range | None = None, rig_size: tuple[float, float] | None = None) -> list[Scan]:
    """Plan the poses (core.poses, `spec` as `scan --poses`) and render each into scan_NN/ (`pose`:
    only that one; `steps`: a chunk, see simulate_scan). `rig_size` (radius, height): one rig for
    every pose (a calibrated scan, core.one_rig), instead of each pose's rig sized to it."""
    from .poses import check_pose_dirs, check_pose_index, plan_poses, truth_pose
    from .scannable import pose_coverage
    plan = plan_poses(mesh, spec, seed, coverage=pose_coverage(preset))
    check_pose_dirs(out_dir, len(plan))
    check_pose_index(pose, len(plan))
    scans = []
    if preset["capture"].get("texture", "none") == "checker" and settings.face_colors is None:
        from dataclasses import replace  # the texture on the object as it is, carried into every pose
        settings = replace(settings, face_colors=checker_face_colors(mesh, preset, settings.albedo))
    for p in plan if pose is None else plan[pose:pose + 1]:
        m = p.placement
        scans.append(simulate_scan(TriMesh(mesh.vertices @ m[:3, :3].T + m[:3, 3], mesh.faces), out_dir, preset,
                                   settings, p.index, progress_stream, object_name, resume, units,
                                   truth_pose=truth_pose(plan, p.index), pose_info=p.scan_info(), steps=steps,
                                   rig_size=rig_size, progress_label=f"pose {p.index + 1}/{len(plan)}  frame" if len(plan) > 1 else "frame"))
    return scans


def simulate_scan(mesh: TriMesh, out_dir, preset: dict, settings: RaycastSettings = RaycastSettings(),
                  pose_index: int = 0, progress_stream=None, object_name: str = "object", resume: bool = False,
                  units: str = "m", truth_pose: np.ndarray | None = None, pose_info: dict | None = None,
                  steps: range | None = None, progress_label: str = "frame",
                  rig_size: tuple[float, float] | None = None) -> Scan:
    """Render a full turn of `mesh` into out_dir/scan_NN/ and write out_dir/truth.ply; `units` is the
    mesh's length unit, recorded in scan.json. With resume, frames on disk with a sound header of the
    right size are kept (frames are written atomically, so a killed run leaves whole frames only).

    Multi-pose (core.poses): `mesh` is already turned for this pose; `truth_pose` (truth.ply frame ->
    this pose's frame) goes to scan.json truth.pose, `pose_info` (the nominal rotation) to
    source.pose; truth.ply is written by pose 0 only.

    A chunk (`steps`, a range of turntable steps, e.g. from `scan --frame-range A:B`) renders only
    those steps, and writes scan.json and truth.ply only where they are missing (scan.json found is
    checked as by resume): any process can render any chunk, and the frames are the same bytes as
    one process's, since each frame depends on its index only.

    `rig_size` (radius, height): the rig sized to that cylinder instead of the object's own (one rig
    for every pose of a calibrated scan: core.one_rig), recorded as render.rig_size."""
    out_dir = Path(out_dir)
    placed, radius, height = place_on_turntable(mesh)
    if rig_size is not None:
        radius, height = float(rig_size[0]), float(rig_size[1])
    w, h = image_size(preset)
    geo = build_rig(radius, height, w, h, preset["rig"])
    n = int(preset["capture"].get("frames", 400))
    todo = chunk_steps(steps, n)
    chunk = steps is not None
    scan_dir = out_dir / f"scan_{pose_index:02d}"
    (scan_dir / FRAME_DIR).mkdir(parents=True, exist_ok=True)
    lasers = list(geo.lasers or (geo.laser,))
    fx = effects_from_preset(preset)
    frames, off = turntable_frames(n, bool(preset["capture"].get("laser_off")), [la.id for la in lasers], fx.suffix)
    error = calibration_error(preset)
    camera, written_lasers, turntable = perturb_calibration(geo.camera, lasers, geo.turntable, error, units)
    if preset["capture"].get("texture", "none") == "checker" and settings.face_colors is None:
        from dataclasses import replace
        settings = replace(settings, face_colors=checker_face_colors(mesh, preset, settings.albedo))
    scan = Scan(camera=camera, lasers=written_lasers, turntable=turntable, frames=frames, laser_off=off,
                encoding=fx.encoding, units=units,
                render={"engine": "raycast", "stripe_sigma_px": settings.stripe_sigma_px, "peak": settings.peak,
                        "noise": settings.noise, "seed": settings.seed, "preset": preset.get("name"),
                        **({"supersample": settings.supersample} if settings.supersample > 1 else {}),
                        **({"ambient": settings.ambient} if settings.ambient != RaycastSettings.ambient else {}),
                        **({"texture": preset["capture"]["texture"]}
                           if preset["capture"].get("texture", "none") != "none" else {}),
                        **({"effects": fx.record()} if fx.active else {}),
                        **({"rig_size": {"radius": radius, "height": height}} if rig_size is not None else {})},
                truth={"mesh": "../truth.ply", "pose": (np.eye(4) if truth_pose is None else truth_pose).tolist(),
                       **({"calibration": calibration_record(geo.camera, lasers, geo.turntable, error)}
                          if error else {})},
                source={"object": object_name, **({"pose": pose_info} if pose_info else {})}, root=scan_dir)
    check_output(scan, resume)
    if not chunk:  # a chunk leaves other processes' temporaries alone
        remove_stale_temporaries(scan_dir / FRAME_DIR)
    if pose_index == 0 and not (chunk and (out_dir / "truth.ply").exists()):
        write_mesh(placed, out_dir / "truth.ply")
    if not (chunk and (scan_dir / SCAN_JSON).exists()):
        save_scan(scan, scan_dir)
    # the renderer sees the true rig; scan.json (scan) the calibrated one
    true_scan = replace_geometry(scan, geo.camera, lasers, geo.turntable) if error else scan
    renderer = RaycastRenderer(placed, true_scan, settings)
    prog = Progress(len(todo), progress_label, progress_stream, every=max(1, len(todo) // 10))
    for i in todo:
        for fr in [f for f in frames if f.index % n == i] + (off[i:i + 1] if off else []):
            path = scan.frame_path(fr)
            if not (resume and frame_ok(path, w, h)):
                on = fr.laser_id is not None
                lid = fr.laser_id if on else lasers[0].id
                img, _ = renderer.render(fr.angle_deg, lid, laser_on=on, frame_index=fr.index)
                if fx.image_effects:
                    img = apply_effects(img, fx, fr.index, on, RAYCAST_LASER_COLOR, lid)
                write_encoded_frame(path, img, fx, preset["capture"].get("frame_compression", "deflate"))
        prog.step()
    return scan


RAYCAST_LASER_COLOR = (1.0, 0.0, 0.0)  # the analytic renderer paints the laser into the red channel


def replace_geometry(scan: Scan, camera, lasers, turntable) -> Scan:
    """A copy of scan with another rig (the true one, for rendering a wrongly calibrated scan)."""
    from dataclasses import replace
    return replace(scan, camera=camera, lasers=list(lasers), turntable=turntable)


def checker_face_colors(mesh: TriMesh, preset: dict, albedo: float = 0.8) -> np.ndarray:
    """Per-face albedo of capture.texture 'checker', from the face centres in the mesh's own
    coordinates (so it stays on the object in every pose; the Blender rig paints the same)."""
    return checker_colors(mesh.vertices[mesh.faces].mean(axis=1), mesh.longest_axis, preset, albedo)


def checker_colors(points: np.ndarray, longest_axis: float, preset: dict, albedo: float = 0.8) -> np.ndarray:
    """The preset's checker (capture.texture_period_pct of the object's longest axis,
    texture_contrast) at these points."""
    cap = preset["capture"]
    return checker_albedo(points, longest_axis * cap.get("texture_period_pct", 10.0) / 100.0,
                          cap.get("texture_contrast", 0.5), albedo)


CHECKER_DARK_TINT = np.array([1.0, 0.55, 0.25])  # the dark squares are brown: a coloured object, not only grey


def checker_albedo(points: np.ndarray, period: float, contrast: float, albedo: float = 0.8) -> np.ndarray:
    """RGB albedo (n, 3) of a 3-D checker of squares `period` wide at these points: light squares
    grey `albedo`, dark ones brown, (1 - contrast) as bright in red (the laser's channel)."""
    cell = np.floor(np.asarray(points, float) / float(period)).astype(np.int64).sum(axis=1) % 2
    light = np.full(3, albedo)
    dark = albedo * (1.0 - contrast) * CHECKER_DARK_TINT
    return np.where(cell[:, None] == 1, light, dark).astype(np.float32)
