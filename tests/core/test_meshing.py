import numpy as np

from turntable_scanner.core.cloud import along_stripes, mean_spacing


def _sphere_stripes(frames=120, dense=0.01, sparse=0.12):
    """A unit sphere swept by a stripe per meridian (one frame each), sampled every `dense` radians
    of latitude, every `sparse` above latitude 40 degrees (seen at a grazing angle there)."""
    lat = np.concatenate([np.arange(-1.4, np.radians(40), dense), np.arange(np.radians(40), 1.4, sparse)])
    lon = np.linspace(0, 2 * np.pi, frames, endpoint=False)
    la, lo = np.meshgrid(lat, lon)
    pts = np.c_[(np.cos(la) * np.cos(lo)).ravel(), (np.cos(la) * np.sin(lo)).ravel(), np.sin(la).ravel()]
    return pts, np.repeat(np.arange(frames), len(lat))


def test_points_along_sparse_stripes_keep_poisson_surface_that_the_trim_cut_away():
    from turntable_scanner.core.meshing import build_mesh
    from turntable_scanner.core.evaluate import point_to_mesh
    pts, frames = _sphere_stripes()
    normals = pts.copy()
    along = mean_spacing(pts)
    spacing = max(along, 0.5 * 2 * np.pi / 120)  # the trim's sampling distance: half the gap between meridians
    settings = {"mesher": "poisson", "poisson_depth": 7, "poisson_trim": 1.5}
    rng = np.random.default_rng(0)
    v = rng.normal(size=(4000, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    cap = v[(v[:, 2] > np.sin(np.radians(45))) & (v[:, 2] < np.sin(np.radians(75)))]  # in the sparse stretch
    plain = build_mesh(pts, normals, settings, spacing)
    support = along_stripes(pts, frames, along, 0.5, normals)
    filled = build_mesh(pts, normals, settings, spacing, support=support)
    d_plain, d_filled = point_to_mesh(cap, plain), point_to_mesh(cap, filled)
    assert np.mean(d_plain < 0.005) < 0.5  # trimmed into strips along the sparse samples
    assert np.mean(d_filled < 0.005) > 0.9
    assert np.abs(np.linalg.norm(filled.vertices, axis=1) - 1).max() < 0.02  # and nothing invented off the sphere


def test_poisson_in_two_halves_is_the_whole_surface_welded_along_the_cut(monkeypatch):
    """poisson_surface with a pool cuts a large cloud in two, solves each half on the whole
    cloud's octree and welds them: a closed surface stays closed (every edge between two faces),
    within a fraction of a cell of the one solve; the same mesh, threads or one after the other."""
    from concurrent.futures import ThreadPoolExecutor
    from turntable_scanner.core import meshing
    from scipy.spatial import cKDTree
    rng = np.random.default_rng(0)
    n = rng.normal(size=(30000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    pts = n * np.array([1.6, 1.0, 0.8])  # an ellipsoid, longest along x (the cut's axis)
    nrm = n / np.array([1.6, 1.0, 0.8])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    monkeypatch.setattr(meshing, "SPLIT_MIN_POINTS", 10000)
    depth = 6
    whole = meshing.poisson_surface(pts, nrm, depth)
    with ThreadPoolExecutor(max_workers=2) as pool:
        split = meshing.poisson_surface(pts, nrm, depth, pool)
        again = meshing.poisson_surface(pts, nrm, depth, pool, wait=False)()
    assert np.array_equal(split.vertices, again.vertices) and np.array_equal(split.faces, again.faces)
    edges = np.sort(np.concatenate([split.faces[:, [0, 1]], split.faces[:, [1, 2]], split.faces[:, [2, 0]]]), axis=1)
    _, count = np.unique(edges, axis=0, return_counts=True)
    assert (count == 2).all()  # closed: no crack along the cut
    cell = meshing.poisson_cell(pts, depth)
    d, _ = cKDTree(whole.vertices).query(split.vertices)
    assert np.percentile(d, 99) < 0.2 * cell and d.max() < cell
    assert abs(len(split.vertices) - len(whole.vertices)) < 0.01 * len(whole.vertices)
