#!/usr/bin/env python3
"""Where a multi-pose result misses its scannable surface, and what the clean-up did to the raw
stripe points there: a picture (docs/multipose.md: the bird bath's foot).

    python tools/missed_coverage.py SCAN_DIR RESULT_DIR [--below MM] [--out PNG]

SCAN_DIR holds the poses' frames (scan_00, scan_01, ... with their truth poses, as `make poses`
or `scan --no-reconstruct` writes them), RESULT_DIR its reconstruction (report.json, mesh.ply).
The truth's vertices under `--below` (height in the first pose's frame, the truth's units) are
unwrapped about the vertical through their centre (angle against radius): scannable ones the mesh
measures in grey, missed ones (backward distance over 2 % of L) in red, or purple where they lie on
one of the truth's floating fragments (core.evaluate.object_parts: scan debris); then, for every later pose,
its raw points there (the frames read again and cleaned by core.cleanup with the result's
settings), coloured by what the filters did (the density filter, with the statistical one where a
preset sets it; then the cluster filter), with their median distance to the truth.
"""

import argparse
import json
from pathlib import Path

import numpy as np

from turntable_scanner.core import multipose as mp
from turntable_scanner.core.cleanup import clean_cloud, filter_raw
from turntable_scanner.core.evaluate import distances, object_parts, point_to_mesh
from turntable_scanner.core.mesh_io import read_mesh
from turntable_scanner.core.scan_format import find_scans, load_scan
from turntable_scanner.core.scannable import scannable
from turntable_scanner.core.validate import check_frames

MISSED_PCT_L = 2.0  # as evaluate's backward coverage


def kept_of(raw, part) -> np.ndarray:
    """Per point of `raw`, whether the cloud `part` (a subset of it: a clean-up's output) holds it."""
    def key(points):
        return np.ascontiguousarray(points, np.float64).view(np.dtype((np.void, 24))).ravel()
    return np.isin(key(raw.points), key(part.points))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scan_dir", type=Path)
    ap.add_argument("result_dir", type=Path)
    ap.add_argument("--below", type=float, default=30.0, help="height limit of the part shown (truth units)")
    ap.add_argument("--out", type=Path, default=Path("missed_coverage.png"))
    a = ap.parse_args()
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dirs = find_scans(a.scan_dir)
    scans = [load_scan(d) for d in dirs]
    report = json.loads((a.result_dir / "report.json").read_text())
    settings = report["preset"]["reconstruct"]
    truth, mesh = read_mesh(report["truth"]), read_mesh(a.result_dir / "mesh.ply")
    L = truth.longest_axis
    seen = scannable(truth, scans)
    _, backward = distances(truth, mesh)
    v = truth.vertices
    low = v[:, 2] < a.below
    centre = v[low].mean(axis=0)
    missed = low & seen & (backward > MISSED_PCT_L / 100.0 * L)

    def unwrap(p):
        return (np.degrees(np.arctan2(p[:, 1] - centre[1], p[:, 0] - centre[0])),
                np.hypot(p[:, 0] - centre[0], p[:, 1] - centre[1]))

    fig, axes = plt.subplots(len(dirs), 1, figsize=(16, 4.3 * len(dirs)), squeeze=False)
    axes = axes[:, 0]
    part = object_parts(truth)[0]  # the truth's floating fragments (scan debris) apart
    axes[0].scatter(*unwrap(v[low & seen & ~missed]), s=3, c="0.8", label="scannable, measured")
    axes[0].scatter(*unwrap(v[missed & part]), s=8, c="red", label=f"scannable, missed, on the object ({(missed & part).sum()})")
    axes[0].scatter(*unwrap(v[missed & ~part]), s=8, c="purple",
                    label=f"scannable, missed, on a floating fragment ({(missed & ~part).sum()})")
    axes[0].set_title(f"{report.get('object', '')}: truth vertices under {a.below:g} (angle about the axis, radius)")
    for ax, d, scan in zip(axes[1:], dirs[1:], scans[1:]):
        _, raw = mp._read_pose(d, scan, settings, check_frames(scan))
        to_truth = np.linalg.inv(np.asarray(scan.truth["pose"], float))
        x = raw.points @ to_truth[:3, :3].T + to_truth[:3, 3]
        # the clean-up itself, then the same without its cluster filter: which raw points each kept
        cleaned, _, scale, link = filter_raw(raw, scan, settings, int(settings.get("image_skip", 1)))
        dense = kept_of(raw, clean_cloud(raw, {**settings, "cluster_min_fraction": 0.0}, scale, link)[0])
        kept = kept_of(raw, cleaned)
        here = x[:, 2] < a.below
        err = point_to_mesh(x[here], truth) / L * 100
        fate = np.where(~dense[here], 1, np.where(~kept[here], 2, 0))
        for k, colour, label in ((0, "tab:blue", "kept"), (1, "tab:orange", "density filter drops"),
                                 (2, "tab:green", "cluster filter drops")):
            s = fate == k
            med = f"{np.median(err[s]):.3f}" if s.any() else "-"
            ax.scatter(*unwrap(x[here][s]), s=2 if k == 0 else 6, c=colour, label=f"{label} ({s.sum()}, {med} % of L off)")
        ax.scatter(*unwrap(v[missed]), s=12, facecolors="none", edgecolors="red", label="missed vertices")
        ax.set_title(f"{d.name} ({(scan.source or {}).get('pose', {}).get('label', '?')}): raw points there")
    for ax in axes:
        ax.set_xlim(-180, 180)
        ax.set_xlabel("angle about the axis, degrees")
        ax.set_ylabel("radius")
        ax.legend(markerscale=3, fontsize=8, loc="lower left")
    plt.tight_layout()
    plt.savefig(a.out, dpi=70)
    print(a.out)


if __name__ == "__main__":
    main()
