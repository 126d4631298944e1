"""core.sensor_effects: each image effect does what it says, and the calibration error is the one
asked for, with the truth recorded."""

import json

import numpy as np
import pytest

from conftest import synthetic_stripe_image
from turntable_scanner.core.detect import detect_subpixel, stripe_intensity
from turntable_scanner.core.errors import InputError
from turntable_scanner.core.images import read_raw
from turntable_scanner.core.presets import load_preset, with_overrides
from turntable_scanner.core.sensor_effects import (SensorEffects, apply_effects, effects_from_preset, noise_std,
                                                   split_laser, write_encoded_frame)


def _stripe_sigma(img, rows=slice(None)):
    """Per-row Gaussian sigma of the red stripe from its second moment (px)."""
    r = np.asarray(img[rows, :, 0], np.float64)
    u = np.arange(r.shape[1]) + 0.5
    m = (r * u).sum(1) / r.sum(1)
    return np.sqrt((r * (u[None] - m[:, None]) ** 2).sum(1) / r.sum(1)), m


@pytest.mark.parametrize("level", [0.05, 0.3, 0.8])
def test_shot_and_read_noise_follow_the_electron_model(level):
    fx = SensorEffects(full_well_e=7225.0, read_noise_e=12.0)
    img = np.full((300, 300, 3), level, np.float32)
    out = apply_effects(img, fx, frame_index=3)
    want = noise_std(fx, level)
    assert abs(out.std() / want - 1) < 0.03  # 270k samples: the std is known to < 1 %
    assert abs(out.mean() - level) < 0.1 * want  # unbiased
    assert want == pytest.approx(np.sqrt(level * 7225 + 144) / 7225)
    # at full scale, a 7225-electron well is the "3/255" of the realistic preset
    assert noise_std(SensorEffects(full_well_e=7225.0), 1.0) == pytest.approx(3 / 255, rel=1e-9)


def test_noise_grows_with_the_signal_and_gain_scales_it():
    img = np.concatenate([np.full((200, 200, 3), 0.02, np.float32), np.full((200, 200, 3), 0.4, np.float32)])
    out = apply_effects(img, SensorEffects(full_well_e=5000.0), 0)
    assert out[200:].std() > 3 * out[:200].std()  # shot noise: std ~ sqrt(signal)
    g = apply_effects(img, SensorEffects(full_well_e=5000.0, gain=2.0), 0)
    assert g[:200].mean() == pytest.approx(0.04, rel=0.02) and g[200:].mean() == pytest.approx(0.8, rel=0.01)
    assert g[:200].std() == pytest.approx(2 * np.sqrt(0.02 * 5000) / 5000, rel=0.05)
    assert apply_effects(np.full((4, 4, 3), 0.7, np.float32), SensorEffects(gain=2.0), 0).max() == 1.0  # clips


def test_read_noise_needs_a_full_well():
    p = with_overrides(load_preset("quick"), **{"capture.sensor_read_noise_e": 5.0})
    with pytest.raises(InputError, match="capture.sensor_read_noise_e"):
        effects_from_preset(p)


def test_blur_widens_a_stripe_as_its_sigma_predicts():
    img = synthetic_stripe_image(np.full(50, 100.25), sigma=2.0, peak=0.6, noise=0)
    out = apply_effects(img, SensorEffects(blur_px=1.5), 0)
    s0, m0 = _stripe_sigma(img)
    s1, m1 = _stripe_sigma(out, slice(5, -5))
    assert np.allclose(s1, np.sqrt(s0[0] ** 2 + 1.5 ** 2), rtol=0.02)
    assert np.allclose(m1, m0[0], atol=1e-3)  # the centre stays


def test_speckle_multiplies_the_laser_light_only():
    img = np.zeros((400, 400, 3), np.float32)
    img[..., :] = 0.1  # grey ambient
    img[..., 0] += 0.4  # laser light everywhere
    fx = SensorEffects(speckle_contrast=0.4, speckle_grain_px=1.0)
    out = apply_effects(img, fx, 7)
    factor = (out[..., 0] - 0.1) / 0.4
    assert factor.mean() == pytest.approx(1.0, abs=0.03) and factor.std() == pytest.approx(0.4, rel=0.1)
    assert np.allclose(out[..., 1:], 0.1)  # the ambient light is not speckled
    # grains: neighbouring pixels are correlated, pixels far apart are not
    f = factor - factor.mean()
    near = (f[:, 1:] * f[:, :-1]).mean() / f.var()
    far = (f[:, 10:] * f[:, :-10]).mean() / f.var()
    assert near > 0.5 and abs(far) < 0.05
    assert np.array_equal(apply_effects(img, fx, 7), out)  # seeded by the frame index
    assert not np.array_equal(apply_effects(img, fx, 8), out)
    assert np.array_equal(apply_effects(img, fx, 7, laser_on=False), img)  # laser-off frame: no laser, no speckle


def test_line_width_varies_along_the_stripe_and_keeps_its_centre():
    h = 400
    img = synthetic_stripe_image(np.full(h, 120.4), sigma=1.5, peak=0.6, noise=0)
    out = apply_effects(img, SensorEffects(line_width_jitter_px=2.0), 0)
    s, m = _stripe_sigma(out)
    extra = np.sqrt(np.maximum(s ** 2 - 1.5 ** 2, 0))
    assert extra.min() < 0.2 and extra.max() == pytest.approx(2.0, abs=0.15)
    assert np.abs(np.diff(extra)).max() < 0.2  # smooth along the line
    assert np.allclose(m, 120.4, atol=1e-3)
    # the laser's own line: the same width profile in every frame of that laser
    assert np.array_equal(apply_effects(img, SensorEffects(line_width_jitter_px=2.0), 5), out)


def test_split_laser_recovers_a_red_stripe_over_a_coloured_ambient():
    img = np.zeros((10, 10, 3), np.float32)
    img[..., 1] = img[..., 2] = 0.2
    img[..., 0] = 0.2 + np.linspace(0, 0.5, 10)
    s, c = split_laser(img, (1.0, 0.0, 0.0))
    assert np.allclose(s, np.linspace(0, 0.5, 10)[None]) and np.allclose(c, (1, 0, 0))


@pytest.mark.parametrize("fmt, quality, rms, worst", [("jpeg", 90, 0.1, 0.3), ("jpeg", 75, 0.2, 0.6),
                                                     ("png8", None, 0.05, 0.3)])
def test_8bit_frames_decode_and_the_stripe_is_found(tmp_path, fmt, quality, rms, worst):
    centres = 100 + 30 * np.sin(np.arange(200) / 25.0) + 0.37  # a stripe along a curved surface
    img = synthetic_stripe_image(centres, width=200, sigma=1.5, peak=0.7, noise=0) + 0.05  # ambient grey
    fx = SensorEffects(frame_format=fmt, **({"jpeg_quality": quality} if quality else {}))
    path = tmp_path / f"f{fx.suffix}"
    write_encoded_frame(path, np.clip(img, 0, 1), fx)
    assert not list(tmp_path.glob(".*"))  # written atomically: no temporary left
    raw = read_raw(path, 200, len(centres), fx.encoding)
    assert raw.pixels.dtype == np.uint8
    found = detect_subpixel(stripe_intensity(raw.linear()), threshold=0.08, min_support=0)
    assert len(found) >= 0.99 * len(centres)
    err = np.abs(found.u - centres[found.rows])
    assert np.sqrt(np.mean(err ** 2)) < rms and err.max() < worst


def test_effects_off_write_the_same_bytes_as_before(tmp_path):
    from turntable_scanner.core.images import write_frame
    img = synthetic_stripe_image(np.full(20, 50.0), width=100, noise=2 / 255)
    fx = effects_from_preset(load_preset("default"))
    assert not fx.active and fx.suffix == ".tif" and fx.encoding == "linear"
    assert np.array_equal(apply_effects(img, fx, 0), img)
    write_frame(tmp_path / "a.tif", img)
    write_encoded_frame(tmp_path / "b.tif", img, fx)
    assert (tmp_path / "a.tif").read_bytes() == (tmp_path / "b.tif").read_bytes()


def test_realistic_preset_holds_the_issues_moderate_levels():
    p = load_preset("realistic")
    fx = effects_from_preset(p)
    assert fx.frame_format == "jpeg" and fx.jpeg_quality == 90 and fx.blur_px == 1.0
    assert noise_std(fx, 1.0) == pytest.approx(3 / 255, rel=0.01)
    assert p["rig"]["ambient"] == 0.1 and p["capture"]["calib_laser_tilt_deg"] == 0.3
    assert 0 < fx.speckle_contrast <= 0.5 and p["capture"]["texture"] == "checker"


# ---------------------------------------------------------------- calibration error

def _tiny_scan(tmp_path, icosphere, tiny_preset, name, **over):
    from turntable_scanner.core.scan_format import load_scan
    from turntable_scanner.core.simulate import simulate_scan
    preset = with_overrides(tiny_preset, **{"capture.frames": 4, "capture.resolution_percent": 10, **over})
    simulate_scan(icosphere, tmp_path / name, preset, object_name="sphere")
    return load_scan(tmp_path / name / "scan_00"), json.loads((tmp_path / name / "scan_00" / "scan.json").read_text())


def _angle(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.degrees(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def test_calibration_error_is_written_to_scan_json_and_the_truth_recorded(tmp_path, icosphere, tiny_preset):
    clean, clean_json = _tiny_scan(tmp_path, icosphere, tiny_preset, "clean", **{"rig.lasers": 2})
    wrong, data = _tiny_scan(tmp_path, icosphere, tiny_preset, "wrong", **{
        "rig.lasers": 2, "capture.calib_laser_tilt_deg": 0.3, "capture.calib_laser_shift_mm": 1.0,
        "capture.calib_focal_pct": 2.0, "capture.calib_cx_px": 1.5, "capture.calib_cy_px": -2.0,
        "capture.calib_axis_tilt_deg": 0.2})
    assert "calibration" not in clean_json["truth"]
    truth = data["truth"]["calibration"]
    assert truth["error"]["calib_laser_tilt_deg"] == 0.3
    for k, (c, w, t) in enumerate(zip(clean.lasers, wrong.lasers, truth["lasers"])):
        assert np.allclose(t["normal"], c.normal) and np.allclose(t["point"], c.point)  # the rendered rig
        assert _angle(w.normal, c.normal) == pytest.approx(0.3, abs=1e-6)
        # 1 mm along the normal (metres); the laser's own position stays in the tilted plane
        assert (w.point - c.point) @ w.normal == pytest.approx(0.001, abs=1e-9)
        assert abs((c.point - w.point) @ w.normal + 0.001) < 1e-9
    # the two lasers lean opposite ways
    assert not np.allclose(np.cross(wrong.lasers[0].normal, clean.lasers[0].normal),
                           np.cross(wrong.lasers[1].normal, clean.lasers[1].normal))
    cam_c, cam_w = clean.camera, wrong.camera
    assert cam_w.fx == pytest.approx(1.02 * cam_c.fx) and cam_w.fy == pytest.approx(1.02 * cam_c.fy)
    assert (cam_w.cx - cam_c.cx, cam_w.cy - cam_c.cy) == pytest.approx((1.5, -2.0))
    assert truth["camera"]["fx"] == pytest.approx(cam_c.fx)
    assert _angle(wrong.turntable.axis, clean.turntable.axis) == pytest.approx(0.2, abs=1e-6)
    assert np.allclose(truth["turntable"]["axis"], clean.turntable.axis)
    # the frames are the true rig's: the same bytes as the correctly calibrated scan's
    for f in clean.frames:
        assert clean.frame_path(f).read_bytes() == wrong.frame_path(f).read_bytes()


def test_realistic_frames_are_8bit_jpeg_and_deterministic(tmp_path, icosphere, tiny_preset):
    over = {k: v for k, v in load_preset("realistic")["capture"].items()
            if k not in ("frames", "resolution_percent", "resolution_x", "resolution_y", "engine", "samples")}
    a, data = _tiny_scan(tmp_path, icosphere, tiny_preset, "a", **{f"capture.{k}": v for k, v in over.items()})
    b, _ = _tiny_scan(tmp_path, icosphere, tiny_preset, "b", **{f"capture.{k}": v for k, v in over.items()})
    assert data["image"]["encoding"] == "srgb" and data["render"]["effects"]["frame_format"] == "jpeg"
    assert all(f.file.endswith(".jpg") for f in a.frames)
    assert [a.frame_path(f).read_bytes() for f in a.frames] == [b.frame_path(f).read_bytes() for f in b.frames]
    assert len({a.frame_path(f).read_bytes() for f in a.frames}) == len(a.frames)
