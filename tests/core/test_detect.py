import numpy as np
import pytest

from conftest import synthetic_stripe_image
from turntable_scanner.core.detect import detect, detect_report2020, detect_subpixel, stripe_intensity, subpixel_runs


@pytest.mark.parametrize("peak", [0.8, 3.0], ids=["unsaturated", "saturated"])
def test_subpixel_detector_is_accurate_on_noisy_and_saturated_stripes(peak):
    rng = np.random.default_rng(1)
    centres = rng.uniform(50, 150, 400)
    img = synthetic_stripe_image(centres, peak=peak, sigma=2.0, noise=2 / 255)
    found = detect_subpixel(stripe_intensity(img), threshold=0.08, min_support=0)
    assert len(found) == len(centres)
    rms = np.sqrt(np.mean((found.u - centres[found.rows]) ** 2))
    assert rms <= 0.05
    assert np.all((found.confidence > 0) & (found.confidence <= 1))


def test_report2020_detector_is_integer_pixel_and_honours_pixel_skip():
    centres = np.linspace(60, 140, 40)
    img = synthetic_stripe_image(centres, peak=0.9, noise=0)
    found = detect_report2020(stripe_intensity(img), threshold=140, window=5, row_step=4)
    assert np.all(found.rows % 4 == 0)
    assert np.allclose(found.u - 0.5, np.round(found.u - 0.5))  # pixel centres only
    assert np.all(np.abs(found.u - centres[found.rows]) <= 0.5 + 1e-9)


def test_report2020_threshold_rejects_dim_rows():
    img = synthetic_stripe_image([100.0] * 8, peak=0.2, noise=0)  # 8-bit display value ~124 < 140
    assert len(detect_report2020(stripe_intensity(img), threshold=140, row_step=1)) == 0


def test_several_peaks_per_row_and_width_rejection():
    img = np.zeros((20, 200, 3), np.float32)
    img[:, 40:43, 0] = 1.0  # a stripe
    img[:, 120:124, 0] = 1.0  # a second stripe in every row (e.g. a second surface)
    img[:, 150:199, 0] = 1.0  # a 49 px wide blob: not a laser line
    found = detect_subpixel(stripe_intensity(img), threshold=0.1, max_width=20)
    per_row = np.bincount(found.rows, minlength=20)
    assert np.all(per_row == 2)
    assert set(np.round(found.u, 3)) == {41.5, 122.0}


def test_isolated_specks_without_neighbouring_rows_are_rejected():
    img = np.zeros((30, 100, 3), np.float32)
    img[:, 50:53, 0] = 1.0
    img[10, 10:12, 0] = 1.0  # a speck in one row only
    found = detect_subpixel(stripe_intensity(img), threshold=0.1)
    assert np.all(np.abs(found.u - 51.5) < 1e-9)


def test_background_subtraction_removes_a_red_object():
    bg = np.zeros((10, 80, 3), np.float32)
    bg[:, 10:30, 0] = 0.6  # a reddish object under ambient light
    img = bg.copy()
    img[:, 60:63, 0] += 0.7
    assert len(detect_subpixel(stripe_intensity(img), threshold=0.08, max_width=30)) == 20
    found = detect_subpixel(stripe_intensity(img, background=bg), threshold=0.08)
    assert np.allclose(found.u, 61.5)


def test_detect_dispatches_by_name_and_rejects_unknown():
    img = synthetic_stripe_image([100.0] * 10, noise=0)
    assert len(detect(stripe_intensity(img), {"detector": "subpixel"})) == 10
    with pytest.raises(ValueError, match="unknown detector"):
        detect(stripe_intensity(img), {"detector": "magic"})


def test_frame_without_laser_gives_no_points():
    assert len(detect_subpixel(np.zeros((10, 10)))) == 0


@pytest.mark.parametrize("dtype,encoding", [(np.uint16, "linear"), (np.uint8, "srgb"), (np.float32, "linear")])
@pytest.mark.parametrize("row_step", [1, 3])
@pytest.mark.parametrize("with_background", [False, True])
@pytest.mark.parametrize("color", [(1.0, 0.0, 0.0), (1.0, 1.0, 0.0)], ids=["red", "yellow"])
def test_detection_on_stored_pixels_equals_detection_on_the_converted_frame(dtype, encoding, row_step, with_background,
                                                                            color):
    """detect_frame converts only the pixels above threshold; it must find exactly what the
    detector finds on the whole frame converted to linear light (stripes, noise, a red object)."""
    from turntable_scanner.core.detect import detect_frame
    from turntable_scanner.core.images import RawFrame, linear_to_srgb
    lin = synthetic_stripe_image(100 + 25 * np.sin(np.arange(120) / 30), peak=1.5, noise=0.02, seed=4)
    bg = np.zeros_like(lin)
    bg[:, 20:60, 0] = 0.3
    lin = np.clip(lin + bg, 0, 1)
    if color != (1.0, 0.0, 0.0):
        lin[..., 1] = np.clip(lin[..., 0] - bg[..., 0] + lin[..., 1] * 0.1, 0, 1)  # a yellow stripe

    def stored(x):
        x = linear_to_srgb(x) if encoding == "srgb" else x
        if dtype == np.float32:
            return RawFrame(x.astype(np.float32), 1.0, encoding)
        top = np.iinfo(dtype).max
        return RawFrame(np.round(x * top).astype(dtype), 1.0 / top, encoding)

    frame, back = stored(lin), (stored(bg) if with_background else None)
    settings = {"detector": "subpixel", "threshold": 0.08, "min_width": 2, "pixel_skip": row_step}
    fast = detect_frame(frame, settings, back, color)
    slow = detect(stripe_intensity(frame.linear(), None if back is None else back.linear(), color), settings)
    assert len(fast) > 90 // row_step
    assert np.array_equal(fast.rows, slow.rows) and np.array_equal(fast.u, slow.u)
    assert np.array_equal(fast.confidence, slow.confidence)


def test_uncompressed_tiff_frames_read_like_compressed_ones(tmp_path):
    from turntable_scanner.core.images import read_frame, read_raw
    from turntable_scanner.core.images import write_frame
    img = synthetic_stripe_image([50.0] * 30, noise=0.01)
    write_frame(tmp_path / "a.tif", img, "deflate")
    write_frame(tmp_path / "b.tif", img, "none")
    assert read_raw(tmp_path / "b.tif").pixels.dtype == np.uint16
    assert (tmp_path / "b.tif").stat().st_size > (tmp_path / "a.tif").stat().st_size
    assert np.array_equal(read_frame(tmp_path / "a.tif"), read_frame(tmp_path / "b.tif"))


@pytest.mark.parametrize("peak", [0.8, 3.0], ids=["unsaturated", "saturated"])
def test_stripe_cut_by_an_edge_is_rejected_not_biased(peak):
    """A stripe crossing a depth edge: on the rows where the foreground's silhouette cuts the
    stripe's profile (the background behind it unlit), the cut run's centre of gravity lies off the
    true centre by up to a pixel and more; the two-sided test drops those runs and keeps the rest."""
    rng = np.random.default_rng(3)
    centres = rng.uniform(80, 120, 60)
    img = synthetic_stripe_image(centres, peak=peak, sigma=1.5, noise=1 / 255)
    shift = rng.integers(0, 2, centres.size)  # the edge 0-1 px before the centre
    cut = np.zeros(centres.size, bool)
    cut[20:40] = True
    for r in range(20, 30):  # the silhouette: beyond it, the unlit background
        img[r, int(np.floor(centres[r])) - shift[r]:, 0] = 0.0
    for r in range(30, 40):  # cut from the other side
        img[r, :int(np.floor(centres[r])) + 1 + shift[r], 0] = 0.0
    intensity = stripe_intensity(img)
    naive = detect_subpixel(intensity, threshold=0.08, min_width=2, min_support=0)
    naive_err = np.abs(naive.u - centres[naive.rows])
    assert naive_err[cut[naive.rows]].max() > 0.5  # what the cut does without the test
    assert np.array_equal(naive.cut_flags(), cut[naive.rows])  # the cut runs are flagged, not dropped
    found = detect_subpixel(intensity, threshold=0.08, min_width=2, min_support=0, two_sided=True)
    assert set(found.rows) == set(np.flatnonzero(~cut))  # every whole profile kept, every cut one dropped
    assert np.abs(found.u - centres[found.rows]).max() < 0.1
    # cut_at_edge: a cut run is placed on the edge that cut it (the outer border of its last lit
    # pixel): the centre lies at or past the edge, the centre of gravity of what is left before it
    flat = np.ascontiguousarray(intensity).ravel()
    idx = np.flatnonzero(flat > 0.08)
    edge = subpixel_runs(idx, flat[idx], intensity.shape, 0.08, min_width=2, min_support=0,
                         intensity_at=lambda i: flat[i], cut_at_edge=True)
    edge_err = np.abs(edge.u - centres[edge.rows])
    assert set(edge.rows) == set(naive.rows)
    c = cut[edge.rows]
    assert np.all(edge_err[c] <= naive_err[c] + 1e-9) and edge_err[c].max() < 2.0
    assert edge_err[c].mean() < naive_err[c].mean() - 0.5
    assert np.abs(edge.u - naive.u)[~cut[edge.rows]].max() == 0.0  # whole profiles unchanged


def test_two_sided_keeps_flat_plateaus_and_fading_runs_and_is_a_preset_setting():
    img = np.zeros((20, 200, 3), np.float32)
    img[:, 40:43, 0] = 1.0  # a hard-edged plateau: symmetric, its centre is its middle
    assert np.allclose(detect_subpixel(stripe_intensity(img), threshold=0.1, two_sided=True).u, 41.5)
    ramp = np.zeros((20, 200, 3), np.float32)
    ramp[:, 60:64, 0] = [0.2, 0.4, 0.6, 0.8]  # rises to an edge: one-sided
    for two_sided, n in ((False, 20), (True, 0)):
        settings = {"detector": "subpixel", "threshold": 0.1, "two_sided": two_sided}
        assert len(detect(stripe_intensity(ramp), settings)) == n
    ramp[:, 64, 0] = 0.09  # the same ramp fading out below the threshold: not cut by an edge, kept
    assert len(detect(stripe_intensity(ramp), {"detector": "subpixel", "threshold": 0.1, "two_sided": True})) == 20


def test_stripe_running_steeply_across_the_image_is_kept():
    """A stripe at a grazing view (inside a vase's neck) crosses each row at a slant: its centre
    moves 5 px from row to row, more than max_jump, but by less than its run's width."""
    rows = np.arange(40)
    centres = 20.0 + 5.0 * rows + 0.3
    u = np.arange(260) + 0.5
    across = (u[None, :] - centres[:, None]) / np.sqrt(1 + 5.0 ** 2)  # distance from the line
    img = np.zeros((40, 260, 3), np.float32)
    img[..., 0] = 0.8 * np.exp(-0.5 * (across / 0.5) ** 2)
    found = detect_subpixel(stripe_intensity(img), threshold=0.08, min_width=2, max_jump=3.0)
    assert set(found.rows) == set(rows)
    assert np.abs(found.u - centres[found.rows]).max() < 0.05


def test_stripe_crossing_rows_at_a_shallow_angle_is_kept_and_specks_are_not():
    """Inside a vase's neck seen through its opening the stripe runs almost along the rows: each
    row's run is several pixels wide and the next row's starts about a run's width further. Two
    runs are continuous when their pixels come within max_jump of each other (centres within
    max_jump plus both half widths); measured on this centre distance alone, with the run's own
    half width only, every run here (7 px apart, 6 px wide) would be rejected."""
    rows = np.arange(30)
    centres = 20.0 + 7.0 * rows + 0.3
    u = np.arange(260) + 0.5
    across = (u[None, :] - centres[:, None]) / np.sqrt(1 + 7.0 ** 2)
    img = np.zeros((40, 260, 3), np.float32)
    img[:30, :, 0] = 0.8 * np.exp(-0.5 * (across / 0.2) ** 2)
    img[30, 150:152, 0] = 0.5  # a speck 12 px and more from the last rows' runs
    img[36, 100:102, 0] = 0.5  # an isolated speck
    found = detect_subpixel(stripe_intensity(img), threshold=0.08, min_width=2, max_jump=3.0)
    assert set(found.rows) == set(rows)
    assert np.abs(found.u - centres[found.rows]).max() < 0.05


def test_cut_flank_drop_drops_cut_runs_rising_from_low_and_keeps_the_others_flagged():
    """A run rising from 0.1 of its peak to a cut is the flank of a stripe cut near its centre (its
    centre of gravity lies a pixel and more off): cut_flank_drop 0.3 drops it. A cut run that
    starts at 0.6 of its peak is kept, flagged as cut; whole profiles are untouched."""
    from turntable_scanner.core.detect import detect_frame
    from turntable_scanner.core.images import RawFrame
    img = np.zeros((30, 200, 3), np.float32)
    img[0:10, 50:55, 0] = [0.08, 0.16, 0.32, 0.56, 0.8]  # steep flank, nothing past its peak end
    img[10:20, 100:103, 0] = [0.48, 0.64, 0.8]  # starts high: kept, flagged
    img[20:30, 150:155, 0] = [0.2, 0.6, 0.8, 0.6, 0.2]  # a whole profile
    for drop, rows in ((0.0, set(range(30))), (0.3, set(range(10, 30)))):
        found = detect_frame(RawFrame(img, 1.0), {"detector": "subpixel", "threshold": 0.05, "min_width": 2,
                                                   "cut_flank_drop": drop})
        assert set(found.rows) == rows
        # the whole profile's first row, where its stripe starts in the image, is as bright as the
        # row it continues: lit over its whole height, not cut (test_end_row_cut_when_dimmer...)
        assert np.array_equal(found.cut_flags(), found.rows < 20)


def test_end_row_is_cut_when_dimmer_than_the_row_it_continues():
    """A stripe that an edge or a shadow ends along its length leaves a last row lit over part of
    its height: dimmer than the row it continues, and its centre may be off, so it is flagged cut.
    A last row as bright as the one beside it is lit over its whole height (a dot of two rows on a
    micro-shadowed surface): its centre is the stripe's, not flagged. Where the image cuts the
    stripe (its first and last rows), nothing is flagged."""
    x = np.arange(120, dtype=float)
    profile = 0.8 * np.exp(-0.5 * ((x - 30.3) / 1.0) ** 2)
    img = np.zeros((40, 120, 3), np.float32)
    img[5:15, :, 0] = profile  # ends at rows 5 and 14 at full brightness
    img[20:30, :, 0] = np.roll(profile, 40)
    img[19, :, 0] = 0.4 * np.roll(profile, 40)  # lit over half its height: half as bright
    img[29, :, 0] = 0.7 * np.roll(profile, 40)  # 0.7 of the row beside: under END_ROW_FRACTION 0.75
    img[35:40, :, 0] = np.roll(profile, 80)  # its last row is the image's
    found = detect_subpixel(stripe_intensity(img), threshold=0.08, min_width=2)
    assert set(found.rows) == set(range(5, 15)) | set(range(19, 30)) | set(range(35, 40))
    assert set(found.rows[found.cut_flags()]) == {19, 29}
    assert np.abs(found.u[found.rows < 15] - 30.8).max() < 0.05


def test_two_stripes_in_one_run_are_split_and_flagged_not_averaged():
    """Where the stripe on an edge meets the stripe on the surface behind it, a row holds two
    profiles side by side, merged into one run with a dip between them. The run's centre of gravity
    would lie between the two stripes; instead each side is its own run, flagged as cut (it holds
    the other's light in its flank), and a single profile with noise on it is neither split nor
    flagged."""
    x = np.arange(60, dtype=float)
    rows = 12
    img = np.zeros((rows, 60, 3), np.float32)
    img[:, :, 0] = np.clip(0.9 * np.exp(-0.5 * ((x - 20.0) / 0.8) ** 2)
                           + 1.2 * np.exp(-0.5 * ((x - 24.0) / 0.8) ** 2), 0, 1)
    found = detect_subpixel(stripe_intensity(img), threshold=0.08, min_support=0)
    assert len(found) == 2 * rows and found.cut_flags().all()
    u = np.sort(found.u.reshape(rows, 2), axis=1)
    assert np.abs(u[:, 0] - 20.5).max() < 0.1 and np.abs(u[:, 1] - 24.5).max() < 0.1
    rng = np.random.default_rng(0)
    single = np.zeros((rows, 60, 3), np.float32)
    single[:, :, 0] = np.clip(1.5 * np.exp(-0.5 * ((x - 30.0) / 2.0) ** 2), 0, 1) * rng.uniform(0.8, 1.0, (rows, 60))
    one = detect_subpixel(stripe_intensity(single), threshold=0.08, min_support=0)
    assert len(one) == rows and not one.cut_flags().any()
    assert np.abs(one.u - 30.5).max() < 0.3


def test_the_flank_of_a_stripe_cut_beside_another_stripe_is_flagged():
    """The bird bath's rim (frame 216 of its side pose, row 383): the near stripe cut at its peak
    by the rim, one pixel under the threshold (but not dark: more than CUT_FRACTION of the flank's
    dim peak), then the stripe on the surface behind. The flank rises to an edge and stops beside
    another stripe: cut, like the far stripe's run, which starts at its peak."""
    img = np.zeros((8, 40, 3), np.float32)
    img[:, 10:18, 0] = [0.01, 0.12, 0.33, 0.04, 0.98, 0.98, 0.37, 0.02]
    found = detect_subpixel(stripe_intensity(img), threshold=0.08, min_support=0)
    assert len(found) == 16 and found.cut_flags().all()
    img[:, 13, 0] = 0.0  # whole profiles apart are not cut
    img[:, 10:13, 0] = [0.12, 0.33, 0.12]
    img[:, 14:18, 0] = [0.0, 0.5, 0.98, 0.37]
    assert not detect_subpixel(stripe_intensity(img), threshold=0.08, min_support=0).cut_flags().any()


def test_a_run_dimmer_than_the_stripe_in_the_same_place_a_frame_before_is_the_sheets_fringe():
    """Where the sheet leaves a surface at an edge, the next frame's sheet centre lies behind the
    edge and its tail lights the near side: a whole profile, dimmer, in the same place (the skull's
    side pose, frame 288: 0.10 / 0.42 / 0.17 where frame 287 saturated). A stripe that moved, or
    that stays as bright, is not."""
    from turntable_scanner.core.detect import StripePoints, fringe_runs
    ones = np.ones(3)
    before = StripePoints(np.array([10, 11, 12]), np.array([50.0, 50.2, 50.4]), ones, np.zeros(3, bool),
                          np.array([1.0, 1.0, 1.0]))
    after = StripePoints(np.array([10, 11, 12, 13]), np.array([50.5, 50.6, 53.0, 70.0]), np.ones(4),
                         np.zeros(4, bool), np.array([0.42, 0.9, 0.3, 0.2]))
    a, b = fringe_runs(before, after)
    assert not a.any() and b.tolist() == [True, False, False, False]
    a, b = fringe_runs(after, before)  # either order
    assert a.tolist() == [True, False, False, False] and not b.any()
    no_peak = StripePoints(after.rows, after.u, after.confidence)  # the report's detector: none
    assert not fringe_runs(before, no_peak)[1].any()
