"""One rig for every pose of a calibrated scan.

A scan without a calibration sizes its rig to the object as it lies in each pose (the camera's
distance and the working volume follow the pose's bounding cylinder, core.rig_geometry.build_rig).
A calibration holds for one rig only, as a real scanner has one: a calibrated scan (`scan
--calibration`, `--calibrate`, the panel's *Use This Calibration*) renders every pose with one rig,
sized to the union of the planned poses' bounding cylinders (the largest radius and the largest
height over the poses: the smallest working volume that holds the object in each of them), and
`calibrate MESH` sizes its rig the same way, from the same pose plan (`--poses`, `--pose-seed`).

calibration.json records what its rig was sized for (`rig_size`: the object, the preset and its
rig parameters, the image, the poses, the radius and height); a scan with that calibration checks
its own against it field by field, and that each of its poses fits the calibrated rig.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError
from .mesh_io import TriMesh

# the preset's rig parameters that place the camera and lasers (build_rig): a calibration made with
# other values is of another rig
GEOMETRY_KEYS = ("focal_mm", "sensor_mm", "laser_angle_deg", "camera_elevation_deg", "margin", "turntable_margin",
                 "lasers")
GEOMETRY_DEFAULTS = {"focal_mm": 50.0, "sensor_mm": 36.0, "laser_angle_deg": 30.0, "camera_elevation_deg": 20.0,
                     "margin": 1.1, "turntable_margin": 1.3, "lasers": 1}
FIT_RTOL = 1e-6  # a pose fits the rig when its radius and height are within this of the rig's (rounding)


def pose_plan(mesh: TriMesh, preset: dict, poses=None, seed: int = 0) -> list:
    """The poses `scan --poses` plans for `mesh` (default the preset's capture.poses); one pose
    (identity placement) for `1`."""
    from .poses import Pose, parse_spec, placement, plan_poses
    from .scannable import pose_coverage
    spec = preset["capture"].get("poses", 1) if poses is None else poses
    if parse_spec(spec) == []:
        return [Pose(0, "identity", np.eye(3), placement(mesh.vertices, np.eye(3)), 0.0)]
    return plan_poses(mesh, spec, seed, coverage=pose_coverage(preset))


def pose_extents(mesh: TriMesh, plan: list) -> list[tuple[float, float]]:
    """(radius, height) of the object's bounding cylinder about the axis in each pose of `plan`."""
    from .rig_geometry import place_on_turntable
    return [place_on_turntable(TriMesh(mesh.vertices @ p.placement[:3, :3].T + p.placement[:3, 3], mesh.faces))[1:]
            for p in plan]


def rig_size(extents: list[tuple[float, float]]) -> tuple[float, float]:
    """The one rig's (radius, height): the union of the poses' bounding cylinders."""
    return max(r for r, _ in extents), max(h for _, h in extents)


def geometry(preset: dict) -> dict:
    rig = preset["rig"]
    return {k: rig.get(k, GEOMETRY_DEFAULTS[k]) for k in GEOMETRY_KEYS}


def sizing_record(object_name: str, preset: dict, poses, seed: int, plan: list, extents: list) -> dict:
    """calibration.json's `rig_size` (and scan.json's render.rig_size): what the rig was sized for."""
    from .rig_geometry import image_size
    spec = preset["capture"].get("poses", 1) if poses is None else poses
    radius, height = rig_size(extents)
    return {"object": object_name, "preset": preset.get("name"), "image": list(image_size(preset)),
            "rig": geometry(preset), "poses": str(spec), "pose_seed": int(seed),
            "pose_labels": [p.label for p in plan], "pose_extents": [[r, h] for r, h in extents],
            "radius": radius, "height": height}


def check_calibration_rig(data: dict, mine: dict, path=None) -> tuple[float, float] | None:
    """The rig a scan renders with when it takes the calibration `data` (calibration.json): its
    `rig_size` (radius, height), after checking that the scan's (`mine`, a sizing_record) is the
    same rig: the same preset geometry and image, and the object fitting it in every pose (a pose
    too large for it is named). A calibration without `rig_size` (written before one rig for every
    pose) holds for a one-pose scan, sized as it is (None), and is refused for several poses."""
    rec = data.get("rig_size")
    n = len(mine["pose_extents"])
    if rec is None:
        if n > 1:
            raise InputError(f"this calibration does not record the rig it was sized for (written by an earlier "
                             f"version) and the scan has {n} poses, which render with one rig: calibrate again "
                             f"(`calibrate MESH --poses {mine['poses']}`) or scan with --poses 1", path, "rig_size")
        return None
    if list(rec.get("image") or []) != list(mine["image"]):
        raise InputError(f"differs: the calibration's frames are {rec.get('image')}, the scan's "
                         f"{mine['image']}: calibrate with the scan's preset and resolution", path, "rig_size.image")
    for key in GEOMETRY_KEYS:
        a, b = (rec.get("rig") or {}).get(key), mine["rig"][key]
        if a is None or not np.isclose(float(a), float(b)):
            raise InputError(f"differs: calibration {a}, scan {b} (preset {rec.get('preset')!r} "
                             f"against {mine['preset']!r}): calibrate with the scan's preset", path,
                             f"rig_size.rig.{key}")
    radius, height = float(rec["radius"]), float(rec["height"])
    for k, (r, h) in enumerate(mine["pose_extents"]):
        if r > radius * (1 + FIT_RTOL) or h > height * (1 + FIT_RTOL):
            what = "radius" if r > radius * (1 + FIT_RTOL) else "height"
            label = mine["pose_labels"][k]
            raise InputError(
                f"pose {k} ({label}) of {mine['object']!r} needs a working volume of radius "
                f"{r:.6g} and height {h:.6g}, the calibration's rig holds radius {radius:.6g} and height {height:.6g} "
                f"(sized for {rec.get('object')!r}, poses {rec.get('poses')!r}, seed {rec.get('pose_seed')}): "
                f"calibrate with this object and --poses {mine['poses']} --pose-seed {mine['pose_seed']}",
                path, f"rig_size.{what}")
    return radius, height
