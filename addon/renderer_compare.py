"""Eevee against the analytic renderer on the same rig (`compare-renderers`).

Each object is scanned twice at the same turntable angles, with Blender's Eevee (addon.capture,
the Blender rig) and with the analytic ray-cast renderer (core.simulate); the two scan
directories are compared frame by frame by core.renderer_compare (stripe centres in pixels, cloud
distance in % of L, rows found by one renderer only, each cloud's distance to the truth), and the
worst rows are written as PNG crops, Eevee's frame left and the analytic one right.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..core.presets import with_overrides
from ..core.renderer_compare import compare_scans, markdown_table, side_by_side, worst_points
from ..core.scan_format import load_scan, write_json_atomic

ENGINES = ("eevee", "raycast")  # a (compared: Eevee, or Cycles with --engine cycles) and b (the reference)


def _render(spec: str, out_dir: Path, preset: dict, up: str, resume: bool, progress_stream,
            supersample: int = 1) -> dict:
    """Frames and scan.json of one engine in out_dir (frames on disk kept with resume); seconds per
    frame (Eevee's first frame, with shader compilation, apart)."""
    from .capture import load_checked_mesh
    name = "suzanne" if spec.lower() == "suzanne" else Path(spec).stem
    mesh, check = load_checked_mesh(spec, up)
    if preset["capture"]["engine"] == "raycast":
        from ..core.raycast_render import RaycastSettings
        from ..core.simulate import simulate_scan
        t0 = time.perf_counter()
        simulate_scan(mesh, out_dir, preset, RaycastSettings(supersample=supersample), progress_stream=progress_stream,
                      object_name=name, resume=resume, units=check["units"])
        n = int(preset["capture"]["frames"])
        return {"supersample": supersample, "seconds_per_frame": round((time.perf_counter() - t0) / n, 3)}
    from . import rig as rigmod
    from .capture import ScanJob, reset_scene
    scene = reset_scene()
    ob = (rigmod.mesh_object_from_file("suzanne", up=up) if spec.lower() == "suzanne"
          else rigmod.object_from_trimesh(mesh, name))
    job = ScanJob(scene, ob, out_dir, preset, resume=resume, progress_stream=progress_stream, object_name=name,
                  units=check["units"])
    job.run()
    rigmod.set_turntable_angle(0.0)
    secs = job.render_seconds
    return {"frames_rendered": job.rendered, "frames_reused": job.reused,
            "first_frame_s": round(secs[0], 3) if secs else None,
            "seconds_per_frame": round(float(np.mean(secs[1:] or secs)), 3) if secs else None}


def compare_renderers(objects: list[tuple[str, str]], out_dir, preset: dict, resume: bool = False,
                      progress_stream=None, crops: int = 8, table: str = "renderers",
                      supersample: int = 3, engine: str = "eevee") -> list[dict]:
    """objects: (mesh spec, up axis). For each, out_dir/<name>/eevee/ and raycast/ (scan
    directories), out_dir/<name>/worst/*.png; the table in out_dir/<table>.json and .md.
    `supersample`: the analytic renderer's rays per pixel along each axis (1: one ray through the
    pixel centre, as `scan --engine raycast`; Eevee's pixels integrate over their area). `engine`:
    the Blender engine compared, eevee or cycles (its frames in out_dir/<name>/<engine>/)."""
    import imageio.v3 as iio

    from ..core.images import read_raw
    out_dir = Path(out_dir)
    rows = []
    for spec, up in objects:
        name = "suzanne" if spec.lower() == "suzanne" else Path(spec).stem
        dirs, timing = {}, {}
        engines = (engine, ENGINES[1])
        for e in engines:
            dirs[e] = out_dir / name / e
            if progress_stream is not None:
                print(f"{name}: {e}", file=progress_stream, flush=True)
            timing[e] = _render(spec, dirs[e], with_overrides(preset, **{"capture.engine": e}), up,
                                resume, progress_stream, supersample)
        a_dir, b_dir = dirs[engine] / "scan_00", dirs["raycast"] / "scan_00"
        result = compare_scans(a_dir, b_dir, preset["reconstruct"])
        a, _ = result.pop("stripes")
        worst = worst_points(a, result, crops)
        scan_a, scan_b = load_scan(a_dir), load_scan(b_dir)
        (out_dir / name / "worst").mkdir(parents=True, exist_ok=True)
        for k, w in enumerate(worst):
            fa, fb = (next(f for f in s.frames if f.index == w["frame"]) for s in (scan_a, scan_b))
            img_a, img_b = (read_raw(s.frame_path(f)).linear() for s, f in ((scan_a, fa), (scan_b, fb)))
            w["png"] = f"worst/{k:02d}_frame{w['frame']:04d}_row{w['row']:04d}.png"
            iio.imwrite(out_dir / name / w["png"], side_by_side(img_a, img_b, w["row"], w["u"]))
        result.pop("_arrays")
        rows.append({"object": name, "up": up, "renderers": {"a": engine, "b": "raycast"}, "timing": timing,
                     **result, "worst": worst})
        if progress_stream is not None:
            d = result["summary"]["dist_a_to_b_pct_L"]
            print(f"{name}: {engine} to analytic cloud, median {d['median']} % of L, 99th percentile {d['p99']} %, "
                  f"max {d['max']} %", file=progress_stream, flush=True)
    import bpy
    cap = preset["capture"]
    write_json_atomic(out_dir / f"{table}.json", {
        "preset": preset.get("name"), "frames": cap.get("frames"), "resolution_percent": cap.get("resolution_percent"),
        "samples": cap.get("samples"), "engine": engine, "raycast_supersample": supersample, "blender": bpy.app.version_string, "rows": rows})
    (out_dir / f"{table}.md").write_text(markdown_table(rows, (engine, ENGINES[1])))
    return rows
