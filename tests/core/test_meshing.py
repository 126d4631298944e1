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
