"""Scanner geometry sized to an object: camera, line laser and turntable, as numbers.

Pure math shared by the Blender rig (which places objects from it) and the scan contract (which
records it). The object rests on the turntable (z = 0 is the turntable top) centred on the axis;
its bounding cylinder has radius r and height h.

Layout (turntable frame): the camera looks at the object's centre from azimuth -Y, raised by
`camera_elevation_deg`; the laser sits at the same distance and height, turned `laser_angle_deg`
about the axis, and fans a vertical sheet of light that contains the turntable axis (as in
FabScan and Ciclop), so each frame measures one profile of the object. With `lasers: 2` a second
laser sits at the mirror position (turned -laser_angle_deg), as on FabScanPi and Ciclop: laser 0
lights the stripe seen in the right half of the image, laser 1 the one in the left half.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .mesh_io import TriMesh
from .scan_format import Camera, Laser, Turntable


def image_size(preset: dict) -> tuple[int, int]:
    """The frame size in pixels of a preset's capture: its resolution times its percentage, truncated
    as Blender truncates it, at least 16 px."""
    cap = preset["capture"]
    pct = cap.get("resolution_percent", 100) / 100.0
    return (max(16, int(cap.get("resolution_x", 1920) * pct)), max(16, int(cap.get("resolution_y", 1080) * pct)))


def place_on_turntable(mesh: TriMesh) -> tuple[TriMesh, float, float]:
    """The mesh resting on z = 0, centred on the axis; and its bounding cylinder radius and height."""
    lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
    v = mesh.vertices - np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    return TriMesh(v, mesh.faces), float(np.linalg.norm(v[:, :2], axis=1).max()), float(hi[2] - lo[2])


UP = np.array([0.0, 0.0, 1.0])
# the spot's spread along the fan when its profile is smooth: the fan's ends (under 0.6 of the
# cone's half-width) keep over 99.9 % of the sheet's peak
SHEET_SPREAD = 10.0


@dataclass(frozen=True)
class RigGeometry:
    camera: Camera
    laser: Laser
    turntable: Turntable
    laser_matrix: np.ndarray  # 4x4 light object matrix (Blender: light shines along its local -Z)
    spot_size_rad: float
    laser_scale_x: float  # thin scale of the spot along its local X: the sheet's thickness
    laser_power_w: float
    focal_mm: float
    sensor_mm: float
    turntable_disc_radius: float
    lasers: tuple = ()  # every laser of the rig (laser 0 first)
    laser_matrices: tuple = ()  # the 4x4 light matrix of each laser in `lasers` (laser_matrix first)
    # the spot's scale along its local Y (the fan): > 1 spreads the cone along the sheet, so the
    # profile across the sheet is the same from the fan's middle to its ends
    laser_scale_y: float = 1.0
    laser_blend: float = 0.0  # Blender's spot blend: 0 a hard-edged sheet, 1 a smooth profile across it


def look_at_cv(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """4x4 camera-to-table matrix, OpenCV axes (x right, y down, z forward), for a level camera."""
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, UP)
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, z, eye
    return m


def cv_to_blender_camera(m: np.ndarray) -> np.ndarray:
    """Blender cameras look along local -Z with +Y up: flip the OpenCV y and z axes."""
    return m @ np.diag([1.0, -1.0, -1.0, 1.0])


def build_rig(radius: float, height: float, image_w: int, image_h: int, rig: dict) -> RigGeometry:
    """Place camera and laser so the object's bounding cylinder fills the frame with a margin.

    `rig` is a preset's rig section; fx = focal / sensor width * image width (square pixels).
    """
    if not (radius > 0 and height > 0):
        raise ValueError(f"object must have a positive size, found radius {radius}, height {height}")
    focal, sensor = float(rig.get("focal_mm", 50.0)), float(rig.get("sensor_mm", 36.0))
    fx = focal / sensor * image_w
    cx, cy = image_w / 2.0, image_h / 2.0
    half_fov = min(math.atan(cx / fx), math.atan(cy / fx))
    centre = np.array([0.0, 0.0, height / 2.0])
    bound = math.hypot(radius, height / 2.0)
    dist = float(rig.get("margin", 1.1)) * bound / math.sin(half_fov)
    elev = math.radians(float(rig.get("camera_elevation_deg", 20.0)))
    eye = centre + dist * np.array([0.0, -math.cos(elev), math.sin(elev)])
    camera = Camera(image_w, image_h, fx, fx, cx, cy, (0.0,) * 5, look_at_cv(eye, centre))

    a = math.radians(float(rig.get("laser_angle_deg", 30.0)))
    lpos, lx, shine = _laser_at(eye, centre, a)
    lm = _light_matrix(lpos, lx, shine)

    # The fan must reach the corners of the object's slice through the sheet plane.
    horiz = np.cross(UP, lx)
    corners = [np.array([0, 0, z]) + s * radius * horiz for z in (0.0, height) for s in (-1, 1)]
    half = max(math.acos(np.clip(np.dot((c - lpos) / np.linalg.norm(c - lpos), shine), -1, 1)) for c in corners)
    spot = min(2.0 * half * 1.15, math.radians(175.0))
    blend = float(rig.get("laser_profile_blend", 0.0))
    scale_y = 1.0
    if blend > 0.0:
        # A smooth profile fades from the cone's axis to its edge in every direction, so along the
        # fan too: spreading the cone along the sheet (local Y) keeps the whole fan at full
        # intensity while the thin direction (local X) carries the profile.
        scale_y = SHEET_SPREAD
    scale_x = sheet_scale_x(float(rig.get("stripe_width_px", 3.0)), fx, spot)
    # A Blender spot of power P gives a Lambertian surface of albedo rho a radiance of
    # P rho cos(theta) / (4 pi^2 d^2) (measured); laser_irradiance E sets P = 4 pi d^2 E.
    power = 4.0 * math.pi * dist ** 2 * float(rig.get("laser_irradiance", 6.0))
    color = tuple(float(c) for c in rig.get("laser_color", (1.0, 0.0, 0.0)))
    laser = Laser(0, lpos, lx, color, 650.0)
    lasers, matrices = (laser,), (lm,)
    if int(rig.get("lasers", 1)) == 2:
        lpos1, lx1, shine1 = _laser_at(eye, centre, -a)
        lasers = (laser, Laser(1, lpos1, lx1, color, 650.0))
        matrices = (lm, _light_matrix(lpos1, lx1, shine1))
    tmargin = float(rig.get("turntable_margin", 1.3))
    turntable = Turntable(radius=radius * tmargin, height=height * tmargin)
    return RigGeometry(camera, laser, turntable, lm, spot, scale_x, power, focal, sensor, radius * tmargin, lasers,
                       matrices, scale_y, blend)


def sheet_scale_x(width_px: float, fx: float, spot_rad: float) -> float:
    """The spot's scale along its local X that makes the sheet `width_px` image pixels thick, edge
    to edge, at the object: 2 d tan(spot/2) sx = width_px d / fx."""
    return width_px / (2.0 * fx * math.tan(spot_rad / 2.0))


def _light_matrix(lpos: np.ndarray, lx: np.ndarray, shine: np.ndarray) -> np.ndarray:
    """4x4 matrix of a Blender spot light at lpos shining along `shine`, its local X the sheet normal
    (the sheet is the light's local YZ plane)."""
    lz = -shine
    ly = np.cross(lz, lx)
    lm = np.eye(4)
    lm[:3, 0], lm[:3, 1], lm[:3, 2], lm[:3, 3] = lx, ly, lz, lpos
    return lm


def _laser_at(eye: np.ndarray, centre: np.ndarray, angle_rad: float):
    """Position, sheet normal (horizontal) and shine direction of a laser at the camera's distance
    and height, turned angle_rad about the turntable axis from the camera, aimed at the centre."""
    rz = np.array([[math.cos(angle_rad), -math.sin(angle_rad), 0], [math.sin(angle_rad), math.cos(angle_rad), 0],
                   [0, 0, 1]])
    lpos = centre + rz @ (eye - centre)
    shine = (centre - lpos) / np.linalg.norm(centre - lpos)
    lx = np.cross(shine, UP)
    return lpos, lx / np.linalg.norm(lx), shine


def cylinder_image_box(geo: RigGeometry, samples: int = 64) -> tuple[tuple[float, float], tuple[float, float]]:
    """The pixel box ((u0, v0), (u1, v1)) that the turntable's working cylinder covers on the image:
    where the object can appear, whatever the turntable's angle."""
    from .triangulate import project
    tt = geo.turntable
    a = np.linspace(0.0, 2.0 * math.pi, samples, endpoint=False)
    ring = np.stack([tt.radius * np.cos(a), tt.radius * np.sin(a), np.zeros_like(a)], 1)
    pts = np.vstack([ring, ring + np.array([0.0, 0.0, tt.height])]) + tt.center
    uv = project(pts, geo.camera)
    return (float(uv[:, 0].min()), float(uv[:, 1].min())), (float(uv[:, 0].max()), float(uv[:, 1].max()))
