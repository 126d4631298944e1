import numpy as np
import pytest

from conftest import synthetic_stripe_image
from turntable_scanner.core.detect import detect, detect_report2020, detect_subpixel, stripe_intensity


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
