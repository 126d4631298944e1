"""One rig for every pose of a calibrated scan (core.one_rig): sized to the union of the poses'
bounding cylinders, and a calibration's rig checked field by field against the scan's."""

import numpy as np
import pytest

from turntable_scanner.core import one_rig
from turntable_scanner.core.errors import InputError
from turntable_scanner.core.mesh_io import TriMesh
from turntable_scanner.core.presets import load_preset


def _box(x=1.0, y=0.5, z=2.0) -> TriMesh:
    v = np.array([[i * x, j * y, k * z] for i in (0, 1) for j in (0, 1) for k in (0, 1)], float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return TriMesh(v, f)


def _sizing(poses, preset=None, mesh=None, name="box"):
    preset = preset or load_preset("default")
    mesh = mesh or _box()
    plan = one_rig.pose_plan(mesh, preset, poses)
    return one_rig.sizing_record(name, preset, poses, 0, plan, one_rig.pose_extents(mesh, plan))


def test_the_rig_holds_the_object_in_every_pose():
    """Standing, the box is 2 tall; on its side (x90) 0.5 tall and wider: the one rig takes the
    largest radius and the largest height."""
    rec = _sizing("x90")
    (r0, h0), (r1, h1) = rec["pose_extents"]
    assert h0 == pytest.approx(2.0) and h1 == pytest.approx(0.5)
    assert r0 == pytest.approx(np.hypot(0.5, 0.25)) and r1 == pytest.approx(np.hypot(0.5, 1.0), rel=0.1)
    assert rec["radius"] == pytest.approx(max(r0, r1)) and rec["height"] == pytest.approx(2.0)
    assert rec["pose_labels"] == ["identity", "x90"] and rec["image"] == [960, 540]


def test_one_pose_is_sized_as_a_scan_without_a_calibration():
    from turntable_scanner.core.rig_geometry import place_on_turntable
    rec = _sizing("1")
    _, r, h = place_on_turntable(_box())
    assert (rec["radius"], rec["height"]) == pytest.approx((r, h))


def test_the_calibrations_rig_is_taken_when_every_pose_fits_it():
    cal = {"rig_size": _sizing("x90")}
    assert one_rig.check_calibration_rig(cal, _sizing("x90")) == (cal["rig_size"]["radius"], cal["rig_size"]["height"])
    # a one-pose scan of the same object fits the rig sized for two
    assert one_rig.check_calibration_rig(cal, _sizing("1"))[1] == pytest.approx(2.0)


def test_a_pose_too_large_for_the_calibrations_rig_is_named():
    cal = {"rig_size": _sizing("1")}
    with pytest.raises(InputError, match=r"field 'rig_size.radius': pose 1 \(x90\) of 'box'.*--poses x90") as e:
        one_rig.check_calibration_rig(cal, _sizing("x90"), "CAL/calibration.json")
    assert e.value.field == "rig_size.radius"


def test_another_presets_rig_or_image_is_named():
    cal = {"rig_size": _sizing("x90")}
    other = load_preset("default")
    other["rig"]["laser_angle_deg"] = 25.0
    with pytest.raises(InputError, match=r"field 'rig_size.rig.laser_angle_deg': differs: calibration 30.0, scan 25.0"):
        one_rig.check_calibration_rig(cal, _sizing("x90", other))
    other = load_preset("default")
    other["capture"]["resolution_percent"] = 25
    with pytest.raises(InputError, match=r"field 'rig_size.image': differs"):
        one_rig.check_calibration_rig(cal, _sizing("x90", other))


def test_a_calibration_without_its_rig_size_holds_for_one_pose_only():
    assert one_rig.check_calibration_rig({}, _sizing("1")) is None
    with pytest.raises(InputError, match="does not record the rig it was sized for"):
        one_rig.check_calibration_rig({}, _sizing("x90"))
