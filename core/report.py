"""report.html: the numbers of report.json, error histograms and an error picture, self-contained."""

from __future__ import annotations

import base64
import html
import io
import os
from pathlib import Path

import numpy as np

from .evaluate import point_to_mesh
from .mesh_io import TriMesh


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    import matplotlib.pyplot as plt
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def _figures(report: dict, truth: TriMesh, mesh: TriMesh) -> list[tuple[str, str]]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    L = report["accuracy"]["longest_axis"]
    tol = report["accuracy"]["threshold"]
    fwd = point_to_mesh(mesh.vertices, truth)
    bwd = point_to_mesh(truth.vertices, mesh)
    figs = []
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.2))
    for ax, d, title in ((axes[0], fwd, "forward: reconstruction -> truth"),
                         (axes[1], bwd, "backward: truth -> reconstruction")):
        ax.hist(100 * d / L, bins=60, color="#4477aa")
        ax.axvline(100 * tol / L, color="#cc3311", label="2 % of L")
        ax.set_xlabel("distance, % of longest axis L")
        ax.set_ylabel("vertices")
        ax.set_yscale("log")
        ax.set_title(title)
        ax.legend()
    figs.append(("Error histograms", _png(fig)))

    # Heat maps: reconstruction coloured by its error, truth coloured by distance to the result.
    fig, axes = plt.subplots(1, 2, figsize=(10, 5))
    vmax = max(float(np.percentile(fwd, 99)), 1e-12)
    for ax, verts, faces, d, title in ((axes[0], mesh.vertices, mesh.faces, fwd, "reconstruction, error"),
                                       (axes[1], truth.vertices, truth.faces, bwd, "ground truth, missed areas")):
        tri = _front_view(ax, verts, faces, d, vmax)
        ax.set_title(title)
    cbar = fig.colorbar(tri, ax=axes, shrink=0.8)
    cbar.set_label(f"distance ({report.get('units', 'm')}); 2 % of L = {tol:.4g}")
    figs.append(("Heat maps (front view, camera side)", _png(fig)))
    return figs


MAX_FIGURE_FACES = 100_000  # above this, the figure draws a depth-sorted sample of vertices instead


def _front_view(ax, verts, faces, d, vmax):
    """Faces drawn back to front as seen from -Y (painter's algorithm), coloured by vertex error;
    large meshes as a depth-sorted vertex scatter (drawing a million polygons takes seconds)."""
    from matplotlib.collections import PolyCollection
    import matplotlib.pyplot as plt
    if len(faces) > MAX_FIGURE_FACES:
        rng = np.random.default_rng(0)
        pick = rng.choice(len(verts), size=min(len(verts), 2 * MAX_FIGURE_FACES), replace=False)
        pick = pick[np.argsort(-verts[pick, 1])]
        sc = ax.scatter(verts[pick, 0], verts[pick, 2], c=d[pick], s=0.5, cmap="turbo", vmin=0, vmax=vmax,
                        linewidths=0, rasterized=True)
        ax.set_aspect("equal")
        ax.axis("off")
        return sc
    tri = verts[faces]
    order = np.argsort(-tri[:, :, 1].mean(axis=1))  # far (large y) first
    polys = tri[order][:, :, [0, 2]]
    vals = d[faces[order]].mean(axis=1)
    coll = PolyCollection(polys, array=vals, cmap=plt.get_cmap("turbo"), edgecolors="none")
    coll.set_clim(0, vmax)
    ax.add_collection(coll)
    ax.set_xlim(verts[:, 0].min(), verts[:, 0].max())
    ax.set_ylim(verts[:, 2].min(), verts[:, 2].max())
    ax.set_aspect("equal")
    ax.axis("off")
    return coll


def _table(rows) -> str:
    body = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(str(v))}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _rig_table(rig: dict) -> str:
    cam, tt = rig["camera"], rig["turntable"]
    rows = [("camera image (px)", f"{cam['image'][0]} x {cam['image'][1]}"),
            ("camera focal length (px)", f"{cam['focal_px'][0]:.1f}; horizontal field of view {cam['horizontal_fov_deg']:.1f} deg"),
            ("camera distance from axis", f"{cam['distance_from_axis']:.4g} {tt['units']}"),
            ("camera height, elevation", f"{cam['height']:.4g} {tt['units']}, looking down {cam['elevation_deg']:.1f} deg"),
            ("lens distortion k1 k2 p1 p2 k3", " ".join(f"{d:.3g}" for d in cam["distortion"]))]
    rows += [(f"laser {la['id']}", f"{la['angle_to_view_deg']:.1f} deg between sheet and camera axis, "
              f"colour {la['color']}, {la['wavelength_nm']:.0f} nm") for la in rig["lasers"]]
    rows += [("turntable", f"radius {tt['radius']:.4g} {tt['units']}, height of scan volume {tt['height']:.4g} "
              f"{tt['units']}, {tt['steps_per_turn']} steps a turn, {tt['laser_off_frames']} laser-off frames")]
    return _table(rows)


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return v


def render_html(report: dict, figures: list[tuple[str, str]]) -> str:
    acc = report.get("accuracy")
    parts = [f"<h1>Turntable Scanner report: {html.escape(str(report.get('object')))}</h1>",
             f"<p>Created {html.escape(report.get('created', ''))}, preset "
             f"<b>{html.escape(str(report['preset']['name']))}</b>.</p>"]
    if acc:
        verdict = "passes" if acc["passes_report_rule"] else "fails"
        parts.append("<h2>Accuracy</h2>")
        parts.append(f"<p>Longest axis L = {acc['longest_axis']:.4g}; threshold 2 % of L = {acc['threshold']:.4g}. "
                     f"The mesh {verdict} the 2020 report's rule (forward &ge; 90 % and no forward distance above 5 % of L).</p>")
        rows = [("forward accuracy %", _fmt(acc["forward_pct"])), ("backward accuracy %", _fmt(acc["backward_pct"])),
                ("total accuracy %", _fmt(acc["total_pct"]))]
        for way in ("forward", "backward"):
            for k in ("mean", "rms", "p95", "max"):
                rows.append((f"{way} {k} (% of L)", _fmt(acc[way].get(f"{k}_pct_L"))))
        if "backward_scannable_pct" in acc:
            rows += [("scannable surface (% of the truth seen by camera and laser in some frame)",
                      _fmt(acc["scannable_fraction_pct"])),
                     ("backward accuracy on the scannable surface %", _fmt(acc["backward_scannable_pct"]))]
        rows += [(k, _fmt(v)) for k, v in acc.items() if k.startswith(("precision", "recall", "fscore", "chamfer"))]
        parts.append(_table(rows))
    reg = report.get("registration")
    if reg:
        parts.append(f"<h2>Registration ({html.escape(str(reg['mode']))})</h2>")
        if reg.get("excluded"):
            parts.append(f"<p style='color:#cc3311'><b>Left out of the merge:</b> {html.escape(', '.join(reg['excluded']))}"
                         " (ambiguous or failed alignment)</p>")
        head = ("pose", "status", "method", "fitness", "RMSE % of L", "rotation error deg", "translation error % of L",
                "median gap to the first pose's cloud (mm; overlap %)", "note")

        def gap(p):
            g = p.get("gap_to_first") or {}
            if g.get("gap_median_mm") is None:
                return "-"
            return f"{g['gap_median_mm']:.3f} ({100 * g['overlap']:.0f} %)"
        body = "".join("<tr>" + "".join(f"<td>{html.escape(str(_fmt(c)))}</td>" for c in (
            p["scan"], p["status"], p.get("method"), p.get("fitness"), p.get("rmse_pct_L"), p.get("rotation_error_deg", "-"),
            p.get("translation_error_pct_L", "-"), gap(p), p.get("message", ""))) + "</tr>" for p in reg["poses"])
        parts.append("<table><tr>" + "".join(f"<th>{h}</th>" for h in head) + f"</tr>{body}</table>")
    else:
        parts.append("<p>No ground truth given: accuracy not measured.</p>")
    for title, png in figures:
        parts.append(f"<h2>{html.escape(title)}</h2><img alt='{html.escape(title)}' src='data:image/png;base64,{png}'>")
    lc = report.get("laser_consistency")
    if lc:
        parts.append("<h2>Two-laser consistency</h2>")
        if lc.get("warning"):
            parts.append(f"<p style='color:#cc3311'><b>Warning:</b> {html.escape(lc['warning'])}</p>")
        else:
            parts.append("<p>The two lasers' surfaces agree (median gap within "
                         f"{lc['warn_ratio']:g} point spacings).</p>")
        parts.append(_table([("lasers", lc["lasers"]), ("points per laser", lc["points"]),
                             ("median nearest-neighbour distance (mm)", _fmt(lc["nn_median_mm"])),
                             ("95th percentile nearest-neighbour distance (mm)", _fmt(lc["nn_p95_mm"])),
                             ("median surface gap along the normal (mm)", _fmt(lc["gap_median_mm"])),
                             ("95th percentile surface gap (mm)", _fmt(lc["gap_p95_mm"])),
                             ("point spacing along a stripe (mm)", _fmt(lc["spacing_mm"])),
                             ("median gap / spacing", _fmt(lc["gap_to_spacing"]))]))
    for sc in report.get("self_calibration") or []:
        parts.append(f"<h2>Two-laser self-calibration ({html.escape(str(sc['scan']))})</h2>")
        colour = "#cc3311" if sc.get("warning") else "#000"
        parts.append(f"<p style='color:{colour}'>{html.escape(sc['reason'])}"
                     + (f"<br><b>Warning:</b> {html.escape(sc['warning'])}" if sc.get("warning") else "") + "</p>")
        if sc.get("planes"):
            rows = [("median gap between the lasers' surfaces before / after (mm)",
                     f"{_fmt(sc.get('gap_median_before_mm'))} / {_fmt(sc.get('gap_median_after_mm', '-'))}")]
            for p in sc["planes"]:
                b, a = p["before"], p["after"]
                rows.append((f"laser {p['laser']}: correction", f"tilt {p['tilt_deg']:.4f} deg, shift "
                             f"{_fmt(p['shift_mm'])} mm"))
                rows.append((f"laser {p['laser']}: plane before (point; normal, {sc['units']})",
                             f"{', '.join(f'{x:.6g}' for x in b['point'])}; {', '.join(f'{x:.6f}' for x in b['normal'])}"))
                rows.append((f"laser {p['laser']}: plane after", f"{', '.join(f'{x:.6g}' for x in a['point'])}; "
                             f"{', '.join(f'{x:.6f}' for x in a['normal'])}"))
            parts.append(_table(rows))
    parts.append("<h2>Points</h2>" + _table(report["points"].items()))
    parts.append("<h2>Stage timings (s)</h2>" + _table(report["timings_s"].items()))
    parts.append("<h2>Scans</h2>" + _table((s["dir"], f"{s['frames']} frames, {s['image'][0]}x{s['image'][1]}, "
                                            f"render {s['render']}") for s in report["scans"]))
    for s in report["scans"]:
        if s.get("rig"):
            parts.append(f"<h2>Rig ({html.escape(s['dir'])})</h2>" + _rig_table(s["rig"]))
    parts.append(f"<h2>Preset {html.escape(str(report['preset']['name']))}: reconstruction settings</h2>"
                 + _table(report["preset"]["reconstruct"].items()))
    for section in ("capture", "rig"):
        if report["preset"].get(section):
            parts.append(f"<h2>Preset: {section} settings</h2>" + _table(report["preset"][section].items()))
    parts.append("<h2>Machine</h2>" + _table(report["machine"].items()))
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse}"
             "th,td{border:1px solid #ccc;padding:2px 8px;text-align:left}img{max-width:100%}")
    return f"<!doctype html><html><head><meta charset='utf-8'><title>Scan report</title><style>{style}</style></head><body>{''.join(parts)}</body></html>\n"


CSV_COLUMNS = ("object", "preset", "detector", "mesher", "forward_pct", "backward_pct", "total_pct", "passes_report_rule",
               "max_forward_pct_L", "mean_forward_pct_L", "fscore_0_5pct", "fscore_1pct", "chamfer",
               "points", "mesh_vertices", "mesh_faces", "reconstruct_s")


def csv_row(report: dict) -> dict:
    """One row of the verification table (like the 2020 report's verification CSV)."""
    acc = report.get("accuracy") or {}
    fwd = acc.get("forward", {})
    return {
        "object": report.get("object"), "preset": report["preset"]["name"],
        "detector": report["preset"]["reconstruct"].get("detector"), "mesher": report["preset"]["reconstruct"].get("mesher"),
        "forward_pct": acc.get("forward_pct"), "backward_pct": acc.get("backward_pct"),
        "total_pct": acc.get("total_pct"), "passes_report_rule": acc.get("passes_report_rule"),
        "max_forward_pct_L": fwd.get("max_pct_L"), "mean_forward_pct_L": fwd.get("mean_pct_L"),
        "fscore_0_5pct": acc.get("fscore_0_5pct"), "fscore_1pct": acc.get("fscore_1pct"),
        "chamfer": acc.get("chamfer"), "points": report["points"].get("after_cluster_filter"),
        "mesh_vertices": report["mesh"]["vertices"], "mesh_faces": report["mesh"]["faces"],
        "reconstruct_s": report["timings_s"].get("reconstruct_total"),
    }


def write_csv(path, rows: list[dict], append: bool = False) -> Path:
    """Write rows (dicts with CSV_COLUMNS); with append, add to an existing file (header once)."""
    import csv
    path = Path(path)
    new = not (append and path.exists())
    with open(path, "w" if new else "a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_COLUMNS, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerows(rows)
    return path


def write_report(report: dict, out_dir, truth: TriMesh | None = None, mesh: TriMesh | None = None,
                 pictures: list[tuple[str, Path]] = ()) -> Path:
    """report.html: figures computed here, plus `pictures` (title, PNG file) made elsewhere, such as
    the Blender-rendered heat map."""
    figures = [(title, base64.b64encode(Path(png).read_bytes()).decode()) for title, png in pictures]
    if report.get("accuracy") and truth is not None:
        figures += _figures(report, truth, mesh)
    path = Path(out_dir) / "report.html"
    tmp = path.with_name(f".report.tmp{os.getpid()}.html")
    tmp.write_text(render_html(report, figures))
    os.replace(tmp, path)
    return path
