import json

import pytest

from turntable_scanner.core.errors import InputError
from turntable_scanner.core.presets import available, load_preset, with_overrides


def test_shipped_presets_are_valid():
    assert {"default", "demo", "quick", "report-2020", "realistic"} <= set(available())
    for name in available():
        p = load_preset(name)
        assert p["capture"]["frames"] > 0 and p["reconstruct"]["detector"]


def test_report2020_preset_has_the_reports_defaults():
    r = load_preset("report-2020")
    assert r["capture"]["frames"] == 400 and r["capture"]["resolution_percent"] == 60
    assert (r["capture"]["resolution_x"], r["capture"]["resolution_y"]) == (1920, 1080)
    rc = r["reconstruct"]
    assert (rc["detector"], rc["threshold"], rc["window"], rc["pixel_skip"], rc["image_skip"], rc["mesher"]) == \
        ("report2020", 140.0, 5, 4, 1, "delaunay")
    assert rc["registration"] == "report2020"  # the report's Open3D registration, not this project's


@pytest.mark.parametrize("bad, field", [
    ({"capture": {"frames": 0}}, "capture.frames"),
    ({"capture": {"engine": "unreal"}}, "capture.engine"),
    ({"reconstruct": {"mesherr": "poisson"}}, "mesherr"),
    ({"rig": {"laser_angle_deg": "30"}}, "rig.laser_angle_deg"),
    ({"extra": {}}, "extra"),
    ({"capture": {"jpeg_quality": 0}}, "capture.jpeg_quality"),
    ({"capture": {"frame_format": "gif"}}, "capture.frame_format"),
    ({"capture": {"speckle_contrast": 1.5}}, "capture.speckle_contrast"),
    ({"capture": {"calib_laser_tilt_deg": "0.3"}}, "capture.calib_laser_tilt_deg"),
    ({"capture": {"blurpx": 1.0}}, "blurpx"),
])
def test_bad_presets_name_the_field(tmp_path, bad, field):
    path = tmp_path / "mine.json"
    path.write_text(json.dumps(bad))
    with pytest.raises(InputError) as exc:
        load_preset(path)
    assert field in str(exc.value) and "mine.json" in str(exc.value)


def test_unknown_preset_lists_the_choices():
    with pytest.raises(InputError, match="default"):
        load_preset("nope")


def test_overrides_are_validated():
    p = with_overrides(load_preset("quick"), **{"capture.frames": 5, "capture.engine": None})
    assert p["capture"]["frames"] == 5 and p["capture"]["engine"] == "eevee"
    with pytest.raises(InputError, match="capture.frames"):
        with_overrides(p, **{"capture.frames": -1})


def test_poses_and_laser_colour_are_validated():
    p = load_preset("default")
    assert with_overrides(p, **{"capture.poses": "auto"})["capture"]["poses"] == "auto"
    assert with_overrides(p, **{"capture.poses": 3})["capture"]["poses"] == 3
    assert with_overrides(p, **{"rig.laser_color": (0, 1, 0)})["rig"]["laser_color"] == [0.0, 1.0, 0.0]
    for dotted, bad in (("capture.poses", 4), ("capture.poses", "many"), ("rig.laser_color", [1, 0]),
                        ("rig.laser_color", [2, 0, 0])):
        with pytest.raises(InputError, match=dotted):
            with_overrides(p, **{dotted: bad})


@pytest.mark.parametrize("dotted, bad, expected", [
    ("capture.jpeg_quality", 101, "1 to 100"),
    ("capture.blur_px", -1.0, "0.0 to 20.0"),
    ("capture.sensor_full_well_e", -5, "0.0 to 10000000.0"),
    ("capture.calib_laser_tilt_deg", 12.0, "-10.0 to 10.0"),
    ("capture.frame_format", "bmp", "['tiff16', 'png8', 'jpeg']"),
    ("capture.texture", "marble", "['none', 'mesh', 'checker']"),
    ("capture.jpeg_subsampling", "4:1:1", "4:2:0"),
])
def test_realistic_capture_keys_name_the_field_and_the_range(dotted, bad, expected):
    with pytest.raises(InputError) as exc:
        with_overrides(load_preset("realistic"), **{dotted: bad})
    assert dotted in str(exc.value) and expected in str(exc.value)


def test_existing_presets_leave_every_realistic_condition_off():
    from turntable_scanner.core.sensor_effects import calibration_error, effects_from_preset
    for name in ("default", "demo", "quick", "report-2020"):
        p = load_preset(name)
        assert not effects_from_preset(p).active and not calibration_error(p)
        assert p["capture"].get("texture", "none") == "none"
