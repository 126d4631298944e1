"""Batch scans: a folder or a list of meshes, one result folder per object, and a summary.

A failing object does not stop the batch: its row in the summary says why it failed. The summary
(`summary.json`, `summary.csv`, `summary.md` in the output directory) is rewritten atomically after
every object, so an interrupted batch leaves the rows of the objects it finished.
"""

from __future__ import annotations

import csv
import io
import os
import time
from pathlib import Path

from .errors import InputError
from .mesh_io import MESH_SUFFIXES
from .scan_format import write_json_atomic
from .validate import flag_reasons

SUMMARY_COLUMNS = ("object", "input", "status", "reason", "forward_pct", "backward_pct", "total_pct",
                   "max_forward_pct_L", "fscore_0_5pct", "mesh_faces", "result", "seconds")


def list_objects(specs: list[str]) -> tuple[list[tuple[str, str]], list[Path], bool]:
    """(name, mesh spec) per object, the input folders, and whether this is a batch (a folder, or more
    than one mesh). A folder contributes its mesh files (not its subfolders), sorted by name; names
    are the file stems, with the suffix added where two files share a stem."""
    items, folders = [], []
    for spec in specs:
        p = Path(spec)
        if p.is_dir():
            files = sorted(f for f in p.iterdir()
                           if f.is_file() and f.suffix.lower() in MESH_SUFFIXES and not f.name.startswith("."))
            if not files:
                raise InputError(f"no mesh files in this folder; expected files ending in {', '.join(MESH_SUFFIXES)}", p)
            folders.append(p)
            items += [str(f) for f in files]
        else:
            items.append(spec)
    stems = [("suzanne" if s.lower() == "suzanne" else Path(s).stem) for s in items]
    names = [f"{st}_{Path(s).suffix.lstrip('.').lower()}" if stems.count(st) > 1 else st for st, s in zip(stems, items)]
    unique_names(names, "MESH")
    return list(zip(names, items)), folders, bool(folders) or len(items) > 1


def list_results(dirs) -> tuple[list[tuple[str, str]], bool, Path | None]:
    """`reconstruct DIR...`: (name, directory) per object, whether this is a batch (several DIRs, or
    a folder of result directories such as a scan batch's --out), and that folder when it is the
    only input (a batch reconstructed in place writes its summary there). A DIR holding a scan
    (scan.json or scan_NN/) is one object, named after it."""
    from .scan_format import find_scans
    items, home = [], None
    for d in map(Path, dirs):
        try:
            find_scans(d)
            items.append((d.name, str(d)))
            continue
        except InputError:
            subs = sorted(p for p in d.iterdir() if p.is_dir() and not p.name.startswith(".")) if d.is_dir() else []
            found = [p for p in subs if _holds_scan(p)]
            if not found:
                raise
        items += [(p.name, str(p)) for p in found]
        home = d if len(dirs) == 1 else None
    unique_names([n for n, _ in items], "DIR")
    return items, len(items) > 1 or home is not None, home


def _holds_scan(d: Path) -> bool:
    from .scan_format import SCAN_JSON
    return (d / SCAN_JSON).exists() or any(d.glob(f"scan_*/{SCAN_JSON}"))


def unique_names(names: list[str], what: str) -> None:
    """An input error when two inputs make the same object name (their result folders would clash)."""
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError(f"the same object is given twice: {dup}; expected each once", None, what)


def run_batch(objects: list[tuple[str, str]], out_dir, scan_one, stream=None) -> list[dict]:
    """scan_one(spec, object_out_dir) -> report, for every object; keeps going past failures."""
    out_dir = Path(out_dir)
    rows = []
    for i, (name, spec) in enumerate(objects):
        if stream is not None:
            print(f"object {i + 1}/{len(objects)}: {name} ({spec})", file=stream, flush=True)
        t0 = time.perf_counter()
        report, reason = None, None
        try:
            report = scan_one(spec, out_dir / name)
        except InputError as exc:
            reason = f"input error: {exc}"
        except (KeyboardInterrupt, SystemExit):
            raise
        except Exception as exc:  # one object's internal error must not stop a night's batch
            reason = f"internal error: {type(exc).__name__}: {exc}"
        rows.append(result_row(name, spec, report, reason, time.perf_counter() - t0))
        if stream is not None:
            print(row_line(rows[-1]), file=stream, flush=True)
        write_summary(rows, out_dir)
    return rows


def result_row(name: str, spec: str, report: dict | None, reason: str | None, seconds: float) -> dict:
    """One object's summary row: failed with `reason`, else ok or flagged from its report."""
    row = {"object": name, "input": spec, "result": name}
    if reason is not None:
        row.update(status="failed", reason=reason)
    else:
        reasons = flag_reasons(report)
        row.update(status="flagged" if reasons else "ok", reason="; ".join(reasons), **_numbers(report))
    row["seconds"] = round(seconds, 2)
    return row


def row_line(row: dict) -> str:
    return f"object {row['object']}: {row['status']}{': ' + row['reason'] if row['reason'] else ''}"


def _numbers(report: dict) -> dict:
    acc = report.get("accuracy") or {}
    return {"forward_pct": acc.get("forward_pct"), "backward_pct": acc.get("backward_pct"),
            "total_pct": acc.get("total_pct"), "max_forward_pct_L": (acc.get("forward") or {}).get("max_pct_L"),
            "fscore_0_5pct": acc.get("fscore_0_5pct"), "mesh_faces": (report.get("mesh") or {}).get("faces")}


def summary_markdown(rows: list[dict]) -> str:
    head = ["object", "status", "forward %", "backward %", "max fwd % L", "F 0.5 %", "reason"]
    keys = ["object", "status", "forward_pct", "backward_pct", "max_forward_pct_L", "fscore_0_5pct", "reason"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [f"{r.get(k):.2f}" if isinstance(r.get(k), float) else str(r.get(k) if r.get(k) is not None else "")
                 for k in keys]
        lines.append("| " + " | ".join(c.replace("|", "/").replace("\n", " ") for c in cells) + " |")
    return "\n".join(lines) + "\n"


def write_summary(rows: list[dict], out_dir) -> None:
    """summary.json, summary.csv and summary.md, each written atomically."""
    out_dir = Path(out_dir)
    counts = {s: sum(r["status"] == s for r in rows) for s in ("ok", "flagged", "failed")}
    write_json_atomic(out_dir / "summary.json", {"objects": len(rows), **counts, "rows": rows})
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=SUMMARY_COLUMNS, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    _write_text_atomic(out_dir / "summary.csv", buf.getvalue())
    _write_text_atomic(out_dir / "summary.md", summary_markdown(rows))


def _write_text_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)
