import numpy as np

from turntable_scanner.core.cloud import small_clusters


def _patch(rng, centre, n_frames, per_frame):
    """A small patch of surface swept by the stripe: per_frame points on each of n_frames stripes."""
    pts = [np.c_[np.full(per_frame, centre[0] + 0.5 * f), centre[1] + 0.1 * np.arange(per_frame),
                 np.full(per_frame, centre[2])] for f in range(n_frames)]
    return np.concatenate(pts) + rng.normal(0, 1e-3, (n_frames * per_frame, 3)), np.repeat(np.arange(n_frames), per_frame)


def test_small_surface_patch_seen_in_many_frames_is_kept_a_clump_from_one_frame_is_not():
    rng = np.random.default_rng(0)
    main, main_f = _patch(rng, (0.0, 0.0, 0.0), 200, 60)  # 12000 points: the object's surface
    neck, neck_f = _patch(rng, (0.0, 0.0, 50.0), 30, 5)  # 150 points (1.2 % of all): a patch in 30 frames
    clump = np.array([0.0, 0.0, 100.0]) + rng.normal(0, 0.05, (60, 3))  # a reflection's clump, in one frame
    points = np.concatenate([main, neck, clump])
    frames = np.concatenate([main_f, neck_f + 1000, np.full(60, 7)])
    where = np.repeat([0, 1, 2], [len(main), len(neck), len(clump)])
    by_fraction = small_clusters(points, radius=1.0, min_fraction=0.02)
    assert by_fraction[where == 0].all() and not by_fraction[where > 0].any()  # the patch lost with the clump
    keep = small_clusters(points, radius=1.0, min_fraction=0.02, frames=frames, min_frames=5)
    assert keep[where < 2].all() and not keep[where == 2].any()


def test_clusters_link_within_the_radius_and_not_beyond_it():
    """Components are linked by gaps shorter than the radius (to within the cells' 0.43 radius):
    chains of points 0.5 apart are one component; two chains 2 radii apart are two."""
    rng = np.random.default_rng(1)
    chain = np.c_[np.arange(0, 50, 0.5), np.zeros(100), np.zeros(100)]
    dense = chain[:, None, :] + rng.normal(0, 0.01, (100, 8, 3))  # 8 points about each chain point
    a = dense.reshape(-1, 3)
    b = a + [0.0, 2.0, 0.0]  # 2 radii away
    points = np.concatenate([a, b])
    big = small_clusters(points, radius=1.0, min_fraction=0.6)  # keep only a component of >= 60 %
    assert not big.any()  # two components of 50 % each
    assert small_clusters(points, radius=1.0, min_fraction=0.45).all()
    assert small_clusters(points, radius=2.5, min_fraction=0.6).all()  # one component at radius 2.5
