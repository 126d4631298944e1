"""Accuracy against frames a turn and resolution (`make capture-sweep`): the table and
the picture behind the default capture.

Usage:
    python tools/capture_sweep.py run OUT OBJECT[@UP] ... [--resolutions 30 50 60 100] [--frames 300]
    python tools/capture_sweep.py table OUT [--eevee EEVEE.json]

`run` scans each object with the analytic renderer, `--poses auto`, default preset, 400 frames a
turn at each resolution (`scan --no-reconstruct` is not used: the 400-frame result is the scan's
own), then reconstructs the same frames with every 2nd and every 4th frame (`reconstruct
--image-skip 2/4`: exactly the frames a 200- and a 100-frame capture take, same angles, same
poses), and scans once more at 300 frames (not a subset of 400) at the first resolution given.
Existing results are kept (rerunning continues). `table` reads every report.json under OUT and
writes OUT/sweep.md (the table) and OUT/sweep.png (the curves); with `--eevee` (the JSON written
by `turntable-scanner bench --eevee-resolutions`), the Eevee seconds each capture costs.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

CLI = [sys.executable, "-m", "turntable_scanner.addon.cli"]


def run(out: Path, objects: list[str], resolutions: list[int], extra_frames: list[int]) -> None:
    for spec in objects:
        mesh, _, up = spec.partition("@")
        name = Path(mesh).stem if mesh != "suzanne" else "suzanne"
        for k, res in enumerate(resolutions):
            base = out / name / f"r{res}_f400"
            if not (base / "report.json").exists():
                scan(mesh, up, base, 400, res)
            for skip in (2, 4):
                dest = out / name / f"r{res}_f{400 // skip}"
                if not (dest / "report.json").exists():
                    subprocess.run(CLI + ["reconstruct", str(base), "--out", str(dest), "--image-skip", str(skip)])
            for frames in extra_frames if k == 0 else ():
                dest = out / name / f"r{res}_f{frames}"
                if not (dest / "report.json").exists():
                    scan(mesh, up, dest, frames, res)


def scan(mesh: str, up: str, dest: Path, frames: int, res: int) -> None:
    cmd = CLI + ["scan", mesh, "--out", str(dest), "--engine", "raycast", "--poses", "auto",
                 "--frames", str(frames), "--resolution", str(res)] + (["--up", up] if up else [])
    print(" ".join(cmd[2:]), flush=True)
    subprocess.run(cmd + (["--resume"] if dest.exists() else []))


def rows(out: Path) -> list[dict]:
    found = []
    for rep in sorted(out.glob("*/r*_f*/report.json")):
        r = json.loads(rep.read_text())
        res, frames = (int(x[1:]) for x in rep.parent.name.split("_"))
        acc = r.get("accuracy") or {}
        found.append({"object": rep.parent.parent.name, "resolution_pct": res, "frames": frames,
                      "poses": len(r.get("scans", [])), "image": (r.get("scans") or [{}])[0].get("image"),
                      "forward_pct": acc.get("forward_pct"), "max_fwd_pct_L": (acc.get("forward") or {}).get("max_pct_L"),
                      "backward_pct": acc.get("backward_pct"), "backward_scannable_pct": acc.get("backward_scannable_pct"),
                      "fscore_0_5pct": acc.get("fscore_0_5pct"),
                      "reconstruct_s": (r.get("timings_s") or {}).get("reconstruct_total")})
    return found


def table(out: Path, eevee: Path | None) -> str:
    data = rows(out)
    spf = {}
    if eevee is not None and eevee.exists():
        res = json.loads(eevee.read_text())["resolutions"]  # bench's eevee.json holds it under "resolutions" too
        res = res["resolutions"] if isinstance(res, dict) else res
        spf = {int(v["resolution_pct"]): v["seconds_per_frame"] for v in res}
    ref = {(d["object"], d["resolution_pct"]): d for d in data if d["frames"] == 400}
    top = {d["object"]: d for d in data if d["frames"] == 400 and d["resolution_pct"] == 60}
    head = ["object", "resolution % (image)", "frames", "poses", "forward %", "max fwd % L", "backward %",
            "backward on scannable %", "F-score 0.5 % L", "backward vs 400 frames, same res (points)",
            "backward vs 400 frames at 60 % (points)",
            "Eevee capture min", "reconstruct s"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    fmt = lambda x, d=2: "-" if x is None else f"{x:.{d}f}"  # noqa: E731
    for d in sorted(data, key=lambda d: (d["object"], d["resolution_pct"], d["frames"])):
        same, best = ref.get((d["object"], d["resolution_pct"])), top.get(d["object"])
        delta = lambda r: None if r is None or d["backward_pct"] is None else d["backward_pct"] - r["backward_pct"]  # noqa: E731
        minutes = spf[d["resolution_pct"]] * d["frames"] * d["poses"] / 60 if d["resolution_pct"] in spf else None
        img = "x".join(map(str, d["image"])) if d["image"] else "?"
        lines.append(f"| {d['object']} | {d['resolution_pct']} ({img}) | {d['frames']} | {d['poses']} | "
                     f"{fmt(d['forward_pct'])} | {fmt(d['max_fwd_pct_L'], 3)} | {fmt(d['backward_pct'])} | "
                     f"{fmt(d['backward_scannable_pct'])} | {fmt(d['fscore_0_5pct'])} | {fmt(delta(same))} | {fmt(delta(best))} | "
                     f"{fmt(minutes, 0)} | {fmt(d['reconstruct_s'], 1)} |")
    text = "\n".join(lines) + "\n"
    (out / "sweep.md").write_text(text)
    (out / "sweep.json").write_text(json.dumps({"rows": data, "eevee_seconds_per_frame": spf}, indent=1))
    picture(data, out / "sweep.png")
    return text


def picture(data: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    objects = sorted({d["object"] for d in data})
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for obj in objects:
        for res in sorted({d["resolution_pct"] for d in data if d["object"] == obj}):
            pts = sorted((d["frames"], d["fscore_0_5pct"], d["max_fwd_pct_L"]) for d in data
                         if d["object"] == obj and d["resolution_pct"] == res and d["fscore_0_5pct"] is not None)
            if not pts:
                continue
            f, b, m = zip(*pts)
            label = f"{obj} {res} %"
            axes[0].plot(f, b, marker="o", label=label)
            axes[1].plot(f, m, marker="o", label=label)
    axes[0].set(xlabel="frames a turn", ylabel="F-score at 0.5 % of L (%)",
                title="Accuracy and coverage (analytic renderer, --poses auto)")
    axes[1].set(xlabel="frames a turn", ylabel="largest forward error (% of L)", title="Largest error")
    axes[1].axhline(1.0, color="k", lw=0.8, ls="--")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("out", type=Path)
    r.add_argument("objects", nargs="+")
    r.add_argument("--resolutions", type=int, nargs="+", default=[50, 30, 60, 100])
    r.add_argument("--frames", type=int, nargs="*", default=[300], help="extra frame counts at the first resolution")
    t = sub.add_parser("table")
    t.add_argument("out", type=Path)
    t.add_argument("--eevee", type=Path)
    a = ap.parse_args(argv)
    if a.cmd == "run":
        run(a.out, a.objects, a.resolutions, a.frames)
    print(table(a.out, getattr(a, "eevee", None)))


if __name__ == "__main__":
    main()
