"""report.html: the accuracy statement and the front-view heat map (drawn without pyplot)."""

import numpy as np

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
    d = np.array([0, 0, 0, 0, 1, 1, 1, 1], float)
    img = front_view(v, f, d, vmax=1.0, size=101)
    assert img.shape == (101, 101, 3) and img.dtype == np.uint8
    left, right = img[50, 20].astype(int), img[50, 80].astype(int)
    assert not np.array_equal(left, right)  # the near square (error 1) hides the far one on the left
    assert np.array_equal(img[50, 20], img[10, 30]) and np.array_equal(img[50, 80], img[90, 70])
    assert (img[50, 50:] != 255).any(axis=-1).all()  # no hole: every pixel of a face is drawn
    corner = front_view(v[:3], f[:1], d[:3], 1.0, size=101)
    assert (corner[95, 95] != 255).any() and (corner[5, 5] == 255).all()  # a triangle (x >= z): the top left stays white


def test_histogram_svg_has_a_bar_per_filled_bin_and_the_threshold():
    svg = _histogram_svg(np.array([0.1, 0.1, 0.5, 1.5]), 2.0, "t", bins=10)
    assert svg.startswith("<svg") and svg.count("<rect") == 3 and "2 % of L" in svg
