"""Measure import-scan on the real FabScanPi captures in shared/ (docs/real-scanners.md: Real captures).

The bust's scans (shared/realdata/fabscanpi_bust/SOURCES.md: scan 1 and scan 3, each laser in a
pass of its own) are laid out as captures under OUT/captures (links to the frames, the scanner's
config; laser.numbers 2 where laser 1 is used) and imported with `turntable-scanner import-scan`:

- each pass alone (1_1, 1_2, 3_1, 3_2): exit code, the background points dropped, mesh parts;
- both lasers of a scan as one capture (scan1, scan3): the lasers' median gap before and after the
  self-calibration, its corrections, exit code, mesh parts;
- two passes of one scan as two captures (1_1 + 1_2, 3_1 + 3_2) and the same laser of two scans
  (1_1 + 3_1): the second pose's registration status and its median gap to the first pose's cloud;
- repeatability: the two scans' both-laser meshes aligned (turns about the axis, then ICP), the
  surface distance of each to the other (median, 95th percentile) and their areas.

Prints markdown tables and writes OUT/real_scans.json. Reads shared/ (tools may; tests may not).

    python tools/real_scans_table.py --out /tmp/real [--data /work/shared/realdata/fabscanpi_bust] [--only NAME ...]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

DATA = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "fabscanpi_bust"
PASSES = {"1_1": 0, "1_2": 1, "3_1": 0, "3_2": 1}  # folder -> its laser
BOTH = {"scan1": ("1_1", "1_2"), "scan3": ("3_1", "3_2")}
PAIRS = {"passes1": ("1_1", "1_2"), "passes3": ("3_1", "3_2"), "scans_laser0": ("1_1", "3_1")}


def lay_out(data: Path, out: Path) -> dict:
    """OUT/captures/NAME: a FabScanPi capture (raw_laser_<l> links, default.config.json) per pass
    and per scan with both lasers; returns name -> folder."""
    config = json.loads((data / "configs" / "default.config.json").read_text())
    caps = {}
    for name, lasers in [*[(f, {PASSES[f]: f}) for f in PASSES], *[(s, {0: a, 1: b}) for s, (a, b) in BOTH.items()]]:
        d = out / "captures" / name
        d.mkdir(parents=True, exist_ok=True)
        for lid, folder in lasers.items():
            link = d / f"raw_laser_{lid}"
            if not link.exists():
                link.symlink_to(data / folder, target_is_directory=True)
        cfg = json.loads(json.dumps(config))
        cfg["laser"]["numbers"] = max(max(lasers) + 1, int(cfg["laser"]["numbers"]))  # two planes calibrated
        (d / "default.config.json").write_text(json.dumps(cfg, indent=1))
        caps[name] = d
    return caps


def import_scan(captures: list, out: Path, log: Path) -> tuple[int, float, dict]:
    """Run `turntable-scanner import-scan` (the venv's, beside this Python); (exit code, seconds, report)."""
    exe = Path(sys.executable).with_name("turntable-scanner")
    cmd = [str(exe), "import-scan", *map(str, captures), "--from", "fabscan", "--out", str(out)]
    t = time.perf_counter()
    with open(log, "w") as fh:
        rc = subprocess.run(cmd, stdout=fh, stderr=subprocess.STDOUT, env=os.environ).returncode
    report = out / "report.json"
    return rc, time.perf_counter() - t, json.loads(report.read_text()) if report.exists() else {}


def mesh_parts(path: Path) -> int:
    from turntable_scanner.core.evaluate import mesh_components
    from turntable_scanner.core.mesh_io import read_mesh
    return mesh_components(read_mesh(path))[0] if path.exists() else 0


def repeatability(a_path: Path, b_path: Path, samples: int = 20_000) -> dict:
    """Mesh a aligned to mesh b (the best of turns about the turntable axis every 30 degrees, each
    refined by multi-scale point-to-plane ICP on `samples` points of each), then each one's surface
    distance to the other (at those points)."""
    from turntable_scanner.core.evaluate import face_areas, point_to_mesh, sample_faces_with_normals
    from turntable_scanner.core.mesh_io import TriMesh, read_mesh
    from turntable_scanner.core.registration import apply, fit_quality, icp
    from scipy.spatial import cKDTree
    a, b = read_mesh(a_path), read_mesh(b_path)
    pa, na = sample_faces_with_normals(a, samples, 1)
    pb, nb = sample_faces_with_normals(b, samples, 2)
    L = float(np.ptp(pb, axis=0).max())
    tree = cKDTree(pb)
    best = None
    for deg in range(0, 360, 30):
        t = np.radians(deg)
        m = np.eye(4)
        m[:2, :2] = [[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]]
        for frac in (0.08, 0.04, 0.02, 0.01, 0.005):
            m = icp(pa, pb, nb, m, frac * L, tree=tree, src_n=na)
        fit, rmse = fit_quality(pa, tree, nb, m, 0.01 * L, na)
        if best is None or (fit, -rmse) > (best[1], -best[2]):
            best = (m, fit, rmse)
    m = best[0]
    moved = TriMesh(apply(m, a.vertices), a.faces)
    d_ab = point_to_mesh(apply(m, pa), b)
    d_ba = point_to_mesh(pb, moved)
    area_a, area_b = float(face_areas(a).sum()), float(face_areas(b).sum())
    return {"a_to_b_median_mm": 1000 * float(np.median(d_ab)), "a_to_b_p95_mm": 1000 * float(np.percentile(d_ab, 95)),
            "b_to_a_median_mm": 1000 * float(np.median(d_ba)), "b_to_a_p95_mm": 1000 * float(np.percentile(d_ba, 95)),
            "area_a_cm2": area_a * 1e4, "area_b_cm2": area_b * 1e4,
            "area_diff_pct": 100.0 * abs(area_a - area_b) / max(area_a, area_b), "fitness": float(best[1])}


def main(argv=None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--data", type=Path, default=DATA, help="the bust's folder (SOURCES.md)")
    p.add_argument("--only", nargs="*", help="only these rows (1_1 ... scan1 scan3 passes1 passes3 scans_laser0)")
    p.add_argument("--repeatability-only", action="store_true",
                   help="only the repeatability of OUT/scan1 and OUT/scan3's meshes (made by an earlier run)")
    a = p.parse_args(argv)
    if not (a.data / "SOURCES.md").exists():
        print(f"{a.data}: not the real captures' folder (no SOURCES.md); pass --data", file=sys.stderr)
        return 2
    a.out.mkdir(parents=True, exist_ok=True)
    caps = lay_out(a.data, a.out)
    want = set() if a.repeatability_only else set(a.only or [*PASSES, *BOTH, *PAIRS])
    rows = {}
    for name in [n for n in [*PASSES, *BOTH] if n in want]:
        rc, s, rep = import_scan([caps[name]], a.out / name, a.out / f"{name}.log")
        sc = (rep.get("self_calibration") or [{}])[0]
        checks = rep.get("checks") or {}
        rows[name] = {"exit": rc, "seconds": s, "flags": checks.get("flags", []),
                      "background": checks.get("points_background"), "outside": checks.get("points_outside_turntable"),
                      "gap_before_mm": sc.get("gap_median_before_mm"), "gap_after_mm": sc.get("gap_median_after_mm"),
                      "selfcal": sc.get("reason"), "start_angle_deg": sc.get("start_angle_deg"),
                      "axis_shift_mm": sc.get("axis_shift_mm"),
                      "gap_final_mm": (rep.get("laser_consistency") or {}).get("gap_median_mm"),
                      "parts": mesh_parts(a.out / name / "mesh.ply")}
        print(name, json.dumps(rows[name]), flush=True)
    for name in [n for n in PAIRS if n in want]:
        rc, s, rep = import_scan([caps[f] for f in PAIRS[name]], a.out / name, a.out / f"{name}.log")
        pose = ((rep.get("registration") or {}).get("poses") or [{}, {}])[-1]
        gap = pose.get("gap_to_first") or {}
        rows[name] = {"exit": rc, "seconds": s, "status": pose.get("status"), "message": pose.get("message"),
                      "gap_median_mm": gap.get("gap_median_mm"), "gap_p95_mm": gap.get("gap_p95_mm"),
                      "overlap": gap.get("overlap"), "parts": mesh_parts(a.out / name / "mesh.ply")}
        print(name, json.dumps(rows[name]), flush=True)
    if a.repeatability_only:
        rows = json.loads((a.out / "real_scans.json").read_text()) if (a.out / "real_scans.json").exists() else {}
    if a.repeatability_only or {"scan1", "scan3"} <= set(rows):
        rows["repeatability"] = repeatability(a.out / "scan1" / "mesh.ply", a.out / "scan3" / "mesh.ply")
        print("repeatability", json.dumps(rows["repeatability"]), flush=True)
    (a.out / "real_scans.json").write_text(json.dumps(rows, indent=1))
    print(table(rows))
    return 0


def _f(x, fmt="{:.3f}"):
    return "-" if x is None else fmt.format(x)


def table(rows: dict) -> str:
    out = ["| capture | exit | background points | lasers' gap before / after (mm) | self-calibration | mesh parts |",
           "|---|---|---|---|---|---|"]
    for n in [n for n in [*PASSES, *BOTH] if n in rows]:
        r = rows[n]
        cal = "-" if r["gap_before_mm"] is None else (
            f"{'applied' if str(r['selfcal']).startswith('applied') else 'not applied'}"
            + (f", laser 1 {next(iter(r['start_angle_deg'].values())):.2f} deg" if r.get("start_angle_deg") else "")
            + (f", axis {r['axis_shift_mm']:.2f} mm" if r.get("axis_shift_mm") is not None else ""))
        out.append(f"| {n} | {r['exit']} | {r['background']} | {_f(r['gap_before_mm'])} / {_f(r['gap_final_mm'])} | "
                   f"{cal} | {r['parts']} |")
    out += ["", "| captures | exit | second pose | median / p95 gap to the first (mm) | mesh parts |", "|---|---|---|---|---|"]
    for n in [n for n in PAIRS if n in rows]:
        r = rows[n]
        out.append(f"| {' + '.join(PAIRS[n])} | {r['exit']} | {r['status']} | {_f(r['gap_median_mm'])} / "
                   f"{_f(r['gap_p95_mm'])} | {r['parts']} |")
    if "repeatability" in rows:
        r = rows["repeatability"]
        out += ["", "| meshes | scan 1 to scan 3, median / p95 (mm) | scan 3 to scan 1 | areas (cm^2) |", "|---|---|---|---|",
                f"| scan1 vs scan3 (both lasers) | {r['a_to_b_median_mm']:.3f} / {r['a_to_b_p95_mm']:.3f} | "
                f"{r['b_to_a_median_mm']:.3f} / {r['b_to_a_p95_mm']:.3f} | {r['area_a_cm2']:.1f} / {r['area_b_cm2']:.1f} "
                f"({r['area_diff_pct']:.1f} %) |"]
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
