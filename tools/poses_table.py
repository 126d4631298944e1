"""The README's multi-pose table from the report.json files under a directory (`make poses`).

Usage: python tools/poses_table.py out/poses  -> prints the table and writes out/poses/poses.md
"""

import json
import sys
from pathlib import Path

COLUMNS = ("object", "poses", "forward %", "max fwd % L", "backward %", "scannable %", "backward on scannable %",
           "max rotation error deg", "max translation error % L", "register s", "reconstruct s")


def row(report: dict) -> list:
    acc, reg = report["accuracy"], report.get("registration") or {"poses": []}
    later = [p for p in reg["poses"] if p["status"] != "reference"]
    labels = ", ".join(f"{(s.get('pose') or {}).get('label', '?')} ({p['status']})"
                       for s, p in zip(report["scans"][1:], later)) or "1 pose"
    worst = lambda k: max((p.get(k, float("nan")) for p in later), default=0.0)  # noqa: E731
    return [report["object"], labels, f"{acc['forward_pct']:.2f}", f"{acc['forward']['max_pct_L']:.3f}",
            f"{acc['backward_pct']:.2f}", f"{acc.get('scannable_fraction_pct', float('nan')):.2f}",
            f"{acc.get('backward_scannable_pct', float('nan')):.2f}", f"{worst('rotation_error_deg'):.3f}",
            f"{worst('translation_error_pct_L'):.4f}", f"{report['timings_s'].get('register', 0.0):.1f}",
            f"{report['timings_s']['reconstruct_total']:.1f}"]


def main(root: str) -> None:
    reports = sorted(Path(root).glob("*/report.json"))
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(row(json.loads(p.read_text()))) + " |" for p in reports]
    text = "\n".join(lines) + "\n"
    (Path(root) / "poses.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "out/poses")
