"""The one command-line parser, reachable two ways:

- `turntable-scanner ...` (console command in the project's .venv, Blender as a Python module);
- `blender --background --command turntable_scanner ...` (registered on enable).

Exit codes: 0 success; 1 internal error (one-line summary, traceback with --debug); 2 usage or
input error (names the file and field); 3 finished, but a result is flagged (the mesh fails the
2020 report's accuracy rule against the given ground truth, or frames were saturated, had no laser,
or the object overflowed the turntable), or a batch had an object that failed or was flagged.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import traceback
from pathlib import Path

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT, EXIT_FLAGGED = 0, 1, 2, 3
UP_CHOICES = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")


def _choices(section: str, key: str) -> tuple:
    """The values a preset allows for section.key (core.presets.SCHEMA): the flag that overrides it
    offers the same."""
    from ..core.presets import SCHEMA
    return SCHEMA[section][key][1]


def build_parser() -> argparse.ArgumentParser:
    from ..core.validate import MAX_FACES
    p = argparse.ArgumentParser(prog="turntable-scanner",
                                description="Simulated laser-stripe turntable 3D scanner and reconstruction.")
    p.add_argument("--debug", action="store_true",
                   help="print tracebacks of internal errors, and Blender's own start-up messages (the EGL lines "
                        "it prints while it makes its OpenGL context, otherwise kept in the debug log)")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("scan", help="render a turntable scan of a mesh (or a batch), reconstruct it and report accuracy")
    s.add_argument("mesh", metavar="MESH", nargs="+",
                   help="PLY/OBJ/STL/glTF file, or 'suzanne' for Blender's monkey; several files or a folder of "
                        "meshes make a batch: one result folder per object in --out and a summary")
    s.add_argument("--out", required=True, type=Path, help="result directory (created)")
    s.add_argument("--units", default="auto", choices=("auto", "m", "cm", "mm", "in"),
                   help="the mesh's length unit (default auto: from its size, 1 mm to 3 m is metres, larger is "
                        "millimetres, with a warning)")
    s.add_argument("--max-faces", type=int, default=MAX_FACES,
                   help=f"refuse meshes with more faces (default {MAX_FACES:,}; 0 = no limit)")
    s.add_argument("--up", default="+Z", choices=UP_CHOICES,
                   help="the mesh's axis that points up (PLY/OBJ/STL carry none; many scans are +Y up)")
    s.add_argument("--preset", default="default", help="preset name in presets/ or a .json path (default: default)")
    s.add_argument("--frames", type=int, help="frames per turn (overrides the preset)")
    s.add_argument("--resolution", type=int, metavar="PCT", help="resolution percentage of the preset's image size")
    s.add_argument("--engine", choices=_choices("capture", "engine"),
                   help="render engine (overrides the preset); raycast is the analytic renderer, no Blender needed")
    s.add_argument("--samples", type=int, help="render samples per pixel (overrides the preset)")
    s.add_argument("--laser-off", action="store_true", default=None,
                   help="also render a laser-off frame at every step (subtracted before detection)")
    s.add_argument("--resume", action="store_true", help="continue a scan in --out from the frames on disk")
    s.add_argument("--no-reconstruct", action="store_true", help="only render the frames and scan.json")
    s.add_argument("--poses", default=None, metavar="SPEC",
                   help="poses (turntable passes): 1, 2 (then upside down), 3 (then on its side), auto (each next "
                        "pose shows most of what the earlier missed, at most 3), or the rotations of the later "
                        "poses, e.g. x180,y90z30 (axis-angle terms applied left to right); default: the preset's "
                        "capture.poses")
    s.add_argument("--pose-seed", type=int, default=0, help="seed of the poses' random in-plane turns (default 0)")
    _registration_flags(s)
    _self_calibration_flag(s)
    s.add_argument("--calibration", type=Path, metavar="CAL/calibration.json",
                   help="reconstruct with this calibration (`calibrate`): scan.json records the calibrated rig, "
                        "truth.calibration the rendered one")
    from .calibrate_cli import add_scan_calibrate_flags
    add_scan_calibrate_flags(s)
    s.add_argument("--heatmap", action="store_true",
                   help="also render heatmap.png (Blender, Eevee) of the result beside its ground truth, "
                        "with the colour scale, and put it in report.html")
    _spread_flags(s)

    r = sub.add_parser("reconstruct", help="reconstruct from the frames already in a scan or result directory")
    r.add_argument("dir", metavar="DIR", type=Path, nargs="+",
                   help="a scan directory (scan.json) or a result directory (scan_NN/); several, or a folder of result "
                        "directories (a scan batch's --out), make a batch: each reconstructed, and a summary")
    r.add_argument("--out", type=Path, help="where to write cloud, mesh and report (default: DIR); for a batch, one "
                                            "folder per object and the summary (default: each in place, the summary "
                                            "in the batch folder)")
    r.add_argument("--preset", default="default", help="preset whose reconstruct settings to use")
    r.add_argument("--truth", type=Path, help="ground-truth mesh (default: DIR/truth.ply when present)")
    r.add_argument("--until", choices=("cloud", "mesh"), default="mesh",
                   help="stop after the point cloud (frames to clouds only), or go on to the mesh (default)")
    _registration_flags(r)
    _self_calibration_flag(r)
    _reconstruct_flags(r)
    g = _cluster_flags(r)
    g.add_argument("--pose", type=int, metavar="K",
                   help="a per-pose task: only pose K's cleaned cloud, into DIR/scan_NN/pose_cloud.npz (a "
                        "reconstruction of DIR reuses it while its frames and settings are the same)")

    m = sub.add_parser("mesh", help="mesh a point cloud (PLY/PCD with normals) and evaluate it")
    m.add_argument("cloud", metavar="CLOUD", type=Path, help="cloud.ply or cloud.pcd (as written by reconstruct)")
    m.add_argument("--out", required=True, type=Path, help="where to write the mesh and report")
    m.add_argument("--preset", default="default", help="preset whose mesher settings to use")
    m.add_argument("--truth", type=Path, help="ground-truth mesh to evaluate against")
    _reconstruct_flags(m)

    c = sub.add_parser("compare", help="scan meshes once (analytic renderer) and reconstruct with several presets")
    c.add_argument("meshes", metavar="MESH", nargs="+",
                   help="mesh files or 'suzanne'; FILE@+Y names the file's up axis (default +Z)")
    c.add_argument("--out", required=True, type=Path, help="result directory: one folder per object, compare.md/.csv/.json")
    c.add_argument("--presets", nargs="+", default=["default", "report-2020"], help="presets to compare")
    c.add_argument("--meshers", nargs="+", choices=_choices("reconstruct", "mesher"),
                   help="reconstruct each preset once per mesher (to choose a mesher by measurement)")
    c.add_argument("--capture", default="default", help="preset whose capture settings make the frames")
    c.add_argument("--table", default="compare", help="name of the table files in --out (default: compare)")
    c.add_argument("--frames", type=int, help="frames per turn (overrides the capture preset)")
    c.add_argument("--resolution", type=int, metavar="PCT", help="resolution percentage (overrides the capture preset)")

    cr = sub.add_parser("compare-renderers",
                        help="render the same rig at the same angles with Eevee and the analytic renderer and "
                             "compare them: stripe centres (px), cloud distance (%% of L), rows seen by one only")
    cr.add_argument("meshes", metavar="MESH", nargs="+",
                    help="mesh files or 'suzanne'; FILE@+Y names the file's up axis (default: --up)")
    cr.add_argument("--out", required=True, type=Path,
                    help="result directory: <object>/eevee/, <object>/raycast/, <object>/worst/*.png, "
                         "renderers.json and renderers.md")
    cr.add_argument("--up", default="+Z", choices=UP_CHOICES, help="the meshes' up axis (default +Z)")
    cr.add_argument("--preset", default="default", help="preset of the capture and the detector (default: default)")
    cr.add_argument("--frames", type=int, default=24, help="frames per turn (default 24)")
    cr.add_argument("--resolution", type=int, default=50, metavar="PCT",
                    help="percentage of the preset's image size (default 50)")
    cr.add_argument("--engine", choices=("eevee", "cycles"), default="eevee",
                    help="the Blender engine compared with the analytic renderer (default eevee)")
    cr.add_argument("--samples", type=int, help="Eevee or Cycles samples per pixel (default: the preset's)")
    cr.add_argument("--supersample", type=int, default=3, metavar="N",
                    help="the analytic renderer's rays per pixel along each axis, averaged as a camera pixel "
                         "integrates light (default 3; 1: one ray through the pixel centre, as scan --engine raycast)")
    cr.add_argument("--crops", type=int, default=8, help="PNG crops of the worst rows per object (default 8)")
    cr.add_argument("--resume", action="store_true", help="keep the frames already in --out (same rig only)")

    e = sub.add_parser("evaluate", help="accuracy of a mesh against a ground-truth mesh")
    e.add_argument("--truth", required=True, type=Path, help="ground-truth mesh")
    e.add_argument("--mesh", required=True, type=Path, help="reconstructed mesh")
    e.add_argument("--json", type=Path, help="also write the numbers to this JSON file")

    b = sub.add_parser("bench", help="time the pipeline on a fixed workload (writes OUT/bench.json and bench.md)")
    b.add_argument("--out", type=Path, default=Path("out/bench"), help="bench directory (default: out/bench)")
    b.add_argument("--object", default="suzanne", help="mesh file or 'suzanne' (default)")
    b.add_argument("--poses", type=int, default=3, help="poses in the workload (default 3)")
    b.add_argument("--frames", type=int, default=400, help="frames per pose (default 400)")
    b.add_argument("--resolution", type=int, default=60, metavar="PCT",
                   help="percentage of the capture preset's 1920x1080 (default 60: 1152x648)")
    b.add_argument("--presets", nargs="+", default=["default", "report-2020"], help="presets to time")
    b.add_argument("--eval-size", type=int, nargs=2, default=[200_000, 100_000], metavar=("VERTICES", "FACES"),
                   help="evaluate timing: mesh vertices and ground-truth faces (default 200000 100000)")
    b.add_argument("--rounds", type=int, default=None,
                   help="time the presets in turn this many times; the medians are reported (default 3, --tiny 1)")
    b.add_argument("--eevee", action="store_true",
                   help="also time Eevee: per frame setting by setting, and the render wait of the dense and default "
                        "presets (minutes)")
    b.add_argument("--eevee-only", action="store_true",
                   help="time Eevee alone (as --eevee) into OUT/eevee.json, without the reconstruction workload; "
                        "a later bench reuses it")
    b.add_argument("--tiny", action="store_true",
                   help="a tiny workload (2 poses x 24 frames at 10 %%, evaluate 20k/10k) to check the bench works")

    im = sub.add_parser("import-scan", help="reconstruct a capture of a real FabScanPi or Horus/Ciclop scanner")
    im.add_argument("src", metavar="CAPTURE", type=Path, nargs="+",
                    help="capture folder: frames and the scanner's config/calibration; several captures of one object "
                         "(it was moved between them, or each laser scanned in its own pass) are registered with no "
                         "prior (--registration global), merged and meshed: scan_00/, scan_01/, ... and "
                         "cloud_pose_NN.ply in the first capture's frame")
    im.add_argument("--from", dest="scanner", required=True, choices=("fabscan", "horus"), help="the scanner that made it")
    im.add_argument("--out", required=True, type=Path, help="result directory: scan_00/scan.json, cloud, mesh, report")
    im.add_argument("--config", type=Path, help="the config/calibration JSON, when it is not in SRC")
    im.add_argument("--preset", default="default", help="preset whose reconstruct settings to use")
    im.add_argument("--truth", type=Path, help="ground-truth mesh to evaluate against (in metres, turntable frame)")
    im.add_argument("--no-reconstruct", action="store_true", help="only write scan_NN/scan.json")
    im.add_argument("--batch", action="store_true",
                    help="each CAPTURE is one object (a batch): --out/NAME per capture (NAME: its folder's name), "
                         "and a summary, as scan FOLDER")
    _registration_flags(im, default="global")
    _self_calibration_flag(im)
    _reconstruct_flags(im)
    _cluster_flags(im)

    ex = sub.add_parser("export-scan", help="write a scan directory as a FabScanPi or Horus capture (frames + config)")
    ex.add_argument("scan_dir", metavar="SCAN_DIR", type=Path, help="a scan directory (scan.json) or a result holding scan_00/")
    ex.add_argument("--to", required=True, choices=("fabscan", "horus"), help="the format to write")
    ex.add_argument("--out", required=True, type=Path, help="capture folder to write")

    sub.add_parser("presets", help="list the presets")
    from .calibrate_cli import add_calibrate_parser
    add_calibrate_parser(sub)
    return p


def _frame_range(text: str) -> range:
    a, sep, b = text.partition(":")
    if not (sep and a.strip().isdigit() and b.strip().isdigit()):
        raise argparse.ArgumentTypeError(f"'{text}': expected A:B, turntable steps A to B-1 (e.g. 0:50)")
    return range(int(a), int(b))


def _cluster_flags(p):
    """--jobs, --scheduler and TLS: the command's work as tasks (core.distribute); the group."""
    g = p.add_argument_group("spreading the work over processes and machines (docs/scaling-out.md)")
    g.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="run the tasks (chunks of frames, each pose's cloud, each object's merge) with N processes on "
                        "this machine, each its own Blender")
    g.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the chunks, per-pose reconstructions and merges as tasks on a Dask cluster: "
                        "tcp://HOST:8786, tls://HOST:8786 (with --tls-*), or local:N (N worker processes on "
                        "127.0.0.1); --out (and the inputs) must be at the same path on every worker")
    g.add_argument("--tls-ca-file", type=Path, metavar="PEM", help="CA certificate of the cluster (tls://)")
    g.add_argument("--tls-cert", type=Path, metavar="PEM", help="this client's certificate (tls://)")
    g.add_argument("--tls-key", type=Path, metavar="PEM", help="this client's private key (tls://)")
    return g


def _spread_flags(p):
    g = _cluster_flags(p)
    g.add_argument("--chunk-frames", type=int, metavar="N",
                   help="turntable steps per chunk (default: the steps / --jobs; 50 on a cluster)")
    g.add_argument("--pose", type=int, metavar="K",
                   help="a chunk: render pose K only (0 = the first) and reconstruct nothing")
    g.add_argument("--frame-range", type=_frame_range, metavar="A:B",
                   help="a chunk: render turntable steps A to B-1 only (of every pose, or of --pose K) and "
                        "reconstruct nothing; frames on disk are reused; 0:0 renders nothing but writes truth.ply "
                        "and every pose's scan.json")


SPREAD_ONLY = ("jobs", "scheduler", "chunk_frames", "tls_ca_file", "tls_cert", "tls_key", "pose", "frame_range")


def _task_argv(parser, args, command: str = "scan") -> list[str]:
    """`args` as the command line of one task of `command` (core.distribute): every option of
    `command` that `args` sets (args may be another command's: a scan's options for its poses'
    `reconstruct` tasks, import-scan's for `reconstruct`), less the inputs, --out, --resume, --csv
    and the spreading options (the tasks get their own)."""
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    argv = ["--debug"] if args.debug else []
    argv.append(command)
    for action in sub._actions:
        if not action.option_strings or action.dest in (*SPREAD_ONLY, "help", "out", "resume", "no_reconstruct", "csv"):
            continue
        value = getattr(args, action.dest, None)
        if value is None or value is False or value == action.default:
            continue
        flag = next(o for o in action.option_strings if o.startswith("--"))
        argv += [flag] if value is True else [flag, str(value)]
    return argv


def _reconstruct_flags(p):
    """The 2020 report's parameters as flags (they override the preset's reconstruct section)."""
    g = p.add_argument_group("reconstruction overrides")
    g.add_argument("--detector", choices=_choices("reconstruct", "detector"))
    g.add_argument("--threshold", type=float, help="laser threshold (0..1 linear for subpixel, 0..255 for report2020)")
    g.add_argument("--window", type=int, help="Gaussian window length of the report2020 detector")
    g.add_argument("--pixel-skip", type=int, help="use every Nth image row")
    g.add_argument("--image-skip", type=int, help="use every Nth frame")
    g.add_argument("--mesher", choices=_choices("reconstruct", "mesher"))
    g.add_argument("--csv", type=Path, help="append a row of results to this CSV file")


def _registration_flags(p, default: str | None = None):
    g = p.add_argument_group("multi-pose registration")
    g.add_argument("--registration", choices=_choices("reconstruct", "registration"), default=default,
                   help="nominal: start from each pose's recorded nominal rotation; global: FPFH + RANSAC with "
                        "no prior; report2020: the 2020 report's Open3D FPFH + RANSAC + ICP, not validated "
                        + (f"(default: {default})" if default else
                           "(default: the preset's reconstruct.registration, nominal unless it says)"))
    g.add_argument("--registration-seed", type=int, default=0, help="RANSAC seed (default 0)")
    g.add_argument("--strict-registration", action="store_true",
                   help="fail (exit 2) when a pose's alignment is ambiguous or failed, instead of leaving it out")


def _self_calibration_flag(p):
    p.add_argument("--no-self-calibration", action="store_true", default=None,
                   help="keep the laser planes as calibrated: no two-laser self-calibration (which, when both lasers "
                        "of a pass see the surface, corrects their planes where that clearly closes the gap between "
                        "their surfaces; preset key reconstruct.self_calibration)")


def _registration(args) -> dict:
    opts = {"strict": args.strict_registration, "seed": args.registration_seed}
    return {**opts, "mode": args.registration} if args.registration else opts


def _preset(args):
    from ..core.presets import load_preset, with_overrides
    preset = load_preset(args.preset)
    return with_overrides(preset, **{
        "capture.frames": getattr(args, "frames", None),
        "capture.resolution_percent": getattr(args, "resolution", None),
        "capture.engine": getattr(args, "engine", None),
        "capture.samples": getattr(args, "samples", None),
        "capture.laser_off": getattr(args, "laser_off", None),
        "reconstruct.detector": getattr(args, "detector", None),
        "reconstruct.threshold": getattr(args, "threshold", None),
        "reconstruct.window": getattr(args, "window", None),
        "reconstruct.pixel_skip": getattr(args, "pixel_skip", None),
        "reconstruct.image_skip": getattr(args, "image_skip", None),
        "reconstruct.mesher": getattr(args, "mesher", None),
        "reconstruct.self_calibration": False if getattr(args, "no_self_calibration", None) else None,
    })


def _summary(report: dict, out: Path) -> str:
    lines = [f"Result in {out}"]
    acc = report.get("accuracy")
    for p in (report.get("registration") or {}).get("poses", []):
        err = (f", rotation error {p['rotation_error_deg']:.3f} deg, translation error {p['translation_error_pct_L']:.3f} % of L"
               if "rotation_error_deg" in p else "")
        lines.append(f"  pose {p['scan']}: {p['status']} ({p['method']}), fitness {p['fitness']:.3f}, "
                     f"RMSE {p['rmse_pct_L']:.3f} % of L{err}{'; ' + p['message'] if p['message'] else ''}")
    if acc:
        lines.append(f"  accuracy (2 % of L = {acc['threshold']:.4g}): forward {acc['forward_pct']:.2f} %, "
                     f"backward {acc['backward_pct']:.2f} %, total {acc['total_pct']:.2f} %; "
                     f"max forward error {acc['forward']['max_pct_L']:.3f} % of L; "
                     f"F-score at 0.5 % of L {acc['fscore_0_5pct']:.2f} %; "
                     f"{'passes' if acc['passes_report_rule'] else 'FAILS'} the 2020 report's rule")
    cap = report.get("capture")
    if cap and cap.get("seconds_per_frame") is not None:
        compile_s = cap.get("shader_compile_s")
        lines.append(f"  capture: {cap['frames_rendered']} frames rendered, {cap['frames_reused']} reused, "
                     f"{cap['seconds_per_frame']:.2f} s per frame ({cap['engine']}"
                     + (f" on {cap['device']}" if cap.get("device") else "")
                     + f"); the process's first frame {cap['first_frame_s']:.1f} s"
                     + (f" (about {compile_s:.1f} s of it shader compilation, paid once)" if compile_s is not None else ""))
        for p in cap.get("poses", []):
            if p["first_frame_s"] is not None:
                lines.append(f"    {p['scan']}: {p['frames_rendered']} rendered, first frame {p['first_frame_s']:.2f} s, "
                             f"then {p['seconds_per_frame']:.2f} s per frame")
    lines.append("  stage timings (s): " + ", ".join(f"{k} {v:.2f}" for k, v in report["timings_s"].items()))
    lines.append(f"  points: {_points_line(report['points'])}")
    if report.get("mesh"):
        lines.append(f"  mesh: {report['mesh']['vertices']} vertices, {report['mesh']['faces']} faces")
    lines.append("  outputs: " + ", ".join(str(out / v) for v in report["outputs"].values()))
    outputs = report["outputs"]
    if outputs.get("report_html"):
        lines.append(f"Open the report in a browser: {(out / outputs['report_html']).resolve().as_uri()}")
    lines.append(f"In Blender: Scanner tab > Results > Import Result, with the output folder {out}"
                 + (f"; the mesh alone: {out / outputs['mesh_ply']}" if outputs.get("mesh_ply") else ""))
    return "\n".join(lines)


def _points_line(points: dict) -> str:
    """The clean-up's counts in words: what each pose detected and kept, and the merge."""
    def one(p):
        return f"{p.get('after_cluster_filter', '?')} kept of {p.get('detected', '?')} detected"
    if "per_pose" in points:
        return "; ".join(f"pose {k + 1}: {one(p)}" for k, p in enumerate(points["per_pose"])) + \
            f"; {points.get('merged', '?')} merged"
    return one(points)


def _object_name(spec: str) -> str:
    return "suzanne" if spec.lower() == "suzanne" else Path(spec).stem


def _done(report: dict, out: Path, csv_path) -> int:
    if csv_path:
        from ..core.report import csv_row, write_csv
        write_csv(csv_path, [csv_row(report)], append=True)
    print(_summary(report, out))
    from ..core.validate import flag_reasons
    reasons = flag_reasons(report)
    for problem in (report.get("checks") or {}).get("frames", [])[:20]:
        print(f"turntable-scanner: warning: {problem['file']} (frame {problem['frame']}): {problem['problem']}: "
              f"found {problem['found']}; expected {problem['expected']}", file=sys.stderr)
    if (report.get("laser_consistency") or {}).get("warning"):
        print(f"turntable-scanner: warning: {report['laser_consistency']['warning']}", file=sys.stderr)
    for sc in report.get("self_calibration") or []:
        if sc.get("warning"):
            print(f"turntable-scanner: warning: {sc['scan']}: {sc['warning']}", file=sys.stderr)
    for reason in reasons:
        print(f"turntable-scanner: flagged: {reason}", file=sys.stderr)
    return EXIT_FLAGGED if reasons else EXIT_OK


def _scan(args) -> int:
    """`scan`: one mesh into --out, or a batch (a folder, several meshes): one folder per object."""
    from ..core.batch import list_objects, run_batch
    from ..core.errors import InputError
    from ..core.validate import check_output_dir
    objects, folders, batch = list_objects(args.mesh)
    chunk = args.pose is not None or args.frame_range is not None
    spread = args.jobs != 1 or args.scheduler is not None
    if chunk and (batch or spread):
        raise InputError("--pose and --frame-range render one chunk of one object's scan; expected one MESH and "
                         "no --jobs or --scheduler", None, "--pose/--frame-range")
    _check_spread(args)
    check_output_dir(args.out, folders, [s for _, s in objects if s.lower() != "suzanne"], batch, args.resume)
    preset = _preset(args)
    if (args.calibration is not None or args.calibrate) and (batch or chunk or spread):
        raise InputError("--calibration and --calibrate apply to one object's whole scan in one process; expected one "
                         "MESH and no --pose, --frame-range, --jobs or --scheduler", args.calibration, "--calibration")
    if args.calibration is not None and args.calibrate:
        raise InputError("--calibrate makes the calibration that --calibration names: expected one of them", None,
                         "--calibrate")
    if spread:
        from ..core import distribute
        steps = int(preset["capture"].get("frames", 400))
        return _spread(args, objects, batch, args.out, lambda backend, jobs, on_done: distribute.spread_scan(
            objects, args.out, batch, _task_argv(build_parser(), args), steps, backend,
            args.chunk_frames or distribute.default_chunk_steps(steps, jobs), not args.no_reconstruct, sys.stderr,
            on_done, _task_argv(build_parser(), args, "reconstruct")), args.no_reconstruct)
    if chunk:
        args.no_reconstruct = True
    from .capture import scan_file

    def scan_one(spec, out):
        calibration, rig_size = args.calibration, None
        if calibration is not None or args.calibrate:  # one rig for every pose (core.one_rig)
            from .calibrate_cli import scan_rig
            rig_size = scan_rig(spec, preset, args)
        if args.calibrate:  # the calibration capture first, with the scan's rig
            from .calibrate_cli import calibrate_for_scan
            calibration = calibrate_for_scan(spec, Path(out), preset, args)
        calibrated = calibration is not None
        report = scan_file(spec, out, preset, resume=args.resume, reconstruct=not (args.no_reconstruct or calibrated),
                           up=args.up, units=args.units, max_faces=args.max_faces, poses=args.poses,
                           pose_seed=args.pose_seed, registration=_registration(args), pose=args.pose,
                           steps=args.frame_range, rig_size=rig_size)
        if calibrated:  # the frames rendered with the true rig, scan.json told the calibrated one
            from ..core.pipeline import reconstruct
            from .calibrate_cli import apply_to_scan
            apply_to_scan(report, calibration)
            if not args.no_reconstruct:
                report = reconstruct(Path(out), preset, out_dir=Path(out), registration=_registration(args),
                                     progress_stream=sys.stderr)
        if args.heatmap and not args.no_reconstruct:
            from .result_render import add_heatmap_to_report
            report = add_heatmap_to_report(out)
        if batch and not args.no_reconstruct:
            print(_summary(report, out))
        return report

    if not batch:
        report = scan_one(objects[0][1], args.out)
        if args.no_reconstruct:
            print("Frames and scan.json in " + ", ".join(report.get("scan_dirs") or [report["scan_dir"]]))
            return EXIT_OK
        return _done(report, args.out, None)
    rows = run_batch(objects, args.out, scan_one, sys.stderr)
    return _batch_done(rows, args.out)


def _batch_done(rows: list[dict], out: Path) -> int:
    from ..core.batch import summary_markdown
    print(summary_markdown(rows))
    print(f"Summary in {out / 'summary.json'}, summary.csv, summary.md: "
          + ", ".join(f"{sum(r['status'] == s for r in rows)} {s}" for s in ("ok", "flagged", "failed")))
    return EXIT_OK if all(r["status"] == "ok" for r in rows) else EXIT_FLAGGED


def _check_spread(args) -> bool:
    """Whether --jobs or --scheduler spreads the command (core.distribute), its numbers checked."""
    from ..core.errors import InputError
    if args.jobs < 1 or (getattr(args, "chunk_frames", None) is not None and args.chunk_frames < 1):
        raise InputError("expected a number >= 1", None, "--jobs" if args.jobs < 1 else "--chunk-frames")
    spread = args.jobs != 1 or args.scheduler is not None
    if spread and getattr(args, "csv", None):
        raise InputError("the tasks of --jobs/--scheduler would append to one file at once; the batch's summary.csv "
                         "has a row per object", args.csv, "--csv")
    return spread


def _spread(args, objects, batch: bool, out: Path, tasks, no_reconstruct: bool = False) -> int:
    """`--jobs N` / `--scheduler ADDRESS` (scan, reconstruct, import-scan): the work as tasks
    (core.distribute), each the project's command in a fresh process; the same results, summary and
    exit code as the one-process command. `tasks(backend, jobs, on_done)` submits and runs them
    (distribute.spread_scan, spread_reconstruct) and returns the objects."""
    from ..core import distribute
    from ..core.batch import result_row, row_line, write_summary
    if args.scheduler is not None:
        security = distribute.dask_security(args.scheduler, args.tls_ca_file, args.tls_cert, args.tls_key)
        backend = distribute.DaskBackend(args.scheduler, security)
        jobs = None
        if args.scheduler.startswith("tcp://") and not args.scheduler[6:].startswith(("127.", "localhost")):
            print("turntable-scanner: warning: a tcp:// scheduler runs the code of anyone who reaches it, unencrypted; "
                  "keep it on a private network or use tls:// (docs/scaling-out.md)", file=sys.stderr)
    else:
        backend, jobs = distribute.LocalBackend(args.jobs, _task_prefix()), args.jobs
    dashboard = getattr(backend, "dashboard", None)
    print(f"turntable-scanner: {len(objects)} object(s) on {backend.where}"
          + (f"; dashboard {dashboard}" if dashboard else ""), file=sys.stderr)
    if dashboard is None and args.scheduler is not None:
        print("turntable-scanner: the scheduler serves no dashboard (it needs bokeh: `make setup` installs it; "
              "`dask scheduler --no-dashboard` turns it off)", file=sys.stderr)
    rows, order = [], {name: i for i, (name, *_) in enumerate(objects)}

    def on_done(obj, finished):  # a batch's row and summary, as each object finishes
        if not batch:
            return
        report = None
        if obj.reason is None:
            report = ({"scan_dir": str(obj.out / "scan_00")} if no_reconstruct
                      else json.loads((obj.out / "report.json").read_text()))
        row = result_row(obj.name, obj.spec, report, obj.reason, time.perf_counter() - obj.started)
        rows.append(row)
        rows.sort(key=lambda r: order[r["object"]])
        print(row_line(row), file=sys.stderr, flush=True)
        if obj.reason is None and not no_reconstruct:
            print(obj.result["stdout"], end="", flush=True)
        write_summary(rows, out)

    try:
        objs = tasks(backend, jobs, on_done)
    finally:
        backend.close()
    if batch:
        return _batch_done(rows, out)
    obj = objs[0]
    if obj.result is not None and not no_reconstruct:
        print(obj.result["stdout"], end="")
        for line in obj.result["stderr"].splitlines():
            if line.startswith(("turntable-scanner: warning", "turntable-scanner: flagged", "turntable-scanner: error",
                                "turntable-scanner: internal")):
                print(line, file=sys.stderr)
    if obj.reason is not None and obj.result is None:
        print(f"turntable-scanner: {obj.reason}", file=sys.stderr)
        return EXIT_INTERNAL
    if no_reconstruct and obj.reason is None:
        print(f"Frames and scan.json in {obj.out / 'scan_00'}")
        return EXIT_OK
    return obj.result["rc"]


def _reconstruct(args) -> int:
    """`reconstruct DIR...`: one scan or result directory, or a batch (several, or a folder of
    result directories) with a summary; `--pose K` the per-pose task; spread with --jobs/--scheduler."""
    from ..core.batch import list_results, run_batch
    from ..core.errors import InputError
    from ..core.pipeline import reconstruct
    from ..core.validate import check_output_dir
    objects, batch, home = list_results(args.dir)
    preset = _preset(args)
    if args.pose is not None:
        if batch:
            raise InputError("--pose reconstructs one pose of one scan; expected one DIR", None, "--pose")
        from ..core.multipose import reconstruct_pose
        print(f"Pose {args.pose}'s cleaned cloud in {reconstruct_pose(args.dir[0], args.pose, preset, sys.stderr)}")
        return EXIT_OK
    spread = _check_spread(args)
    if batch and args.out is None and home is None:
        raise InputError("a batch of several DIRs writes one folder per object and a summary; expected --out", None,
                         "--out")
    out = args.out or home or Path(objects[0][1])
    if out.is_dir() or args.out:
        check_output_dir(out)
    registration = _registration(args)

    def one(spec, o):
        return reconstruct(spec, preset, out_dir=o, truth_path=args.truth, until=args.until, registration=registration)

    if spread:
        from ..core import distribute
        where = [(n, d, out / n if batch else out) for n, d in objects]
        return _spread(args, objects, batch, out, lambda backend, jobs, on_done: distribute.spread_reconstruct(
            where, _task_argv(build_parser(), _absolute_truth(args), "reconstruct"), backend, sys.stderr, on_done))
    if not batch:
        return _done(one(objects[0][1], args.out), out, args.csv)
    return _batch_done(run_batch(objects, out, _printed(one, args.csv), sys.stderr), out)


def _import(args) -> int:
    """`import-scan CAPTURE...`: the captures of one object (its poses), or with --batch each capture
    one object (--out/NAME) with a summary; spread with --jobs/--scheduler (the imports run here,
    the reconstructions as tasks)."""
    from ..core.batch import run_batch, unique_names
    from ..core.errors import InputError
    from ..core.scanner_calibration import import_captures
    from ..core.validate import check_output_dir
    spread = _check_spread(args)
    check_output_dir(args.out)
    if args.batch and args.truth:
        raise InputError("one ground truth for every object of a batch; expected --truth without --batch", args.truth,
                         "--truth")
    objects = [(Path(c).resolve().name, str(c)) for c in args.src] if args.batch else [(args.out.name, args.src)]
    unique_names([n for n, _ in objects], "CAPTURE")

    def imported(src, out):
        scans = import_captures([src] if args.batch else src, args.scanner, out, args.config)
        for scan in scans if args.no_reconstruct else ():
            print(f"scan.json in {scan.root}: {len(scans[0].frames)} frames, {len(scan.lasers)} laser(s)")
        return scans

    if args.no_reconstruct:
        for _, src in objects:
            imported(src, args.out / Path(src).resolve().name if args.batch else args.out)
        return EXIT_OK
    preset, registration = _preset(args), _registration(args)
    if spread:
        from ..core import distribute
        if not args.batch:
            imported(args.src, args.out)  # an input error here is the command's, as without --jobs
        where = ([(n, c, args.out / n) for n, c in objects] if args.batch
                 else [(objects[0][0], str(args.out), args.out)])

        def prepare(obj):
            if args.batch:
                imported(obj.spec, obj.out)
            return obj.out
        return _spread(args, objects, args.batch, args.out,
                       lambda backend, jobs, on_done: distribute.spread_reconstruct(
                           where, _task_argv(build_parser(), _absolute_truth(args), "reconstruct"), backend,
                           sys.stderr, on_done, prepare))

    def one(src, out):
        from ..core.pipeline import reconstruct
        imported(src, out)
        return reconstruct(out, preset, truth_path=args.truth, progress_stream=sys.stderr, registration=registration)

    if not args.batch:
        return _done(one(args.src, args.out), args.out, args.csv)
    return _batch_done(run_batch(objects, args.out, _printed(one, args.csv), sys.stderr), args.out)


def _printed(one, csv_path):
    """A batch's object: its result, its summary lines printed as a batch scan prints them."""
    def run_one(spec, o):
        report = one(spec, o)
        if csv_path:
            from ..core.report import csv_row, write_csv
            write_csv(csv_path, [csv_row(report)], append=True)
        print(_summary(report, o))
        return report
    return run_one


def _absolute_truth(args):
    """args with --truth made absolute: a task runs in its worker's directory."""
    return argparse.Namespace(**{**vars(args), "truth": args.truth.resolve() if args.truth else None})


def _task_prefix() -> list[str] | None:
    """How a local task runs the command: inside Blender (`blender --command`), Blender itself in the
    background; otherwise this Python (core.distribute.command_prefix)."""
    import bpy
    if bpy.app.binary_path and not getattr(bpy.app, "module", False):
        return [bpy.app.binary_path, "--background", "--command", "turntable_scanner"]
    return None


def run(argv) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on usage errors, 0 on --help
        return int(exc.code or 0)
    from .native_messages import quiet_first_eevee_render
    with quiet_first_eevee_render(enabled=not args.debug):  # Blender's EGL start-up lines into the debug log
        return _run(parser, args)


def _run(parser, args) -> int:
    from ..core.errors import InputError
    try:
        if args.command == "presets":
            from ..core.presets import available, load_preset
            for name in available():
                print(f"{name:12s} {load_preset(name)['description']}")
            return EXIT_OK
        if args.command == "evaluate":
            from ..core.evaluate import evaluate
            from ..core.mesh_io import read_mesh
            acc = evaluate(read_mesh(args.truth), read_mesh(args.mesh))
            text = json.dumps(acc, indent=1)
            print(text)
            if args.json:
                from ..core.scan_format import write_json_atomic
                write_json_atomic(args.json, acc)
            return EXIT_FLAGGED if not acc["passes_report_rule"] else EXIT_OK
        if args.command == "reconstruct":
            return _reconstruct(args)
        if args.command == "mesh":
            from ..core.pipeline import mesh_cloud
            from ..core.validate import check_output_dir
            check_output_dir(args.out)
            return _done(mesh_cloud(args.cloud, _preset(args), args.out, args.truth), args.out, args.csv)
        if args.command == "compare":
            from ..core.compare import compare_presets, markdown_table
            from ..core.presets import load_preset
            from .capture import load_trimesh
            capture = _preset(argparse.Namespace(**{**vars(args), "preset": args.capture}))
            objects = []
            for spec in args.meshes:
                path, _, up = spec.partition("@")
                objects.append((_object_name(path), load_trimesh(path, up or "+Z")))
            presets = [load_preset(p) for p in args.presets]
            if args.meshers:
                from ..core.presets import with_overrides
                presets = [{**with_overrides(p, **{"reconstruct.mesher": m}), "name": f"{p['name']}-{m}"}
                           for p in presets for m in args.meshers]
            rows = compare_presets(objects, presets, args.out, capture, progress_stream=sys.stderr, table=args.table)
            print(markdown_table(rows))
            return EXIT_FLAGGED if any(r["passes_report_rule"] is False for r in rows) else EXIT_OK
        if args.command == "bench":
            return _bench(args)
        if args.command == "compare-renderers":
            from ..core.renderer_compare import markdown_table as renderer_table
            from .renderer_compare import ENGINES, compare_renderers
            objects = []
            for spec in args.meshes:
                path, _, up = spec.partition("@")
                objects.append((path, up or args.up))
            rows = compare_renderers(objects, args.out, _preset(args), resume=args.resume, progress_stream=sys.stderr,
                                     crops=args.crops, supersample=args.supersample, engine=args.engine)
            print(renderer_table(rows, (args.engine, ENGINES[1])))
            print(f"Written {args.out / 'renderers.json'}, {args.out / 'renderers.md'}")
            return EXIT_OK
        if args.command == "import-scan":
            return _import(args)
        if args.command == "export-scan":
            from ..core import fabscan, horus
            from ..core.scan_format import find_scans
            from ..core.scan_format import load_scan
            scans = find_scans(args.scan_dir)
            out = {"fabscan": fabscan, "horus": horus}[args.to].export_capture(load_scan(scans[0]), args.out)
            print(f"{args.to} capture of {scans[0]} in {out}")
            return EXIT_OK
        if args.command == "scan":
            return _scan(args)
        if args.command == "calibrate":
            from .calibrate_cli import calibrate
            return calibrate(args)
    except InputError as exc:
        print(f"turntable-scanner: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("turntable-scanner: interrupted; frames rendered so far are kept: rerun with --resume",
              file=sys.stderr)
        return 130
    except Exception as exc:  # an internal error: one line, traceback on request
        print(f"turntable-scanner: internal error: {type(exc).__name__}: {exc}"
              + ("" if args.debug else " (rerun with --debug for the traceback)"), file=sys.stderr)
        if args.debug:
            traceback.print_exc()
        return EXIT_INTERNAL
    parser.error(f"unknown command {args.command}")
    return EXIT_INPUT


def _bench(args) -> int:
    from ..core.bench import markdown, run_bench, workload_spec
    from .capture import load_trimesh
    if args.tiny:
        args.poses, args.frames, args.resolution, args.eval_size = 2, 24, 10, [20_000, 10_000]
    path, _, up = args.object.partition("@")
    spec = workload_spec(args.frames, args.poses, args.resolution, object_name=_object_name(path))
    eevee, eevee_json = None, args.out / "eevee.json"
    if args.eevee or args.eevee_only:
        from ..core.scan_format import write_json_atomic
        from .eevee_bench import eevee_account
        eevee = eevee_account(path, tiny=args.tiny, progress_stream=sys.stderr)
        args.out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(eevee_json, eevee)
        if args.eevee_only:
            from ..core.bench import eevee_markdown
            print(eevee_markdown(eevee))
            print(f"Written {eevee_json}")
            return EXIT_OK
    elif eevee_json.exists():  # Eevee's timing from an earlier `bench --eevee` (it takes minutes)
        eevee = json.loads(eevee_json.read_text())
    bench = run_bench(load_trimesh(path, up or "+Z"), args.out, spec, presets=args.presets,
                      eval_size=tuple(args.eval_size), progress_stream=sys.stderr, eevee=eevee,
                      rounds=args.rounds or (1 if args.tiny else 3))
    print(markdown(bench))
    print(f"Written {args.out / 'bench.json'}")
    return EXIT_OK


def blender_command(argv) -> int:
    """Handler for `blender --command turntable_scanner ...` (bpy.utils.register_cli_command)."""
    from ..core.distribute import watch_parent
    watch_parent()
    return run(list(argv))


def main() -> None:
    from ..core.distribute import watch_parent
    watch_parent()
    sys.exit(run(sys.argv[1:]))


if __name__ == "__main__":  # python -m turntable_scanner.addon.cli: how core.distribute runs a task
    main()
