"""Side-by-side comparison of presets on the same frames (`compare` command, docs/accuracy.md's tables).

Each object is scanned once (the analytic renderer by default, so the workload is fast and
reproducible), then reconstructed with every preset from the same frames on disk.
"""

from __future__ import annotations

from pathlib import Path

from .mesh_io import TriMesh
from .pipeline import reconstruct
from .raycast_render import RaycastSettings
from .report import csv_row, write_csv
from .scan_format import write_json_atomic
from .simulate import simulate_scan

TABLE_COLUMNS = (("forward %", "forward_pct"), ("backward %", "backward_pct"), ("total %", "total_pct"),
                 ("max fwd % L", "max_forward_pct_L"), ("F 0.5 %", "fscore_0_5pct"), ("time s", "reconstruct_s"))


def compare_presets(objects: list[tuple[str, TriMesh]], presets: list[dict], out_dir, capture: dict,
                    settings: RaycastSettings = RaycastSettings(noise=2 / 255), progress_stream=None,
                    table: str = "compare") -> list[dict]:
    """Scan each (name, mesh) with `capture` (a preset) and reconstruct it with every preset.

    Scans already in out_dir/<name>/ are reused; the table goes to out_dir/<table>.md/.csv/.json."""
    out_dir = Path(out_dir)
    rows = []
    for name, mesh in objects:
        obj_dir = out_dir / name
        if not (obj_dir / "scan_00" / "scan.json").exists():
            simulate_scan(mesh, obj_dir, capture, settings, progress_stream=progress_stream, object_name=name)
        for preset in presets:
            report = reconstruct(obj_dir, preset, out_dir=obj_dir / preset["name"], truth_path=obj_dir / "truth.ply",
                                 progress_stream=progress_stream)
            rows.append(csv_row(report))
            if progress_stream is not None:
                r = rows[-1]
                print(f"{name} / {preset['name']}: forward {r['forward_pct']:.2f} %, backward {r['backward_pct']:.2f} %, "
                      f"{r['reconstruct_s']:.1f} s", file=progress_stream, flush=True)
    write_csv(out_dir / f"{table}.csv", rows)
    renderer = {k: v for k, v in settings.__dict__.items() if k != "face_colors"}
    write_json_atomic(out_dir / f"{table}.json", {"capture": capture, "renderer": renderer, "rows": rows})
    (out_dir / f"{table}.md").write_text(markdown_table(rows))
    return rows


def markdown_table(rows: list[dict]) -> str:
    head = "| object | preset | " + " | ".join(c for c, _ in TABLE_COLUMNS) + " |\n"
    head += "|---|---|" + "---|" * len(TABLE_COLUMNS) + "\n"
    body = ""
    for r in rows:
        cells = [f"{r[k]:.2f}" if isinstance(r[k], float) else str(r[k]) for _, k in TABLE_COLUMNS]
        body += f"| {r['object']} | {r['preset']} | " + " | ".join(cells) + " |\n"
    return head + body
