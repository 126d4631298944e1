"""The benchmark (`bench` command, `make bench`): a fixed workload, timed stage by stage.

Workload: one object scanned by the analytic renderer in several poses (3 x 400 frames at
1152x648 by default), written once as uncompressed 16-bit TIFF under out/bench/workload and
reused while its description (workload.json) is unchanged. Each preset reconstructs it in a
fresh process (so peak memory is that preset's own), from the frames on disk, and its
report.json gives the per-stage times. Also timed: the in-process cost of a frame (what the
capture side pays per rendered frame: detection and triangulation of a frame already in memory),
and `evaluate` on a 200k-vertex mesh against a 100k-face ground truth.

Benchmarks measure; they never fail on a time. CI runs a tiny workload to prove this works.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .mesh_io import TriMesh
from .scan_format import write_json_atomic

BENCH_FORMAT, BENCH_VERSION = "turntable-bench", 1
STAGES = ("decode", "detect", "triangulate", "filter", "normals", "register", "mesh", "evaluate")


def workload_spec(frames: int = 400, poses: int = 3, resolution_percent: int = 60, capture_preset: str = "default",
                  object_name: str = "suzanne", seed: int = 0) -> dict:
    return {"object": object_name, "poses": int(poses), "frames": int(frames), "capture_preset": capture_preset,
            "resolution_percent": int(resolution_percent), "seed": int(seed), "frame_format": "TIFF 16-bit, uncompressed",
            "renderer": "raycast (core.raycast_render), noise 2/255"}


def make_workload(mesh: TriMesh, out_dir, spec: dict, progress_stream=None) -> tuple[Path, dict]:
    """Render the workload into out_dir/workload unless the one there has the same description."""
    from .presets import load_preset, with_overrides
    from .raycast_render import RaycastSettings
    from .rig_geometry import image_size
    from .simulate import simulate_poses
    wdir = Path(out_dir) / "workload"
    marker = wdir / "workload.json"
    capture = with_overrides(load_preset(spec["capture_preset"]), **{
        "capture.frames": spec["frames"], "capture.resolution_percent": spec["resolution_percent"],
        "capture.engine": "raycast", "capture.frame_compression": "none"})
    w, h = image_size(capture)
    info = {**spec, "image": [w, h]}
    if marker.exists() and json.loads(marker.read_text()).get("spec") == info:
        return wdir, {**info, "generated_s": json.loads(marker.read_text()).get("generated_s"), "reused": True}
    if wdir.exists():
        import shutil
        shutil.rmtree(wdir)
    t0 = time.perf_counter()
    simulate_poses(mesh, wdir, capture, spec=str(spec["poses"]), seed=spec["seed"],
                   settings=RaycastSettings(noise=2 / 255, seed=spec["seed"]), progress_stream=progress_stream,
                   object_name=spec["object"])
    generated = round(time.perf_counter() - t0, 1)
    write_json_atomic(marker, {"spec": info, "generated_s": generated})
    return wdir, {**info, "generated_s": generated, "reused": False}


def warm_page_cache(workload: Path) -> None:
    """Read every frame once before timing, so each preset starts with the frames in the page
    cache (otherwise the first preset pays for the disk and the second does not)."""
    for path in sorted(Path(workload).glob("scan_*/frames/*.tif")):
        with open(path, "rb") as fh:
            while fh.read(1 << 24):
                pass


def run_preset(workload: Path, preset: str, out_dir: Path) -> dict:
    """Reconstruct the workload with a preset in a fresh process; its report and peak memory."""
    out_dir = Path(out_dir)
    res = out_dir / "child.json"
    cmd = [sys.executable, "-m", "turntable_scanner.core.bench", str(workload), preset, str(out_dir), str(res)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"bench: reconstructing with '{preset}' failed:\n{proc.stderr[-3000:]}")
    return json.loads(res.read_text())


def _child(workload: str, preset: str, out_dir: str, result: str) -> None:
    from .pipeline import reconstruct
    from .presets import load_preset
    # the libraries the presets call are loaded before the clock starts, as in a batch of scans
    # (which loads them once): importing open3d and pyvista takes 1-2 s here, for either preset
    import open3d  # noqa: F401
    import pyvista  # noqa: F401
    import scipy.sparse.csgraph  # noqa: F401
    import scipy.spatial  # noqa: F401
    t0 = time.perf_counter()
    report = reconstruct(workload, load_preset(preset), out_dir=out_dir, truth_path=Path(workload) / "truth.ply")
    wall = time.perf_counter() - t0
    write_json_atomic(Path(result), {"report": report, "wall_s": round(wall, 3), "peak_memory_mb": round(peak_mb(), 1)})


def peak_mb() -> float:
    """This process's peak resident memory. /proc's VmHWM belongs to the process's own address
    space (ru_maxrss also counts the parent's memory at fork, which Linux keeps across exec)."""
    try:
        for line in open("/proc/self/status"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / (1024.0 if sys.platform != "darwin" else 1024.0 ** 2)


def in_process_frame_cost(workload: Path, preset: dict, frames: int = 60) -> dict:
    """Seconds per frame of CloudBuilder.add_frame on frames already in memory as linear float RGB
    (what a renderer hands over): detection, triangulation and bookkeeping, no decoding."""
    from .cloud_builder import CloudBuilder
    from .scan_format import find_scans
    from .scan_format import load_scan
    scan = load_scan(find_scans(workload)[0])
    builder = CloudBuilder(scan, preset["reconstruct"])
    picked = scan.frames[:: max(1, len(scan.frames) // frames)][:frames]
    times = []
    for f in picked:
        rgb = builder.load(f).linear()
        t0 = time.perf_counter()
        builder.add_frame(f, rgb)
        times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    builder.cloud()  # the batched triangulation of these frames' stripe points
    batch = time.perf_counter() - t0
    t = np.array(times) * 1e3
    return {"frames": len(t), "mean_ms": round(float(t.mean() + 1e3 * batch / len(t)), 2),
            "detect_p95_ms": round(float(np.percentile(t, 95)), 2), "detect_max_ms": round(float(t.max()), 2),
            "triangulate_per_frame_ms": round(1e3 * batch / len(t), 3)}


def evaluate_timing(vertices: int = 200_000, faces: int = 100_000, repeats: int = 3) -> dict:
    """`evaluate` of a mesh of about `vertices` vertices (a bumpy sphere) against a ground truth of
    about `faces` faces (a sphere); the best of `repeats` runs."""
    import open3d as o3d
    from .evaluate import evaluate

    def sphere(resolution):  # Open3D's UV sphere: about 4 r^2 faces and 2 r^2 vertices
        return TriMesh.from_open3d(o3d.geometry.TriangleMesh.create_sphere(radius=0.1, resolution=resolution))

    truth = sphere(max(4, int(round(np.sqrt(faces / 4.0)))))
    rec = sphere(max(4, int(round(np.sqrt(vertices / 2.0)))))
    d = np.linalg.norm(rec.vertices, axis=1, keepdims=True)
    bump = 1 + 0.002 * np.sin(40 * rec.vertices[:, :1] / 0.1) * np.cos(30 * rec.vertices[:, 1:2] / 0.1)
    rec = TriMesh(rec.vertices / np.maximum(d, 1e-12) * 0.1 * bump, rec.faces)
    best, acc = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        acc = evaluate(truth, rec)
        best = min(best, time.perf_counter() - t0)
    return {"truth_faces": int(len(truth.faces)), "mesh_vertices": int(len(rec.vertices)), "seconds": round(best, 3),
            "forward_pct": round(acc["forward_pct"], 2)}


def summarise(name: str, child: dict) -> dict:
    rep = child["report"]
    t = rep["timings_s"]
    frames = sum(s.get("frames_used", 0) for s in rep["scans"])
    total = t["reconstruct_total"]
    acc = rep.get("accuracy") or {}
    return {"preset": name, "reconstruct_s": total, "frames": frames,
            "frames_per_s": round(frames / total, 1) if total else None,
            "stages_s": {s: t.get(s, 0.0) for s in STAGES}, "all_stages_s": t,
            "peak_memory_mb": child["peak_memory_mb"], "process_wall_s": child["wall_s"],
            "forward_pct": acc.get("forward_pct"), "backward_pct": acc.get("backward_pct"),
            "max_forward_pct_L": (acc.get("forward") or {}).get("max_pct_L")}


def run_bench(mesh: TriMesh, out_dir, spec: dict, presets=("default", "report-2020"), eval_size=(200_000, 100_000),
              progress_stream=None, eevee: dict | None = None, rounds: int = 1) -> dict:
    """The whole benchmark; writes out_dir/bench.json and returns it. The presets are timed in turn,
    `rounds` times: each preset's entry is its median round (`rounds_s`: every round's time), and the
    ratio report-2020 / default the median of the rounds' ratios (`ratio_rounds`). On a shared VM
    the same reconstruction takes 9-13 s from one minute to the next; a preset and the one timed
    beside it see much the same machine, so the ratio of a round varies less than either time."""
    from .result_dir import machine_info
    from .presets import load_preset
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    say = (lambda m: print(m, file=progress_stream, flush=True)) if progress_stream else (lambda m: None)
    workload, winfo = make_workload(mesh, out_dir, spec, progress_stream)
    say(f"bench: workload {winfo['poses']} poses x {winfo['frames']} frames at {winfo['image'][0]}x{winfo['image'][1]}"
        f" ({'reused' if winfo['reused'] else 'rendered'})")
    warm_page_cache(workload)
    timed = {name: [] for name in presets}
    for r in range(max(1, int(rounds))):
        for name in presets:
            say(f"bench: reconstructing with {name}{f' (round {r + 1} of {rounds})' if rounds > 1 else ''} ...")
            timed[name].append(summarise(name, run_preset(workload, name, out_dir / name)))
            say(f"bench: {name}: {timed[name][-1]['reconstruct_s']:.2f} s")
    results = []
    for name, runs in timed.items():
        middle = sorted(runs, key=lambda x: x["reconstruct_s"])[(len(runs) - 1) // 2]
        results.append({**middle, "rounds_s": [x["reconstruct_s"] for x in runs]})
    say("bench: in-process frame cost ...")
    frame_cost = in_process_frame_cost(workload, load_preset(presets[0]))
    say("bench: evaluate timing ...")
    ev = evaluate_timing(*eval_size)
    by = {r["preset"]: r for r in results}
    ratio, ratios = None, None
    if "default" in by and "report-2020" in by and all(by["default"]["rounds_s"]):
        ratios = [round(a / b, 3) for a, b in zip(by["report-2020"]["rounds_s"], by["default"]["rounds_s"])]
        ratio = round(float(np.median(ratios)), 2)
    bench_wait = user_wait(by.get("default"), eevee, winfo)
    bench = {"format": BENCH_FORMAT, "version": BENCH_VERSION, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
             "machine": {**machine_info(), "threads_used": os.cpu_count()}, "workload": winfo, "presets": results,
             "ratio_report2020_over_default": ratio, "ratio_rounds": ratios, "in_process_frame": frame_cost, "evaluate": ev,
             "eevee": eevee, "user_wait": bench_wait, "report_2020_published": REPORT_2020_PUBLISHED,
             # the render wait of a scan with the dense and the default presets (bench --eevee), and their ratio
             "wait": (eevee or {}).get("wait"), "wait_ratio": ((eevee or {}).get("wait") or {}).get("wait_ratio")}
    write_json_atomic(out_dir / "bench.json", bench)
    (out_dir / "bench.md").write_text(markdown(bench))
    return bench


# The 2020 report's own times (DESIGN.md section 2): point cloud generation start to mesh on disk,
# ONE pose a scan, on a 4-core i7-2600K; Suzanne ("monkey") took 101 s, the others 29.1-89.7 s.
REPORT_2020_PUBLISHED = {"cpu": "Intel i7-2600K", "cores": 4, "seconds_per_pose": {"min": 29.1, "max": 101.0, "suzanne": 101.0}}


def user_wait(default: dict | None, eevee: dict | None, workload: dict) -> dict | None:
    """What a user waits for, scanning the workload's object in Blender with the default preset:
    the render (the default preset's Eevee wait measured by `bench --eevee`: its frames times
    their seconds a frame, plus the shader compilation paid once per process), the reconstruction
    and the evaluation (this run's default preset). None without Eevee's wait or the default."""
    wait = (eevee or {}).get("wait", {}).get("after")
    if default is None or not wait:
        return None
    frames, compile_s, render = wait["frames"], wait["shader_compile_s"], wait["render_s"]
    evaluate_s = default["stages_s"].get("evaluate", 0.0)
    total = render + default["reconstruct_s"] + evaluate_s
    return {"frames": frames, "eevee_seconds_per_frame": wait["seconds_per_frame"], "eevee_image": wait["image"],
            "shader_compile_s": compile_s, "render_s": render,
            "reconstruct_s": default["reconstruct_s"], "evaluate_s": evaluate_s, "total_s": round(total, 1),
            "render_share_pct": round(100.0 * render / total, 2) if total else None}


def markdown(bench: dict) -> str:
    w, m = bench["workload"], bench["machine"]
    lines = [f"Machine: {m['cpu']}, {m['cores']} cores. Workload: {w['object']}, {w['poses']} poses x {w['frames']} "
             f"frames at {w['image'][0]}x{w['image'][1]} ({w['frame_format']}).", "",
             "| preset | total s | frames/s | " + " | ".join(STAGES) + " | peak MB | forward % | backward % |",
             "|---|---|---|" + "---|" * len(STAGES) + "---|---|---|"]
    for r in bench["presets"]:
        lines.append(f"| {r['preset']} | {r['reconstruct_s']:.2f} | {r['frames_per_s']} | "
                     + " | ".join(f"{r['stages_s'][s]:.2f}" for s in STAGES)
                     + f" | {r['peak_memory_mb']:.0f} | {_num(r['forward_pct'])} | {_num(r['backward_pct'])} |")
    f, e = bench["in_process_frame"], bench["evaluate"]
    rounds = bench.get("ratio_rounds") or []
    lines += ["", f"report-2020 / default: {bench['ratio_report2020_over_default']}x"
              + (f" (median of {len(rounds)} rounds: {', '.join(f'{x:.2f}' for x in rounds)})" if len(rounds) > 1 else ""),
              f"In-process cost per frame (detect + triangulate, frame in memory): mean {f['mean_ms']} ms, "
              f"detection p95 {f['detect_p95_ms']} ms, over {f['frames']} frames",
              f"evaluate: {e['mesh_vertices']} vertices vs {e['truth_faces']} faces in {e['seconds']} s"]
    u = bench.get("user_wait")
    if u:
        pub = bench["report_2020_published"]
        lines += ["", f"What a user waits for, a default {w['poses']}-pose scan of {w['object']} ({u['frames']} frames):",
                  "", "| stage | seconds |", "|---|---|",
                  f"| render: {u['frames']} x {u['eevee_seconds_per_frame']:.2f} s (Eevee, default preset)"
                  f" + shader compilation {_num(u['shader_compile_s'], 1)} s once | {u['render_s']:.0f} |",
                  f"| reconstruction (default preset) | {u['reconstruct_s']:.1f} |", f"| evaluation | {u['evaluate_s']:.2f} |",
                  f"| total | {u['total_s']:.0f} ({u['render_share_pct']:.1f} % render) |", "",
                  f"The 2020 report's published times: {pub['seconds_per_pose']['min']}-{pub['seconds_per_pose']['max']} s "
                  f"for ONE pose (Suzanne {pub['seconds_per_pose']['suzanne']} s) on a {pub['cores']}-core {pub['cpu']}, "
                  f"reconstruction only; here {bench['presets'][0]['reconstruct_s']:.1f} s for {w['poses']} poses on "
                  f"{m['cores']} cores ({bench['presets'][0]['reconstruct_s'] / max(1, w['poses']):.1f} s a pose)."]
    if bench.get("eevee"):
        lines += ["", eevee_markdown(bench["eevee"])]
    return "\n".join(lines) + "\n"


def eevee_markdown(eevee: dict) -> str:
    """The Eevee part of bench.md (what `bench --eevee` and `bench --eevee-only` measured)."""
    lines = []
    wait = eevee.get("wait")
    if wait:
        lines += ["", f"The render a user waits for, a scan of {wait['after']['object']} in one Blender process "
                  f"(on {wait['after']['device']}):", "",
                  "| preset | poses x frames | image | samples | s/frame (each pose) | shader compilation s | render s |",
                  "|---|---|---|---|---|---|---|"]
        for k in ("before", "after"):
            x = wait[k]
            lines.append(f"| {x['preset']} | {x['poses']} x {x['frames_per_pose']} | {x['image'][0]}x{x['image'][1]} | "
                         f"{x['samples']} | {' / '.join(f'{s:.2f}' for s in x['seconds_per_frame_by_pose'])} | "
                         f"{x['shader_compile_s']:.1f} | {x['render_s']:.0f} |")
        lines += ["", f"wait_ratio ({wait['before']['preset']} / {wait['after']['preset']}): {wait['wait_ratio']}"]
    if eevee.get("variants"):
        lines += ["", "Eevee seconds per frame at {}x{} (first frame excluded):".format(*eevee["image"]), "",
                  "| settings | s/frame | CPU s/frame | stripe vs reference (px RMS) | rows with a stripe in only one (%) | changes |",
                  "|---|---|---|---|---|---|"]
        for v in eevee["variants"]:
            if "error" in v:
                lines.append(f"| {v['name']} | - | - | - | - | not run: {v['error']} |")
                continue
            lines.append(f"| {v['name']} | {v['seconds_per_frame']:.2f} | {_num(v.get('cpu_seconds_per_frame'))} | "
                         f"{_num(v.get('stripe_rms_px'), 3)} | "
                         f"{_num(v.get('rows_differing_pct'), 1)} | {v['description']} |")
        res = eevee.get("resolutions")
        if res:
            lines += ["", f"Eevee seconds per frame by resolution (rig settings, {res['samples']} samples; the process's "
                      f"first frame, with shader compilation: {res['first_frame_s']:.1f} s):", "",
                      "| resolution % | image | s/frame |", "|---|---|---|"]
            lines += [f"| {r['resolution_pct']} | {r['image'][0]}x{r['image'][1]} | {r['seconds_per_frame']:.2f} |"
                      for r in res["resolutions"]]
        fmts = eevee.get("frame_formats")
        if fmts:
            lines += ["", "Frame formats (Eevee render + write, disk, read back by this project's reader from the page "
                      "cache, stripe vs the uncompressed 16-bit frame):", "",
                      "| format | render+write s | MB a frame | read ms | detect ms | stripe RMS px | note |",
                      "|---|---|---|---|---|---|---|"]
            for f in fmts["formats"]:
                lines.append(f"| {f['name']} | {f['render_and_write_s']:.2f} | {f['bytes_per_frame'] / 1e6:.2f} | "
                             f"{_num(f.get('read_ms'), 1)} | {_num(f.get('detect_ms'), 1)} | {_num(f.get('stripe_rms_px'), 4)} | "
                             f"{f.get('error', f['description'])} |")
    return "\n".join(lines).strip("\n")


def _num(x, digits=2):
    return "-" if x is None else f"{x:.{digits}f}"


if __name__ == "__main__":
    _child(*sys.argv[1:5])
