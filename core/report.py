"""report.html: a summary in words, an interactive 3-D view of the result beside its truth, heat maps
on one colour scale, the numbers of report.json as tables with units; self-contained (works offline)."""

from __future__ import annotations

import base64
import html
import io
import os
from pathlib import Path

import numpy as np

from .evaluate import distances
from .heat_scale import MEANING, RAMP_TOP_PCT, css_gradient, srgb_colors, web_stops
from .mesh_io import TriMesh
from .scan_format import MM_PER_UNIT

#: Faces a mesh keeps in report.html's 3-D view (each of the two): enough to see the errors' pattern,
#: a page of a few MB that turns smoothly in a browser.
VIEW_MAX_FACES = 40_000


def _figures(report: dict, truth: TriMesh, mesh: TriMesh, dist=None) -> tuple[list[tuple[str, str]], dict]:
    """(title, HTML) of the figures computed here, on the full meshes: the 3-D view (plotly), the
    front-view heat maps (PNG) and the error histograms (inline SVG), and where the scan missed the
    truth (`missed_where`, for the summary). Every heat map is on the one scale of core.heat_scale.
    Drawn without pyplot: its import and a figure of 200k faces took 10-25 s a report on 2 cores.
    `dist`: evaluate.distances(truth, mesh) when the caller has them."""
    L = report["accuracy"]["longest_axis"]
    tol = report["accuracy"]["threshold"]
    fwd, bwd = dist if dist is not None else distances(truth, mesh)
    fwd_pct, bwd_pct = 100 * np.asarray(fwd) / L, 100 * np.asarray(bwd) / L
    hist = "".join(_histogram_svg(d, 100 * tol / L, title) for d, title in (
        (fwd_pct, "forward: reconstruction -> truth"), (bwd_pct, "backward: truth -> reconstruction")))
    maps = "".join(f"<figure style='display:inline-block;margin:0 1em'><img alt='{html.escape(t)}' "
                   f"src='data:image/png;base64,{_png(front_view(v, f, d))}'><figcaption>{html.escape(t)}</figcaption></figure>"
                   for v, f, d, t in ((mesh.vertices, mesh.faces, fwd_pct, "reconstruction: its error"),
                                      (truth.vertices, truth.faces, bwd_pct, "ground truth: red where the scan missed it")))
    figures = [("3-D view: the result beside its ground truth", view_3d(truth, mesh, L)),
               ("Heat maps (front view, camera side)", maps),
               ("Error histograms", hist)]
    return figures, missed_where(truth, bwd_pct, 100 * tol / L)


def legend_html(L: float, units: str) -> str:
    """The colour scale, stated once: a bar from 0 to 2 % of L with its ticks in % of L and length."""
    ticks = "".join(f"<span style='position:absolute;left:{100 * p / RAMP_TOP_PCT:.0f}%;transform:translateX(-50%);"
                    f"white-space:nowrap;text-align:center'>{'0' if p == 0 else ('&ge; ' if p == RAMP_TOP_PCT else '') + f'{p:g} % of L'}"
                    f"<br>{_length(p / 100 * L, units)}</span>" for p in (0.0, 0.5, 1.0, 1.5, RAMP_TOP_PCT))
    return (f"<div class='legend' style='padding:0 3em'><div style='height:16px;width:400px;background:{css_gradient()}'>"
            f"</div><div style='position:relative;width:400px;height:2.8em;font-size:12px'>{ticks}</div></div>"
            f"<p>One colour scale for every picture of this report (and Blender's heat map): "
            f"{html.escape(MEANING)}.</p>")


def _length(value: float, units: str) -> str:
    """A length in the report's units, in millimetres where the unit is known."""
    mm = MM_PER_UNIT.get(units)
    if mm is None:
        return f"{value:.4g} {units}"
    v = value * mm
    return f"{v:.3g} mm" if abs(v) < 1000 else f"{v / 1000:.4g} m"


def decimate(mesh: TriMesh, max_faces: int = VIEW_MAX_FACES) -> TriMesh:
    """The mesh with at most about max_faces faces, for drawing only (Open3D vertex clustering on a
    grid sized from the surface area; quadric decimation took 6 s for 400k faces, this 0.2 s)."""
    if len(mesh.faces) <= max_faces:
        return mesh
    from .evaluate import face_areas
    area = float(face_areas(mesh).sum())
    voxel = float(np.sqrt(2.0 * area / max_faces)) if area > 0 else mesh.longest_axis / 100
    m = mesh.to_open3d()
    for _ in range(4):
        d = m.simplify_vertex_clustering(voxel)
        if len(d.triangles) <= max_faces:
            break
        voxel *= float(np.sqrt(len(d.triangles) / max_faces)) * 1.05
    return TriMesh(np.asarray(d.vertices, float), np.asarray(d.triangles, np.int64))


def view_3d_figure(truth: TriMesh, mesh: TriMesh, L: float, max_faces: int = VIEW_MAX_FACES):
    """The plotly figure of view_3d: an interactive 3-D view (plotly, its JavaScript inline: it works offline) of the result and,
    beside it, the ground truth shifted by 1.2 L along +X, as Blender's Import Result lays them
    out, each coloured by its distance to the other surface on the report's one scale. The meshes
    are decimated for the view; their colours are the exact distances of the drawn vertices (the
    report's figures are computed on the full meshes)."""
    import plotly.graph_objects as go
    from .evaluate import point_to_mesh
    shift = np.array([1.2 * L, 0.0, 0.0])
    scale = [[x, c] for x, c in web_stops()]
    traces = []
    for name, drawn, other, offset in (("reconstruction", decimate(mesh, max_faces), truth, np.zeros(3)),
                                       ("ground truth", decimate(truth, max_faces), mesh, shift)):
        pct = 100 * point_to_mesh(drawn.vertices, other) / L
        v = (drawn.vertices + offset).astype(np.float32)
        f = drawn.faces.astype(np.int32)
        traces.append(go.Mesh3d(
            x=v[:, 0], y=v[:, 1], z=v[:, 2], i=f[:, 0], j=f[:, 1], k=f[:, 2], intensity=pct.astype(np.float32),
            intensitymode="vertex", colorscale=scale, cmin=0.0, cmax=RAMP_TOP_PCT, name=name,
            showscale=name == "reconstruction", flatshading=False,
            colorbar={"title": {"text": "% of L"}, "len": 0.6},
            hovertemplate=f"{name}<br>%{{intensity:.3f}} % of L<extra></extra>",
            lighting={"ambient": 0.55, "diffuse": 0.6, "specular": 0.05, "roughness": 0.9},
            lightposition={"x": -2, "y": -3, "z": 3}))
    fig = go.Figure(traces)
    fig.update_layout(
        height=480, margin={"l": 0, "r": 0, "t": 30, "b": 0}, showlegend=False,
        title={"text": "reconstruction (left) and ground truth (right): drag to turn, scroll to zoom", "font": {"size": 13}},
        scene={"aspectmode": "data", "xaxis": {"visible": False}, "yaxis": {"visible": False},
               "zaxis": {"visible": False}, "camera": {"eye": {"x": 0.0, "y": -1.25, "z": 0.35}}})
    return fig


def view_3d(truth: TriMesh, mesh: TriMesh, L: float, max_faces: int = VIEW_MAX_FACES) -> str:
    """view_3d_figure as HTML, plotly.js inline (the page works offline). Once drawn, the page's body
    gets data-view3d="drawn" (a browser test reads it), "failed" where the browser has no WebGL."""
    fig = view_3d_figure(truth, mesh, L, max_faces)
    marker = ("var gd = document.getElementById('{plot_id}');"
              "var s = gd && gd._fullLayout && gd._fullLayout.scene && gd._fullLayout.scene._scene;"
              "document.body.setAttribute('data-view3d', s && s.glplot ? 'drawn' : 'failed');")
    return fig.to_html(full_html=False, include_plotlyjs=True, div_id="view3d", post_script=marker,
                       config={"displaylogo": False, "responsive": True})


def missed_where(truth: TriMesh, bwd_pct: np.ndarray, tol_pct: float) -> dict:
    """Where the truth's missed vertices (farther than the threshold from the result) lie: their share
    of the truth, and of them the share in each third of the height and facing up, down or sideways
    (by the vertex normal's z: above 0.5 up, below -0.5 down)."""
    missed = np.asarray(bwd_pct) > tol_pct
    out = {"missed_pct": 100.0 * float(missed.mean()) if len(missed) else 0.0, "vertices": int(missed.sum())}
    if not missed.any():
        return out
    v, f = truth.vertices, truth.faces
    n = np.zeros_like(v)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # area-weighted face normals
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    nz = n[:, 2] / np.maximum(np.linalg.norm(n, axis=1), 1e-300)
    z = v[:, 2]
    lo, hi = float(z.min()), float(z.max())
    band = np.clip(((z - lo) / max(hi - lo, 1e-300) * 3).astype(int), 0, 2)
    m = missed
    out["height"] = {name: 100.0 * float((band[m] == k).mean()) for k, name in enumerate(("lower", "middle", "upper"))}
    out["facing"] = {"down": 100.0 * float((nz[m] < -0.5).mean()), "up": 100.0 * float((nz[m] > 0.5).mean()),
                     "sideways": 100.0 * float((np.abs(nz[m]) <= 0.5).mean())}
    return out


def _png(rgb: np.ndarray) -> str:
    from PIL import Image
    buf = io.BytesIO()
    Image.fromarray(rgb).save(buf, format="PNG", optimize=False)
    return base64.b64encode(buf.getvalue()).decode()


def front_view(verts, faces, d_pct, size: int = 420) -> np.ndarray:
    """The mesh seen from -Y (the camera side), each pixel coloured by the distance (in % of L) of the
    nearest surface there on the report's one scale (core.heat_scale): uint8 RGB, white background.
    Points on every face (its vertices, its centre and, for faces wider than a pixel, a barycentric
    grid) are projected and z-buffered in numpy."""
    verts, faces, d = np.asarray(verts, float), np.asarray(faces, np.int64), np.asarray(d_pct, float)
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
    img[pix[first]] = srgb_colors(val[first])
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


def _text(v) -> str:
    """A value as a reader reads it: numbers to 4 significant digits, lists joined, tables of
    key: value for mappings (never Python's own repr)."""
    if isinstance(v, bool) or v is None:
        return {True: "yes", False: "no", None: "-"}[v]
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(_text(x) for x in v) if all(not isinstance(x, (list, tuple, dict)) for x in v) \
            else "; ".join(_text(x) for x in v)
    if isinstance(v, dict):
        return "; ".join(f"{k}: {_text(x)}" for k, x in v.items())
    return str(v)


def _table(rows, head=None) -> str:
    """An HTML table: rows of (label, value[, unit]) or any cells; `head` the column titles."""
    h = "<tr>" + "".join(f"<th>{html.escape(str(c))}</th>" for c in head) + "</tr>" if head else ""
    body = "".join("<tr>" + "".join(f"<{'th' if k == 0 and not head else 'td'}>{html.escape(_text(c))}"
                                    f"</{'th' if k == 0 and not head else 'td'}>" for k, c in enumerate(r)) + "</tr>"
                   for r in rows)
    return f"<table>{h}{body}</table>"


def _rig_table(rig: dict) -> str:
    cam, tt = rig["camera"], rig["turntable"]
    u = tt["units"]
    rows = [("camera image", f"{cam['image'][0]} x {cam['image'][1]}", "px"),
            ("camera focal length", f"{cam['focal_px'][0]:.1f}", "px"),
            ("camera horizontal field of view", f"{cam['horizontal_fov_deg']:.1f}", "degrees"),
            ("camera distance from the axis", f"{cam['distance_from_axis']:.4g}", u),
            ("camera height", f"{cam['height']:.4g}", u),
            ("camera elevation (looking down)", f"{cam['elevation_deg']:.1f}", "degrees"),
            ("lens distortion k1, k2, p1, p2, k3", " ".join(f"{d:.3g}" for d in cam["distortion"]), "")]
    for la in rig["lasers"]:
        rows += [(f"laser {la['id']}: angle between its sheet and the camera axis", f"{la['angle_to_view_deg']:.1f}",
                  "degrees"),
                 (f"laser {la['id']}: colour (RGB), wavelength", f"{_text(la['color'])}; {la['wavelength_nm']:.0f}", "nm")]
    rows += [("turntable radius", f"{tt['radius']:.4g}", u), ("height of the scan volume", f"{tt['height']:.4g}", u),
             ("turntable steps a turn", tt["steps_per_turn"], ""), ("laser-off frames", tt["laser_off_frames"], "")]
    return _table(rows, ("", "value", "unit"))


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    return v


POINT_COUNTS = (("detected", "stripe points detected"), ("in_volume", "inside the scan volume"),
                ("after_density_filter", "after the density filter"),
                ("after_cluster_filter", "after the cluster filter"))


def _points_table(points: dict) -> str:
    """The clean-up's point counts: a column per pose (several poses) or one column."""
    per = points.get("per_pose") or [points]
    keys = [k for k, _ in POINT_COUNTS if any(k in p for p in per)]
    keys += [k for p in per for k in p if k not in keys and not isinstance(p[k], (dict, list))]
    names = dict(POINT_COUNTS)
    head = ["points"] + ([f"pose {i + 1}" for i in range(len(per))] if "per_pose" in points else ["count"])
    rows = [[names.get(k, k.replace("_", " "))] + [p.get(k, "-") for p in per] for k in dict.fromkeys(keys)]
    if "merged" in points:
        rows.append(["merged (registered poses)", points["merged"]] + [""] * (len(per) - 1))
    return _table(rows, head)


def summary_words(report: dict, missed: dict | None = None) -> str:
    """What this report says, in a few sentences: what was scanned and how, how accurate and how
    complete the result is, and what the scan missed and where."""
    acc = report.get("accuracy")
    units = str(report.get("units", "m"))
    scans = report.get("scans") or []
    frames = sorted({s.get("frames") for s in scans})
    engine = {str((s.get("render") or {}).get("engine", "")) for s in scans} - {""}
    image = scans[0]["image"] if scans else None
    rec = report["preset"].get("reconstruct", {})
    poses = f"{len(scans)} poses of {'/'.join(str(f) for f in frames)} frames" if len(scans) > 1 else \
        (f"one pose of {frames[0]} frames" if frames else "")
    how = ", ".join(x for x in (poses, f"{image[0]} x {image[1]} px" if image else "",
                                ("rendered by " + "/".join(sorted(engine))) if engine else "") if x)
    out = [f"<b>{html.escape(str(report.get('object')))}</b>, scanned in {html.escape(how)} and meshed with "
           f"{html.escape(str(rec.get('mesher', '?')))} (preset <b>{html.escape(str(report['preset']['name']))}</b>): "
           f"{_count(_merged_points(report.get('points') or {}))} points, a mesh of "
           f"{_count((report.get('mesh') or {}).get('vertices'))} vertices and {_count((report.get('mesh') or {}).get('faces'))} faces."]
    reg = report.get("registration")
    if reg:
        bad = [p["scan"] for p in reg["poses"] if p["status"] in ("ambiguous", "failed")]
        out.append(f"The poses were registered {'' if not bad else 'except '}"
                   + (html.escape(", ".join(bad)) + " (left out of the merge: see Registration)" if bad else
                      "and merged (see Registration)") + ".")
    if not acc:
        out.append("No ground truth was given, so accuracy was not measured.")
        return "<ul class='summary'>" + "".join(f"<li>{x}</li>" for x in out) + "</ul>"
    L, tol = acc["longest_axis"], acc["threshold"]
    fmax = acc["forward"]["max_pct_L"]
    out.append(f"<b>Accuracy:</b> {acc['forward_pct']:.2f} % of the reconstruction lies within 2 % of L "
               f"({_length(tol, units)}; L = {_length(L, units)}, the truth's longest axis) of the truth; its largest "
               f"error is {fmax:.3f} % of L ({_length(fmax / 100 * L, units)}), its mean {acc['forward']['mean_pct_L']:.3f} % "
               f"of L. The mesh {'passes' if acc['passes_report_rule'] else '<b>fails</b>'} the 2020 report's rule "
               f"(forward &ge; 90 %, no error above 5 % of L).")
    comp = (f"<b>Completeness:</b> {acc['backward_pct']:.2f} % of the truth lies within 2 % of L of the reconstruction")
    if "backward_scannable_pct" in acc:
        comp += (f"; the camera and the laser together could reach {acc['scannable_fraction_pct']:.1f} % of it "
                 f"(the scannable surface), and of that the scan measured {acc['backward_scannable_pct']:.2f} %")
    if acc.get("fscore_0_5pct") is not None:
        comp += f". F-score at 0.5 % of L (precision and recall together): {acc['fscore_0_5pct']:.1f} %"
    out.append(comp + ".")
    if missed and missed.get("vertices"):
        where = ""
        if missed.get("height"):
            h = max(missed["height"].items(), key=lambda kv: kv[1])
            fc = max(missed["facing"].items(), key=lambda kv: kv[1])
            where = (f": {h[1]:.0f} % of them in the {h[0]} third of the object's height, {fc[1]:.0f} % on surfaces "
                     f"facing {fc[0]}")
        hidden = ""
        reach = acc.get("scannable_fraction_pct")
        if reach is not None and reach < 99.5:
            n = max(1, len(scans))
            poses_text = "the pose" if n == 1 else f"any of the {n} poses"
            if acc["backward_scannable_pct"] >= 99.0:
                hidden = (f" Almost all of it is surface the camera and the laser cannot reach together in {poses_text} "
                          f"({100 - reach:.1f} % of the truth: inside concavities, under the object)"
                          + ("; more poses reach more of it (<code>--poses auto</code>)." if n < 3 else "."))
            else:
                hidden = (f" {100 - reach:.1f} % of the truth is out of reach of the camera and the laser together in "
                          f"{poses_text}; of the reachable surface, {100 - acc['backward_scannable_pct']:.1f} % was lost "
                          f"in the reconstruction.")
        out.append(f"<b>Missed:</b> {missed['vertices']} of the truth's vertices ({missed['missed_pct']:.1f} %) lie "
                   f"farther than 2 % of L from the result, red on the ground truth in the views below{where}.{hidden}")
    elif missed is not None:
        out.append("<b>Missed:</b> nothing: every vertex of the truth lies within 2 % of L of the result.")
    return "<ul class='summary'>" + "".join(f"<li>{x}</li>" for x in out) + "</ul>"


def _merged_points(points: dict):
    if "merged" in points:
        return points["merged"]
    return points.get("after_cluster_filter", points.get("detected"))


def _count(n) -> str:
    return "?" if n is None else f"{int(n):,}"


def _accuracy_table(acc: dict, units: str) -> str:
    L = acc["longest_axis"]
    rows = [("longest axis L of the truth", _length(L, units), ""),
            ("threshold (2 % of L)", _length(acc["threshold"], units), ""),
            ("forward accuracy: reconstruction vertices within 2 % of L of the truth", f"{acc['forward_pct']:.2f}", "%"),
            ("backward accuracy: truth vertices within 2 % of L of the reconstruction", f"{acc['backward_pct']:.2f}", "%"),
            ("total accuracy (their mean)", f"{acc['total_pct']:.2f}", "%"),
            ("passes the 2020 report's rule (forward >= 90 %, no forward distance above 5 % of L)",
             "yes" if acc["passes_report_rule"] else "no", "")]
    if "backward_scannable_pct" in acc:
        rows += [("scannable surface: truth vertices camera and laser both reach in some frame",
                  f"{acc['scannable_fraction_pct']:.2f}", "% of the truth"),
                 ("backward accuracy on the scannable surface", f"{acc['backward_scannable_pct']:.2f}", "%")]
    frag = acc.get("truth_fragments")
    if frag:  # the truth's floating fragments (evaluate.object_parts), counted apart
        rows += [(f"the truth's floating fragments: {frag['fragments']} ({frag['vertices']} vertices, "
                  f"{frag['area_pct']:.2g} % of the area), not counted above; measured",
                  _text(frag["backward_scannable_pct"]), "%"),
                 ("backward accuracy on the scannable surface with the fragments",
                  _text(frag["backward_scannable_with_fragments_pct"]), "%")]
    for k, label in (("fscore", "F-score"), ("precision", "precision"), ("recall", "recall")):
        for frac, suffix in (("0.5", "0_5pct"), ("1", "1pct")):
            if f"{k}_{suffix}" in acc:
                rows.append((f"{label} at {frac} % of L", f"{acc[f'{k}_{suffix}']:.2f}", "%"))
    if acc.get("chamfer") is not None:
        rows.append(("Chamfer distance (mean of the two ways' mean distances)", _length(acc["chamfer"], units), ""))
    if acc.get("forward_faces_pct") is not None:
        rows.append(("forward accuracy on points sampled over the faces", f"{acc['forward_faces_pct']:.2f}", "%"))
    dist = _table([(way, *(f"{acc[way].get(f'{k}_pct_L', float('nan')):.3f}" for k in ("mean", "rms", "p95", "max")),
                    *(_length(acc[way][k], units) for k in ("mean", "max") if k in acc[way]))
                   for way in ("forward", "backward")],
                  ("distances", "mean % of L", "RMS % of L", "95th percentile % of L", "max % of L", "mean", "max"))
    return _table(rows, ("measure", "value", "unit")) + "<p>Distances both ways (forward: from the reconstruction " \
        "to the truth; backward: from the truth to the reconstruction):</p>" + dist


def render_html(report: dict, figures: list[tuple[str, str]], missed: dict | None = None) -> str:
    acc = report.get("accuracy")
    units = str(report.get("units", "m"))
    parts = [f"<h1>Turntable Scanner report: {html.escape(str(report.get('object')))}</h1>",
             f"<p class='meta'>Created {html.escape(report.get('created', ''))}; every length in "
             f"{html.escape(units)} unless a unit is given.</p>",
             "<h2>Summary</h2>", summary_words(report, missed)]
    if acc and figures:
        parts.append("<h2>Colour scale</h2>" + legend_html(acc["longest_axis"], units))
    for title, fragment in figures:
        parts.append(f"<h2>{html.escape(title)}</h2>{fragment}")
    if acc:
        parts.append("<h2>Accuracy</h2>" + _accuracy_table(acc, units))
    else:
        parts.append("<p>No ground truth given: accuracy not measured.</p>")
    reg = report.get("registration")
    if reg:
        parts.append(f"<h2>Registration ({html.escape(str(reg['mode']))})</h2>")
        if reg.get("excluded"):
            parts.append(f"<p style='color:#cc3311'><b>Left out of the merge:</b> {html.escape(', '.join(reg['excluded']))}"
                         " (ambiguous or failed alignment)</p>")
        head = ("pose", "status", "method", "fitness", "RMSE (% of L)", "rotation error (degrees)",
                "translation error (% of L)", "median gap to the first pose's cloud (mm; overlap %)", "note")

        def gap(p):
            g = p.get("gap_to_first") or {}
            if g.get("gap_median_mm") is None:
                return "-"
            return f"{g['gap_median_mm']:.3f} ({100 * g['overlap']:.0f} %)"
        parts.append(_table([(p["scan"], p["status"], p.get("method"), p.get("fitness"), p.get("rmse_pct_L"),
                              p.get("rotation_error_deg", "-"), p.get("translation_error_pct_L", "-"), gap(p),
                              p.get("message", "")) for p in reg["poses"]], head))
    lc = report.get("laser_consistency")
    if lc:
        parts.append("<h2>Two-laser consistency</h2>")
        if lc.get("warning"):
            parts.append(f"<p style='color:#cc3311'><b>Warning:</b> {html.escape(lc['warning'])}</p>")
        else:
            parts.append("<p>The two lasers' surfaces agree (median gap within "
                         f"{lc['warn_ratio']:g} point spacings).</p>")
        parts.append(_table([("lasers", _text(lc["lasers"]), ""), ("points per laser", _text(lc["points"]), ""),
                             ("median nearest-neighbour distance", _fmt(lc["nn_median_mm"]), "mm"),
                             ("95th percentile nearest-neighbour distance", _fmt(lc["nn_p95_mm"]), "mm"),
                             ("median surface gap along the normal", _fmt(lc["gap_median_mm"]), "mm"),
                             ("95th percentile surface gap", _fmt(lc["gap_p95_mm"]), "mm"),
                             ("point spacing along a stripe", _fmt(lc["spacing_mm"]), "mm"),
                             ("median gap / spacing", _fmt(lc["gap_to_spacing"]), "")], ("", "value", "unit")))
    for sc in report.get("self_calibration") or []:
        parts.append(f"<h2>Two-laser self-calibration ({html.escape(str(sc['scan']))})</h2>")
        colour = "#cc3311" if sc.get("warning") else "#000"
        parts.append(f"<p style='color:{colour}'>{html.escape(sc['reason'])}"
                     + (f"<br><b>Warning:</b> {html.escape(sc['warning'])}" if sc.get("warning") else "") + "</p>")
        if sc.get("planes"):
            rows = [("median gap between the lasers' surfaces before / after",
                     f"{_text(sc.get('gap_median_before_mm'))} / {_text(sc.get('gap_median_after_mm', '-'))}", "mm")]
            for p in sc["planes"]:
                b, a = p["before"], p["after"]
                rows.append((f"laser {p['laser']}: correction", f"tilt {p['tilt_deg']:.4f} degrees, shift "
                             f"{_fmt(p['shift_mm'])} mm", ""))
                rows.append((f"laser {p['laser']}: plane before (point; normal)",
                             f"{', '.join(f'{x:.6g}' for x in b['point'])}; {', '.join(f'{x:.6f}' for x in b['normal'])}",
                             sc["units"]))
                rows.append((f"laser {p['laser']}: plane after", f"{', '.join(f'{x:.6g}' for x in a['point'])}; "
                             f"{', '.join(f'{x:.6f}' for x in a['normal'])}", sc["units"]))
            parts.append(_table(rows, ("", "value", "unit")))
    parts.append("<h2>Points</h2>" + _points_table(report["points"]))
    parts.append("<h2>Stage timings</h2>" + _table([(k.replace("_", " "), f"{v:.2f}") for k, v in
                                                    report["timings_s"].items()], ("stage", "seconds")))
    cap = report.get("capture")
    if cap:
        parts.append("<h2>Capture</h2>" + _table([(k[:-2].replace("_", " "), _text(v), "s") if k.endswith("_s") else
                                                  (k.replace("_", " "), _text(v), "") for k, v in cap.items()
                                                  if not isinstance(v, list)], ("", "value", "unit")))
    parts.append("<h2>Scans</h2>" + _table([(s["dir"], s["frames"], f"{s['image'][0]} x {s['image'][1]}",
                                             _text(s.get("render") or {})) for s in report["scans"]],
                                           ("scan", "frames", "image (px)", "render settings")))
    for s in report["scans"]:
        if s.get("rig"):
            parts.append(f"<h2>Rig ({html.escape(s['dir'])})</h2>" + _rig_table(s["rig"]))
    parts.append(f"<h2>Preset {html.escape(str(report['preset']['name']))}: reconstruction settings</h2>"
                 + _table(report["preset"]["reconstruct"].items(), ("key", "value")))
    for section in ("capture", "rig"):
        if report["preset"].get(section):
            parts.append(f"<h2>Preset: {section} settings</h2>" + _table(report["preset"][section].items(),
                                                                          ("key", "value")))
    parts.append("<h2>Machine</h2>" + _table(report["machine"].items(), ("", "value")))
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto}table{border-collapse:collapse;margin:.5em 0}"
             "th,td{border:1px solid #ccc;padding:2px 8px;text-align:left}img{max-width:100%}"
             ".summary li{margin:.3em 0}.meta{color:#555}")
    # script errors are recorded on the page (a browser test reads them); the page works without it
    guard = ("<script>window.__errors=[];window.addEventListener('error',function(e){window.__errors.push(String(e.message));"
             "document.documentElement.setAttribute('data-script-errors',window.__errors.join(' | '));});</script>")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>Scan report: "
            f"{html.escape(str(report.get('object')))}</title><style>{style}</style>{guard}</head>"
            f"<body>{''.join(parts)}</body></html>\n")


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
    the Blender-rendered heat map (on the same colour scale). `dist`: evaluate.distances(truth,
    mesh), when already computed."""
    figures = [(title, f"<img alt='{html.escape(title)}' src='data:image/png;base64,"
                       f"{base64.b64encode(Path(png).read_bytes()).decode()}'>") for title, png in pictures]
    missed = None
    if report.get("accuracy") and truth is not None:
        computed, missed = _figures(report, truth, mesh, dist)
        figures = computed[:1] + figures + computed[1:]  # the 3-D view first, then the pictures
    path = Path(out_dir) / "report.html"
    tmp = path.with_name(f".report.tmp{os.getpid()}.html")
    tmp.write_text(render_html(report, figures, missed))
    os.replace(tmp, path)
    return path
