"""report.html: the summary in words, the accuracy tables, one colour scale for every heat map (the
Blender heat map's), the front-view heat maps (drawn without pyplot) and the decimated 3-D view."""

import re
import shutil
import subprocess

import numpy as np
import pytest

from turntable_scanner.core.report import _histogram_svg, front_view, render_html


def _report(accuracy):
    return {"object": "x", "created": "now", "preset": {"name": "default", "reconstruct": {}},
            "accuracy": accuracy, "points": {}, "timings_s": {}, "scans": [], "machine": {}}


def test_no_ground_truth_sentence_only_without_accuracy():
    acc = {"passes_report_rule": True, "longest_axis": 1.0, "threshold": 0.02, "forward_pct": 100.0,
           "backward_pct": 90.0, "total_pct": 95.0, **{w: {f"{k}_pct_L": 0.1 for k in ("mean", "rms", "p95", "max")}
                                                      for w in ("forward", "backward")}}
    assert "No ground truth given" not in render_html(_report(acc), [])
    assert "No ground truth given" in render_html(_report(None), [])
    frag = {"fragments": 27, "vertices": 234, "area_pct": 0.27, "backward_scannable_pct": 33.5,
            "backward_scannable_with_fragments_pct": 99.08}
    page = render_html(_report({**acc, "scannable_fraction_pct": 98.9, "backward_scannable_pct": 99.89,
                                "truth_fragments": frag}), [])
    assert "floating fragments: 27 (234 vertices" in page and "99.08" in page and "99.89" in page


def test_front_view_shows_the_nearest_face_in_its_colour_on_white():
    # two squares seen from -Y: a far one (y = 1, error 0) and a near one (y = 0, error 1) over its left half
    v = np.array([[0, 1, 0], [2, 1, 0], [2, 1, 2], [0, 1, 2], [0, 0, 0], [1, 0, 0], [1, 0, 2], [0, 0, 2]], float)
    f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    d = np.array([0, 0, 0, 0, 2, 2, 2, 2], float)  # % of L: the scale's bottom (blue) and top (red)
    img = front_view(v, f, d, size=101)
    assert img.shape == (101, 101, 3) and img.dtype == np.uint8
    left, right = img[50, 20].astype(int), img[50, 80].astype(int)
    assert left.tolist() == [255, 0, 0] and right.tolist() == [0, 0, 255]  # the near square (error 2) hides the far one
    assert np.array_equal(img[50, 20], img[10, 30]) and np.array_equal(img[50, 80], img[90, 70])
    assert (img[50, 50:] != 255).any(axis=-1).all()  # no hole: every pixel of a face is drawn
    corner = front_view(v[:3], f[:1], d[:3], size=101)
    assert (corner[95, 95] != 255).any() and (corner[5, 5] == 255).all()  # a triangle (x >= z): the top left stays white


def test_histogram_svg_has_a_bar_per_filled_bin_and_the_threshold():
    svg = _histogram_svg(np.array([0.1, 0.1, 0.5, 1.5]), 2.0, "t", bins=10)
    assert svg.startswith("<svg") and svg.count("<rect") == 3 and "2 % of L" in svg


def _sphere_result(tmp_path, resolution=30):
    """A truth (unit-radius sphere) and a reconstruction that misses its bottom cap and bulges on one
    side, with the report.json sections report.html reads, written to tmp_path/report.html."""
    import open3d as o3d

    from turntable_scanner.core.evaluate import distances, evaluate
    from turntable_scanner.core.mesh_io import TriMesh
    from turntable_scanner.core.report import write_report
    s = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=resolution)
    truth = TriMesh(np.asarray(s.vertices, float), np.asarray(s.triangles, np.int64))
    v = truth.vertices.copy()
    v[v[:, 0] > 0.8] *= 1.03  # a bulge: 3 % of the radius, 1.5 % of L
    keep = (v[truth.faces][:, :, 2] > -0.7).all(axis=1)  # the bottom cap missed
    mesh = TriMesh(v, truth.faces[keep])
    dist = distances(truth, mesh)
    report = {"object": "sphere", "created": "now", "units": "m",
              "preset": {"name": "default", "reconstruct": {"mesher": "poisson", "poisson_depth": 8},
                         "capture": {"frames": 24, "engine": "raycast"}},
              "scans": [{"dir": f"scan_0{k}", "frames": 24, "image": [192, 108], "render": {"engine": "raycast", "noise": 0.0}}
                        for k in range(2)],
              "points": {"per_pose": [{"detected": 10, "in_volume": 9, "after_density_filter": 8, "after_cluster_filter": 8},
                                      {"detected": 7, "in_volume": 7, "after_density_filter": 7, "after_cluster_filter": 6}],
                         "merged": 14},
              "mesh": {"vertices": len(mesh.vertices), "faces": len(mesh.faces)},
              "accuracy": evaluate(truth, mesh), "timings_s": {"mesh": 1.5, "evaluate": 0.25},
              "machine": {"cpu": "test", "cores": 2}}
    return write_report(report, tmp_path, truth=truth, mesh=mesh, dist=dist), report


def _front_view_pngs(page: str):
    import base64
    import io
    import re

    from PIL import Image
    return [np.asarray(Image.open(io.BytesIO(base64.b64decode(m))).convert("RGB"))
            for m in re.findall(r"<figure[^>]*><img alt='[^']*' src='data:image/png;base64,([^']+)'", page)]


def test_every_heat_map_of_the_report_is_on_the_blender_scale_with_one_legend(tmp_path):
    from turntable_scanner.core.heat_scale import RAMP_TOP_PCT, srgb_colors, web_stops
    path, _ = _sphere_result(tmp_path)
    page = path.read_text()
    assert page.count("One colour scale for every picture") == 1  # the legend, stated once
    assert RAMP_TOP_PCT == 2.0  # 0 .. 2 % of L, the Blender heat map's and the imported attributes'
    scale = np.unique(srgb_colors(np.linspace(0, RAMP_TOP_PCT, 20001)), axis=0)
    pngs = _front_view_pngs(page)
    assert len(pngs) == 2
    for img in pngs:  # every coloured pixel is a colour of the one scale (white: background)
        px = img.reshape(-1, 3)
        px = np.unique(px[(px != 255).any(axis=1)], axis=0)
        d = np.abs(px[:, None, :].astype(int) - scale[None].astype(int)).max(axis=2).min(axis=1)
        assert d.max() <= 1, px[d > 1][:5]
    truth_px = pngs[1].reshape(-1, 3)
    assert (truth_px == [255, 0, 0]).all(axis=1).sum() > 100  # the missed bottom cap: red, at the scale's top
    # the 3-D view: both meshes on the same scale (cmin 0, cmax 2 % of L, the same colour stops)
    assert '"name":"reconstruction"' in page and '"name":"ground truth"' in page and 'data-view3d' in page
    import open3d as o3d

    from turntable_scanner.core.mesh_io import TriMesh
    from turntable_scanner.core.report import view_3d_figure
    s = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=10)
    m = TriMesh(np.asarray(s.vertices, float), np.asarray(s.triangles, np.int64))
    fig = view_3d_figure(m, TriMesh(m.vertices * 1.01, m.faces), 2.0)
    stops = [[x, c] for x, c in web_stops()]
    for tr in fig.data:
        assert tr.type == "mesh3d" and tr.cmin == 0.0 and tr.cmax == RAMP_TOP_PCT
        assert [list(c) for c in tr.colorscale] == stops
    assert np.allclose(np.asarray(fig.data[0].intensity), 0.5, atol=1e-3)  # 1 % of the radius = 0.5 % of L


def test_report_numbers_are_tables_with_units_and_a_summary_in_words(tmp_path):
    path, report = _sphere_result(tmp_path)
    page = path.read_text()
    text = re.sub(r"<script.*?</script>", "", page, flags=re.S)
    assert not re.search(r"[{\[]'|\[\{", text)  # no Python dicts or lists printed
    assert "<th>pose 1</th><th>pose 2</th>" in page and "after the cluster filter" in page
    assert "<th>stage</th><th>seconds</th>" in page and "<td>1.50</td>" in page
    assert "<th>measure</th><th>value</th><th>unit</th>" in page
    acc = report["accuracy"]
    assert f"{acc['forward_pct']:.2f} % of the reconstruction lies within 2 % of L" in page
    summary = page.split("<h2>Summary</h2>")[1].split("</ul>")[0]
    assert "<b>Missed:</b>" in summary and "lower third" in summary and "facing down" in summary
    assert "2 poses of 24 frames" in summary and "14 points" in summary


def test_the_3d_view_draws_a_decimated_mesh():
    import open3d as o3d

    from turntable_scanner.core.mesh_io import TriMesh
    from turntable_scanner.core.report import decimate
    s = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=120)  # 28 560 faces
    mesh = TriMesh(np.asarray(s.vertices, float), np.asarray(s.triangles, np.int64))
    small = decimate(mesh, 4000)
    assert 1000 < len(small.faces) <= 4000
    r = np.linalg.norm(small.vertices, axis=1)
    assert np.abs(r - 1).max() < 0.05  # still the sphere
    assert decimate(small, 4000) is small  # under the limit: drawn as it is


# report.html in a real browser: headless Chromium loads it without script errors and draws its 3-D view
# (WebGL). Skipped where Chromium is not installed (`.ci/run` installs Debian's `chromium`).

CHROMIUM = next((c for c in ("chromium", "chromium-browser", "google-chrome") if shutil.which(c)), None)
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
         "--enable-unsafe-swiftshader", "--virtual-time-budget=20000"]


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (apt-get install chromium): "
                                             "report.html is not checked in a browser here")
def test_report_html_loads_without_script_errors_and_draws_its_3d_view(tmp_path):
    path, _ = _sphere_result(tmp_path)
    home = tmp_path / "home"  # the browser's profile and caches, not the user's
    run = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={home}", "--dump-dom", path.as_uri()],
                         capture_output=True, text=True, timeout=120, env={"HOME": str(home), "PATH": "/usr/bin:/bin"})
    dom = run.stdout
    assert run.returncode == 0 and "<body" in dom, run.stderr[-2000:]
    html_tag = re.search(r"<html[^>]*>", dom).group(0)
    assert "data-script-errors" not in html_tag, html_tag  # window.onerror saw nothing
    body = re.search(r"<body[^>]*>", dom).group(0)
    assert 'data-view3d="drawn"' in body, (body, run.stderr[-2000:])  # plotly made its WebGL scene
    assert dom.count("<canvas") >= 1
