"""docs/multipose.md's table from the report.json files under a directory (`make poses`).

Usage: python tools/poses_table.py out/poses  -> prints the table and writes out/poses/poses.md

Each later pose shows its label and registration status (`symmetric N`: ok, N equivalent
alignments; the rotation error is then against the nearest equivalent of the truth). `exit` is the
scan's exit code, from NAME/exit_code where `make poses` wrote it (3: flagged, with why).
"""

import json
import sys
from pathlib import Path

COLUMNS = ("object", "poses (registration)", "forward %", "max fwd % L", "backward %", "scannable %",
           "backward on scannable %", "max rotation error deg", "max translation error % L", "exit", "reconstruct s")


def pose_label(scan: dict, pose: dict) -> str:
    label = (scan.get("pose") or {}).get("label", "?")
    status = pose["status"]
    if status == "ok" and pose.get("symmetry"):
        status = f"ok, symmetric {pose['symmetry']['equivalent']}"
    return f"{label} ({status})"


def scannable_cell(acc: dict) -> str:
    """Backward on the scannable surface (the object's parts), and with the truth's floating
    fragments counted too where it has some (evaluate.object_parts)."""
    cell = f"{acc.get('backward_scannable_pct', float('nan')):.2f}"
    frag = acc.get("truth_fragments")
    if frag:
        cell += f" ({frag['backward_scannable_with_fragments_pct']:.2f} with its {frag['fragments']} fragments)"
    return cell


def row(report: dict, exit_code: str = "-") -> list:
    acc, reg = report["accuracy"], report.get("registration") or {"poses": []}
    later = [p for p in reg["poses"] if p["status"] != "reference"]
    labels = ", ".join(pose_label(s, p) for s, p in zip(report["scans"][1:], later)) or "1 pose"
    worst = lambda k: max((p.get(k, float("nan")) for p in later), default=0.0)  # noqa: E731
    return [report["object"], labels, f"{acc['forward_pct']:.2f}", f"{acc['forward']['max_pct_L']:.3f}",
            f"{acc['backward_pct']:.2f}", f"{acc.get('scannable_fraction_pct', float('nan')):.2f}",
            scannable_cell(acc), f"{worst('rotation_error_deg'):.3f}",
            f"{worst('translation_error_pct_L'):.4f}", exit_code, f"{report['timings_s']['reconstruct_total']:.1f}"]


def main(root: str) -> None:
    reports = sorted(Path(root).glob("*/report.json"))
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for p in reports:
        code = p.parent / "exit_code"
        lines.append("| " + " | ".join(row(json.loads(p.read_text()),
                                            code.read_text().strip() if code.exists() else "-")) + " |")
    text = "\n".join(lines) + "\n"
    (Path(root) / "poses.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "out/poses")
