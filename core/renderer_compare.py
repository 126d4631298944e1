"""Two renderers of the same rig, compared frame by frame (`compare-renderers`, docs/accuracy.md's table).

Given two scan directories with the same geometry and turntable angles (Eevee's frames and the
analytic renderer's, core.raycast_render), every frame is detected with the same settings and
triangulated; then, per frame:

- stripe centres: each stripe point of one is paired with the nearest stripe point of the other
  in the same image row (within `match_px`); the difference of their u, in pixels;
- rows where only one of them found a stripe (or a stripe with no partner within `match_px`);
- cloud distance: each point's distance to the nearest point of the other's cloud of the same
  frame, in % of L (the longest axis of the ground truth's bounding box).

All of it is vectorised over the frames: one sorted key per (frame, row, u), one KD-tree whose
frames are set far apart. bpy-free.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .detect import StripePoints

PERCENTILES = (50, 95, 99)


@dataclass(frozen=True)
class FrameStripes:
    """The stripe points of many frames, flattened: frame index, image row, u (px), and their
    triangulated object-frame points (NaN where the ray missed the plane or left the volume)."""

    frame: np.ndarray
    row: np.ndarray
    u: np.ndarray
    points: np.ndarray

    def __len__(self):
        return int(self.frame.size)

    @staticmethod
    def join(per_frame: list[tuple[int, StripePoints, np.ndarray]]) -> "FrameStripes":
        """From (frame index, stripe points, their 3-D points (n, 3)) per frame."""
        if not per_frame:
            return FrameStripes(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)))
        return FrameStripes(np.concatenate([np.full(len(s), i, np.int64) for i, s, _ in per_frame]),
                            np.concatenate([np.asarray(s.rows, np.int64) for _, s, _ in per_frame]),
                            np.concatenate([np.asarray(s.u, float) for _, s, _ in per_frame]),
                            np.concatenate([np.asarray(p, float).reshape(-1, 3) for _, _, p in per_frame]))


def _row_keys(s: FrameStripes, height: int, stride: float) -> np.ndarray:
    return (s.frame * (height + 1) + s.row) * stride + s.u


def match_rows(a: FrameStripes, b: FrameStripes, height: int, width: int, match_px: float = 3.0):
    """For each point of `a`, the index of the nearest point of `b` in the same frame and row
    within match_px (-1 where none)."""
    stride = width + 4 * match_px + 8  # keys of one row never reach the next row's
    ka, kb = _row_keys(a, height, stride), _row_keys(b, height, stride)
    order = np.argsort(kb, kind="stable")
    kb_sorted = kb[order]
    out = np.full(len(a), -1, np.int64)
    if len(b) == 0 or len(a) == 0:
        return out
    pos = np.searchsorted(kb_sorted, ka)
    best = np.full(len(a), np.inf)
    for cand in (pos - 1, pos):
        ok = (cand >= 0) & (cand < kb_sorted.size)
        c = np.clip(cand, 0, kb_sorted.size - 1)
        d = np.where(ok, np.abs(kb_sorted[c] - ka), np.inf)
        better = d < best
        best[better], out[better] = d[better], order[c[better]]
    out[best > match_px] = -1
    return out


def nearest_distance(a: FrameStripes, b: FrameStripes) -> np.ndarray:
    """Each point of `a`'s distance to the nearest point of `b` of the same frame (inf where that
    frame of `b` has no point; NaN where `a`'s point is NaN). One KD-tree: frames set far apart."""
    from scipy.spatial import cKDTree
    out = np.full(len(a), np.nan)
    okb = np.isfinite(b.points).all(axis=1)
    oka = np.isfinite(a.points).all(axis=1)
    if not okb.any() or not oka.any():
        out[oka] = np.inf
        return out
    pb = b.points[okb]
    span = float(np.ptp(np.vstack([pb, a.points[oka]]), axis=0).max()) + 1.0
    gap = 10.0 * span  # farther than any two points of one frame
    tree = cKDTree(pb + np.outer(b.frame[okb] * gap, [1.0, 0.0, 0.0]))
    d, _ = tree.query(a.points[oka] + np.outer(a.frame[oka] * gap, [1.0, 0.0, 0.0]),
                      distance_upper_bound=0.5 * gap)
    out[oka] = d  # inf: no point of b in that frame
    return out


def _stats(x: np.ndarray, scale: float = 1.0, digits: int = 4) -> dict:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"n": 0, "median": None, "p95": None, "p99": None, "max": None}
    q = np.percentile(x, PERCENTILES) * scale
    return {"n": int(x.size), "median": round(float(q[0]), digits), "p95": round(float(q[1]), digits),
            "p99": round(float(q[2]), digits), "max": round(float(x.max() * scale), digits)}


def compare_stripes(a: FrameStripes, b: FrameStripes, height: int, width: int, length: float,
                    match_px: float = 3.0) -> dict:
    """The comparison of renderer `a` against renderer `b` (both FrameStripes of the same frames):
    stripe-centre difference (px, a - b, rows in both), rows found by one only, cloud distance in %
    of `length` both ways, per frame and over all frames; plus the arrays behind them (`_arrays`)
    for picking the worst rows."""
    ia = match_rows(a, b, height, width, match_px)
    ib = match_rows(b, a, height, width, match_px)
    both = ia >= 0
    du = a.u[both] - b.u[ia[both]]
    dist_ab = nearest_distance(a, b)
    dist_ba = nearest_distance(b, a)
    pct = 100.0 / length
    frames = np.union1d(a.frame, b.frame)
    rows_a = np.unique(a.frame * (height + 1) + a.row)
    rows_b = np.unique(b.frame * (height + 1) + b.row)
    only_rows_a = np.setdiff1d(rows_a, rows_b)
    only_rows_b = np.setdiff1d(rows_b, rows_a)
    per_frame = []
    for f in frames:  # bookkeeping per frame; the math above is over all frames at once
        ma, mb = a.frame == f, b.frame == f
        sel = both & ma
        per_frame.append({
            "frame": int(f), "points_a": int(ma.sum()), "points_b": int(mb.sum()), "matched": int(sel.sum()),
            "unmatched_a": int((ma & ~both).sum()), "unmatched_b": int((mb & (ib < 0)).sum()),
            "rows_only_a": int((only_rows_a // (height + 1) == f).sum()),
            "rows_only_b": int((only_rows_b // (height + 1) == f).sum()),
            "du_px": _stats(np.abs(a.u[sel] - b.u[ia[sel]])),
            "dist_a_to_b_pct_L": _stats(dist_ab[ma], pct), "dist_b_to_a_pct_L": _stats(dist_ba[mb], pct)})
    absdu = np.abs(du)
    summary = {
        "frames": int(frames.size), "points_a": len(a), "points_b": len(b), "matched": int(both.sum()),
        "unmatched_a": int((~both).sum()), "unmatched_b": int((ib < 0).sum()),
        "rows_a": int(rows_a.size), "rows_b": int(rows_b.size),
        "rows_only_a": int(only_rows_a.size), "rows_only_b": int(only_rows_b.size),
        "du_px": {**_stats(absdu), "mean_signed": round(float(du.mean()), 4) if du.size else None,
                  "rms": round(float(np.sqrt(np.mean(du ** 2))), 4) if du.size else None},
        "dist_a_to_b_pct_L": _stats(dist_ab, pct), "dist_b_to_a_pct_L": _stats(dist_ba, pct),
        "length_L": float(length), "match_px": float(match_px)}
    return {"summary": summary, "per_frame": per_frame,
            "_arrays": {"match_a": ia, "du": a.u - np.where(both, b.u[np.maximum(ia, 0)], np.nan),
                        "dist_a_to_b": dist_ab, "dist_b_to_a": dist_ba}}


def worst_points(a: FrameStripes, result: dict, n: int = 8, min_row_gap: int = 6) -> list[dict]:
    """The n points of `a` farthest from `b`'s cloud (at most one per frame and min_row_gap rows),
    as (frame, row, u, distance in % of L, u of b's partner or None), for looking at the frames."""
    d = np.nan_to_num(result["_arrays"]["dist_a_to_b"], nan=-1.0, posinf=np.finfo(float).max)
    pct = 100.0 / result["summary"]["length_L"]
    match, du = result["_arrays"]["match_a"], result["_arrays"]["du"]
    out: list[dict] = []
    for i in np.argsort(-d, kind="stable"):
        if len(out) >= n or d[i] < 0:
            break
        if any(o["frame"] == a.frame[i] and abs(o["row"] - a.row[i]) < min_row_gap for o in out):
            continue
        out.append({"frame": int(a.frame[i]), "row": int(a.row[i]), "u": round(float(a.u[i]), 3),
                    "dist_pct_L": None if d[i] >= np.finfo(float).max else round(float(d[i] * pct), 4),
                    "u_other": None if match[i] < 0 else round(float(a.u[i] - du[i]), 3)})
    return out


def side_by_side(img_a: np.ndarray, img_b: np.ndarray, row: int, u: float, half_h: int = 12, half_w: int = 40,
                 zoom: int = 6) -> np.ndarray:
    """An 8-bit RGB picture of the two frames around (row, u): a's crop left, b's right, each
    zoomed `zoom` times (nearest), linear light shown through sRGB, the row marked by ticks."""
    from .images import linear_to_srgb
    h, w = img_a.shape[:2]
    r0, r1 = max(0, row - half_h), min(h, row + half_h + 1)
    c0 = int(np.clip(round(u) - half_w, 0, max(0, w - 2 * half_w - 1)))
    c1 = min(w, c0 + 2 * half_w + 1)
    tiles = []
    for img in (img_a, img_b):
        crop = np.clip(np.asarray(img[r0:r1, c0:c1, :3], float), 0, 1)
        crop = np.round(255 * linear_to_srgb(crop)).astype(np.uint8)
        crop = np.repeat(np.repeat(crop, zoom, 0), zoom, 1)
        y = (row - r0) * zoom + zoom // 2
        crop[y, :zoom] = crop[y, -zoom:] = (0, 255, 0)  # the row, at both edges
        tiles.append(crop)
    sep = np.full((tiles[0].shape[0], zoom, 3), 255, np.uint8)
    return np.concatenate([tiles[0], sep, tiles[1]], axis=1)


def markdown_table(rows: list[dict], names=("a", "b")) -> str:
    """One line per object: points, rows found by one only, |stripe-centre difference| (px), cloud
    distance a to b (% of L), and each cloud's 99th percentile distance to the truth when known."""
    a, b = names
    head = (f"| object | frames | points {a} / {b} | rows only {a} / {b} | unpaired {a} / {b} | |du| median px | "
            f"|du| p99 px | mean du px | dist median % L | p95 % L | p99 % L | max % L | truth p99 {a} / {b} % L |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|---|---|\n")

    def f(x, digits):
        return "-" if x is None else f"{x:.{digits}f}"

    body = ""
    for r in rows:
        s = r["summary"]
        d, du = s["dist_a_to_b_pct_L"], s["du_px"]
        ta, tb = s.get("truth_a_pct_L", {}).get("p99"), s.get("truth_b_pct_L", {}).get("p99")
        body += (f"| {r['object']} | {s['frames']} | {s['points_a']} / {s['points_b']} | {s['rows_only_a']} / "
                 f"{s['rows_only_b']} | {s['unmatched_a']} / {s['unmatched_b']} | {f(du['median'], 3)} | "
                 f"{f(du['p99'], 3)} | {f(du['mean_signed'], 3)} | {f(d['median'], 3)} | {f(d['p95'], 3)} | "
                 f"{f(d['p99'], 3)} | {f(d['max'], 2)} | {f(ta, 3)} / {f(tb, 3)} |\n")
    return head + body


def scan_stripes(scan_dir, settings: dict) -> tuple[FrameStripes, "object"]:
    """Detect and triangulate every laser frame of a scan directory (settings: a preset's reconstruct
    section, as a single pose's reconstruction uses them); the points stay in the turntable's
    object frame, NaN where they fall outside the working volume (as CloudBuilder drops them)."""
    from .cloud_builder import CloudBuilder
    from .scan_format import load_scan
    from .triangulate import inside_volume, triangulate
    scan = load_scan(scan_dir)
    builder = CloudBuilder(scan, settings)
    per_frame = []
    for fr in scan.frames:
        sp = builder.detect(fr, builder.load(fr))
        pts = np.full((len(sp), 3), np.nan)
        if len(sp):
            p, ok, _ = triangulate(sp.u, sp.rows + 0.5, fr.angle_deg, scan.camera, scan.laser(fr.laser_id),
                                   scan.turntable)
            inside = inside_volume(p, scan.turntable, builder.floor)
            q = np.full((int(ok.sum()), 3), np.nan)
            q[inside] = p[inside]
            pts[ok] = q
        per_frame.append((fr.index, sp, pts))
    return FrameStripes.join(per_frame), scan


def same_rig(scan_a, scan_b, tol: float = 1e-6) -> list[str]:
    """What differs between two scans' geometry and angles (empty when they are the same rig)."""
    problems = []
    ca, cb = scan_a.camera, scan_b.camera
    if (ca.width, ca.height) != (cb.width, cb.height):
        problems.append(f"image size {ca.width}x{ca.height} vs {cb.width}x{cb.height}")
    scale = float(np.linalg.norm(ca.center)) or 1.0
    for name, x, y in (("camera intrinsics", [ca.fx, ca.fy, ca.cx, ca.cy], [cb.fx, cb.fy, cb.cx, cb.cy]),
                       ("camera pose", ca.cam_to_table, cb.cam_to_table),
                       ("laser point", scan_a.laser(0).point, scan_b.laser(0).point),
                       ("laser normal", scan_a.laser(0).normal, scan_b.laser(0).normal)):
        if not np.allclose(np.asarray(x, float), np.asarray(y, float), atol=tol * scale, rtol=tol):
            problems.append(name)
    fa = [round(f.angle_deg, 6) for f in scan_a.frames]
    fb = [round(f.angle_deg, 6) for f in scan_b.frames]
    if fa != fb:
        problems.append("turntable angles")
    return problems


def compare_scans(dir_a, dir_b, settings: dict, truth_path=None, match_px: float = 3.0) -> dict:
    """compare_stripes of two scan directories of the same rig (checked), L from the truth mesh
    (default: the scan's truth.ply)."""
    from .errors import InputError
    from .mesh_io import read_mesh
    a, scan_a = scan_stripes(dir_a, settings)
    b, scan_b = scan_stripes(dir_b, settings)
    problems = same_rig(scan_a, scan_b)
    if problems:
        raise InputError(f"the two scans are not the same rig: {', '.join(problems)} differ", str(dir_b))
    truth = read_mesh(Path(truth_path) if truth_path else Path(dir_a) / ".." / "truth.ply")
    length = float(np.ptp(truth.vertices, axis=0).max())
    cam = scan_a.camera
    out = compare_stripes(a, b, cam.height, cam.width, length, match_px)
    out["summary"].update(truth_distances(a, b, truth, length, out["_arrays"]["match_a"]))
    out["stripes"] = (a, b)
    return out


def truth_distances(a: FrameStripes, b: FrameStripes, truth, length: float, match_a: np.ndarray) -> dict:
    """Each cloud's distance to the ground truth (% of L; the truth in the scans' object frame, as
    pose 0's truth.ply is): which of the two renderers a disagreement comes from. For a's points
    with no partner in b, separately (what only a sees: a true surface, or light where b has none)."""
    from .evaluate import point_to_mesh
    pct = 100.0 / length
    out = {}
    for name, s, sel in (("a", a, slice(None)), ("b", b, slice(None)), ("a_unmatched", a, match_a < 0)):
        p = s.points[sel]
        p = p[np.isfinite(p).all(axis=1)]
        out[f"truth_{name}_pct_L"] = _stats(point_to_mesh(p, truth) if len(p) else np.zeros(0), pct)
    return out
