"""report.html: the numbers of report.json, error histograms and an error picture, self-contained."""

from __future__ import annotations

import base64
import html
import io
import os
from pathlib import Path

import numpy as np

from .evaluate import distances
from .mesh_io import TriMesh


def _figures(report: dict, truth: TriMesh, mesh: TriMesh, dist=None) -> list[tuple[str, str]]:
    """(title, HTML) of the error histograms (inline SVG) and the front-view heat maps (PNG). Drawn
    without pyplot: its import and a figure of 200k faces took 10-25 s a report on 2 cores (the
    largest part of a small scan's wait, and of the test suite's). `dist`: evaluate.distances(truth,
    mesh) when the caller has them."""
    L = report["accuracy"]["longest_axis"]
    tol = report["accuracy"]["threshold"]
    fwd, bwd = dist if dist is not None else distances(truth, mesh)
    hist = "".join(_histogram_svg(100 * d / L, 100 * tol / L, title) for d, title in (
        (fwd, "forward: reconstruction -> truth"), (bwd, "backward: truth -> reconstruction")))
    vmax = max(float(np.percentile(fwd, 99)), 1e-12)
    maps = "".join(f"<figure style='display:inline-block;margin:0 1em'><img alt='{html.escape(t)}' "
                   f"src='data:image/png;base64,{_png(front_view(v, f, d, vmax))}'><figcaption>{html.escape(t)}</figcaption></figure>"
                   for v, f, d, t in ((mesh.vertices, mesh.faces, fwd, "reconstruction, error"),
                                      (truth.vertices, truth.faces, bwd, "ground truth, missed areas")))
    legend = (f"<p>Colour: distance, 0 <span style='display:inline-block;width:240px;height:12px;background:"
              f"linear-gradient(to right,{','.join(_css(c) for c in _colours(np.linspace(0, 1, 9)))})'></span> "
              f"{vmax:.4g} {html.escape(str(report.get('units', 'm')))} and more (the forward error's 99th percentile); "
              f"2 % of L = {tol:.4g}</p>")
    return [("Error histograms", hist), ("Heat maps (front view, camera side)", maps + legend)]


def _colours(x: np.ndarray) -> np.ndarray:
    """RGB in 0..1 of values in 0..1 on the turbo colour map."""
    from matplotlib import colormaps  # the colour map only (matplotlib.pyplot is not imported)
    return colormaps["turbo"](np.clip(x, 0.0, 1.0))[..., :3]


def _css(rgb) -> str:
    return "#" + "".join(f"{int(round(255 * c)):02x}" for c in rgb)


def _png(rgb: np.ndarray) -> str:
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG", optimize=False)
    return base64.b64encode(buf.getvalue()).decode()


def front_view(verts, faces, d, vmax, size: int = 420) -> np.ndarray:
    """The mesh seen from -Y (the camera side), each pixel coloured by the error of the nearest
    surface there: uint8 RGB, white background. Points on every face (its vertices, its centre
    and, for faces wider than a pixel, a barycentric grid) are projected and z-buffered in numpy."""
    verts, faces, d = np.asarray(verts, float), np.asarray(faces, np.int64), np.asarray(d, float)
    lo, hi = verts[:, [0, 2]].min(axis=0), verts[:, [0, 2]].max(axis=0)
    scale = (size - 1) / max(float((hi - lo).max()), 1e-12)
    w, h = (np.ceil((hi - lo) * scale).astype(int) + 1).tolist()
    tri = verts[faces]
    edge = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1) * scale if len(faces) else np.zeros(0)
    pts, val = [verts], [d]
    per_face = np.clip(np.ceil(edge), 1, 160).astype(int)  # samples along an edge: at most a pixel apart
    for n in np.unique(per_face):  # a barycentric grid of n + 1 samples a side
        sel = np.flatnonzero(per_face == n)
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1))
        keep = (i + j) <= n
        a, b = (i[keep] / n)[:, None], (j[keep] / n)[:, None]
        bary = np.concatenate([1 - a - b, a, b], axis=1) if n > 1 else np.array([[1 / 3, 1 / 3, 1 / 3]])
        pts.append((bary[None] @ tri[sel]).reshape(-1, 3))
        val.append((d[faces[sel]] @ bary.T).ravel())
    pts, val = np.concatenate(pts), np.concatenate(val)
    col = np.clip(np.round((pts[:, 0] - lo[0]) * scale).astype(int), 0, w - 1)
    row = np.clip(np.round((hi[1] - pts[:, 2]) * scale).astype(int), 0, h - 1)
    pix = row * w + col
    # per pixel, the nearest sample (smallest y; of equals, the first): a z-buffer, then the samples
    # that hold it (a sort of the samples, about 2 million on a 200k-face mesh, took 4x as long)
    zbuf = np.full(h * w, np.inf)
    np.minimum.at(zbuf, pix, pts[:, 1])
    front = np.flatnonzero(pts[:, 1] == zbuf[pix])
    first = front[np.unique(pix[front], return_index=True)[1]]
    img = np.full((h * w, 3), 255, np.uint8)
    img[pix[first]] = np.round(255 * _colours(val[first] / vmax)).astype(np.uint8)
    return img.reshape(h, w, 3)


def _histogram_svg(values: np.ndarray, threshold: float, title: str, bins: int = 60) -> str:
    """A histogram with a logarithmic count axis and the threshold as a red line, as inline SVG."""
    values = np.asarray(values, float)
    top = max(float(values.max()) if values.size else 0.0, threshold) * 1.02 or 1.0
    counts, edges = np.histogram(values, bins=bins, range=(0.0, top))
    W, H, x0, y0 = 460, 220, 50, 185  # plot area: x0..W-10, 15..y0
    pw, ph = W - 10 - x0, y0 - 15
    cmax = max(int(counts.max()) if counts.size else 1, 1)
    logmax = np.log10(cmax) + 0.2
    parts = [f"<svg xmlns='http://www.w3.org/2000/svg' width='{W}' height='{H}' style='margin:0 1em' font-size='11'>",
             f"<text x='{W / 2}' y='11' text-anchor='middle'>{html.escape(title)}</text>"]
    bw = pw / bins
    for k, c in enumerate(counts):
        if c > 0:
            bh = ph * (np.log10(c) + 0.2) / logmax
            parts.append(f"<rect x='{x0 + k * bw:.1f}' y='{y0 - bh:.1f}' width='{bw:.1f}' height='{bh:.1f}' fill='#4477aa'/>")
    tx = x0 + pw * threshold / top
    parts.append(f"<line x1='{tx:.1f}' y1='15' x2='{tx:.1f}' y2='{y0}' stroke='#cc3311' stroke-width='1.5'/>"
                 f"<text x='{tx + 3:.1f}' y='26' fill='#cc3311'>2 % of L</text>")
    parts.append(f"<line x1='{x0}' y1='{y0}' x2='{W - 10}' y2='{y0}' stroke='black'/>"
                 f"<line x1='{x0}' y1='15' x2='{x0}' y2='{y0}' stroke='black'/>")
    for e in range(int(np.floor(logmax)) + 1):
        y = y0 - ph * (e + 0.2) / logmax
        parts.append(f"<text x='{x0 - 4}' y='{y + 4:.1f}' text-anchor='end'>{10 ** e}</text>")
    for k in range(5):
        v = top * k / 4
        parts.append(f"<text x='{x0 + pw * k / 4:.1f}' y='{y0 + 13}' text-anchor='middle'>{v:.2g}</text>")
    parts.append(f"<text x='{x0 + pw / 2}' y='{H - 4}' text-anchor='middle'>distance, % of longest axis L "
                 f"(vertices per bin, log scale)</text></svg>")
    return "".join(parts)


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
        frag = acc.get("truth_fragments")
        if frag:  # the truth's floating fragments (evaluate.object_parts), counted apart
            rows += [(f"the truth's floating fragments: {frag['fragments']} ({frag['vertices']} vertices, "
                      f"{frag['area_pct']:.2g} % of the area), not counted above; measured %",
                      _fmt(frag["backward_scannable_pct"])),
                     ("backward accuracy on the scannable surface with the fragments %",
                      _fmt(frag["backward_scannable_with_fragments_pct"]))]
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
    if not acc:
        parts.append("<p>No ground truth given: accuracy not measured.</p>")
    for title, fragment in figures:
        parts.append(f"<h2>{html.escape(title)}</h2>{fragment}")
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
                 pictures: list[tuple[str, Path]] = (), dist=None) -> Path:
    """report.html: figures computed here, plus `pictures` (title, PNG file) made elsewhere, such as
    the Blender-rendered heat map. `dist`: evaluate.distances(truth, mesh), when already computed."""
    figures = [(title, f"<img alt='{html.escape(title)}' src='data:image/png;base64,"
                       f"{base64.b64encode(Path(png).read_bytes()).decode()}'>") for title, png in pictures]
    if report.get("accuracy") and truth is not None:
        figures += _figures(report, truth, mesh, dist)
    path = Path(out_dir) / "report.html"
    tmp = path.with_name(f".report.tmp{os.getpid()}.html")
    tmp.write_text(render_html(report, figures))
    os.replace(tmp, path)
    return path
