#!/usr/bin/env python3
"""docs/realistic.md's tables: each realistic-capture condition alone and all together,
against the clean scan, with the analytic renderer and the default preset's reconstruction.

    python tools/realistic_table.py --out out/realistic [--object suzanne] [--up +Z] [--poses auto]
                                    [--frames 200] [--resolution 50] [--only clean all ...]

Each condition is the default preset with `capture.engine` raycast, the frames and resolution
given, and that condition's keys set as the `realistic` preset sets them ("all" is the realistic
preset itself, same frames and resolution); every scan goes through the command line's `scan`
(render, core.sensor_effects, write, reconstruct, evaluate). Writes OUT/<condition>/ (the scan and
its result), OUT/realistic.md (the table) and OUT/realistic.json; with two lasers, the median gap
between their surfaces (report.json laser_consistency) in % of L. A condition whose result is on
disk is read back, not rescanned (delete its folder to redo it).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

try:
    import bpy  # noqa: F401  (bpy before open3d, as in tests/conftest.py)
except ImportError:
    pass

from turntable_scanner.addon import cli
from turntable_scanner.core.bench import _num  # "-" for a missing number, else 2 decimals
from turntable_scanner.core.mesh_io import read_mesh
from turntable_scanner.core.presets import load_preset

REAL = load_preset("realistic")


def _keys(*names, section="capture"):
    return {f"{section}.{k}": REAL[section][k] for k in names}


CONDITIONS = {
    "clean": {},
    "noise": _keys("sensor_full_well_e", "sensor_read_noise_e", "sensor_gain"),
    "jpeg": _keys("frame_format", "jpeg_quality", "jpeg_subsampling"),
    "blur": _keys("blur_px"),
    "speckle": _keys("speckle_contrast", "speckle_grain_px", "line_width_jitter_px"),
    "ambient": _keys("ambient", section="rig"),
    "texture": _keys("texture", "texture_period_pct", "texture_contrast"),
    "calibration": _keys("calib_laser_tilt_deg"),
    "all": "realistic",
    # beyond the realistic preset: what a FabScanPi's camera and second laser add
    "all + 4:2:0 chroma": ("realistic", {"capture.jpeg_subsampling": "4:2:0"}),
    "all + two lasers": ("realistic", {"rig.lasers": 2}),
}


def _split(over):
    """(base preset name, overrides) of a CONDITIONS entry."""
    if over == "realistic":
        return "realistic", {}
    if isinstance(over, tuple):
        return over
    return "default", over


def _label(over) -> str:
    base, keys = _split(over)
    text = ", ".join(f"`{k}` {v}" for k, v in keys.items())
    return ("the realistic preset" + (f" + {text}" if text else "")) if base == "realistic" else (text or "-")


def _slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name).strip("_")


def preset_file(out: Path, name: str, over, frames: int, resolution: int) -> Path:
    base_name, keys = _split(over)
    base = load_preset(base_name)
    data = {k: base[k] for k in ("capture", "rig", "reconstruct")}
    for dotted, value in keys.items():
        section, key = dotted.split(".")
        data[section][key] = value
    data["capture"].update({"engine": "raycast", "frames": frames, "resolution_percent": resolution})
    path = out / f"preset_{_slug(name)}.json"
    path.write_text(json.dumps({"name": f"realistic-table-{_slug(name)}", "description": f"tools/realistic_table.py: {name}",
                                **data}, indent=1))
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/realistic"))
    ap.add_argument("--object", default="suzanne")
    ap.add_argument("--frames", type=int, default=200)
    ap.add_argument("--resolution", type=int, default=50)
    ap.add_argument("--up", default="+Z", help="the mesh's up axis, as `scan --up` (default +Z)")
    ap.add_argument("--poses", default=None, metavar="SPEC", help="as `scan --poses` (default: one pose)")
    ap.add_argument("--only", nargs="+", choices=list(CONDITIONS), help="these conditions only")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    rows = {}
    for name, over in CONDITIONS.items():
        if a.only and name not in a.only:
            continue
        res = a.out / _slug(name)
        if not (res / "report.json").exists():
            t0 = time.perf_counter()
            rc = cli.run(["scan", a.object, "--out", str(res), "--up", a.up, "--preset",
                          str(preset_file(a.out, name, over, a.frames, a.resolution))]
                         + (["--poses", a.poses] if a.poses else []))
            print(f"{name}: exit {rc}, {time.perf_counter() - t0:.0f} s", file=sys.stderr)
        rep = json.loads((res / "report.json").read_text())
        acc, points = rep.get("accuracy") or {}, rep.get("points") or {}
        rows[name] = {"forward_pct": acc.get("forward_pct"), "backward_pct": acc.get("backward_pct"),
                      "max_forward_pct_L": (acc.get("forward") or {}).get("max_pct_L"),
                      "fscore_0_5pct": acc.get("fscore_0_5pct"),
                      "backward_scannable_pct": acc.get("backward_scannable_pct"),
                      "points": points.get("after_cluster_filter", points.get("merged")),  # one pose, or merged
                      "keys": _label(over),
                      "laser_gap_median": (rep.get("laser_consistency") or {}).get("gap_median"),
                      "laser_warning": bool((rep.get("laser_consistency") or {}).get("warning")),
                      "L": read_mesh(res / "truth.ply").longest_axis}
    (a.out / "realistic.json").write_text(json.dumps(rows, indent=1))
    clean = rows.get("clean")
    lines = ["| condition | preset keys | forward % | backward % | backward on scannable % | max forward % of L | "
             "F-score 0.5 % | points | two lasers' gap, % of L |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        keys = r["keys"]
        d = (lambda k: f" ({r[k] - clean[k]:+.2f})" if clean and name != "clean" and r[k] is not None else "")
        gap = "-" if r["laser_gap_median"] is None else \
            f"{100 * r['laser_gap_median'] / r['L']:.3f}{' (warned)' if r['laser_warning'] else ''}"
        lines.append(f"| {name} | {keys} | {r['forward_pct']:.2f}{d('forward_pct')} | "
                     f"{r['backward_pct']:.2f}{d('backward_pct')} | {_num(r['backward_scannable_pct'])} | "
                     f"{r['max_forward_pct_L']:.3f} | "
                     f"{r['fscore_0_5pct']:.2f} | {r['points']} | {gap} |")
    (a.out / "realistic.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
