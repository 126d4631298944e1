"""From stripe pixels to 3-D points: camera rays, ray-plane intersection, turntable rotation undone."""

from __future__ import annotations

import numpy as np

from .scan_format import Camera, Laser, Turntable


def undistort(u: np.ndarray, v: np.ndarray, camera: Camera, iterations: int = 8):
    """Normalised image coordinates (x, y) of pixels (u, v), inverting OpenCV's lens model.

    The distortion is undone on the detected sub-pixel points themselves (fixed-point iteration),
    never by remapping whole images.
    """
    x0 = (np.asarray(u, float) - camera.cx) / camera.fx
    y0 = (np.asarray(v, float) - camera.cy) / camera.fy
    k1, k2, p1, p2, k3 = camera.distortion
    if not any((k1, k2, p1, p2, k3)):
        return x0, y0
    x, y = x0.copy(), y0.copy()
    for _ in range(iterations):
        r2 = x * x + y * y
        radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        x = (x0 - dx) / radial
        y = (y0 - dy) / radial
    return x, y


def project(points: np.ndarray, camera: Camera) -> np.ndarray:
    """Pixels (u, v) of table-frame points, with OpenCV's lens model (the inverse of pixel_rays)."""
    rot, centre = camera.rotation, camera.center
    pc = (np.asarray(points, float) - centre) @ rot  # table -> camera coordinates
    x, y = pc[:, 0] / pc[:, 2], pc[:, 1] / pc[:, 2]
    k1, k2, p1, p2, k3 = camera.distortion
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([camera.fx * xd + camera.cx, camera.fy * yd + camera.cy], axis=1)


def pixel_rays(u, v, camera: Camera) -> np.ndarray:
    """Unit ray directions in the turntable frame through continuous pixel coordinates (u, v)."""
    x, y = undistort(u, v, camera)
    d = np.stack([x, y, np.ones_like(x)], axis=1) @ camera.rotation.T
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def intersect_plane(origin: np.ndarray, dirs: np.ndarray, laser: Laser):
    """Points where rays from origin meet the laser plane, and the ray parameter t (> 0 in front)."""
    denom = dirs @ laser.normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((laser.point - origin) @ laser.normal) / denom
    t = np.where(np.abs(denom) > 1e-9, t, np.nan)
    return origin + dirs * t[:, None], t


def rotation_about_axis(angle_deg: float, axis: np.ndarray) -> np.ndarray:
    """3x3 rotation by angle_deg about the unit axis (right-hand rule)."""
    a = np.radians(angle_deg)
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * kx + (1 - np.cos(a)) * (kx @ kx)


def to_object_frame(points: np.ndarray, angle_deg, turntable: Turntable) -> np.ndarray:
    """Undo the turntable's rotation: table-frame points seen at angle_deg (one angle, or one per
    point) -> object frame (angle 0). Rodrigues' formula, vectorised over the points."""
    k = np.asarray(turntable.axis, float) / np.linalg.norm(turntable.axis)
    a = -np.radians(np.asarray(angle_deg, float))[..., None]
    p = np.asarray(points, float) - turntable.center
    cos, sin = np.cos(a), np.sin(a)
    return p * cos + np.cross(k, p) * sin + np.outer(p @ k, k) * (1 - cos) + turntable.center


def triangulate(u, v, angle_deg, camera: Camera, laser: Laser, turntable: Turntable):
    """Object-frame points for stripe pixels seen at turntable angle_deg (one angle, or one per
    pixel), which rays met the laser plane in front of the camera, and the camera position in the
    object frame for each point (its viewpoint, used to orient normals).
    """
    dirs = pixel_rays(u, v, camera)
    pts, t = intersect_plane(camera.center, dirs, laser)
    ok = np.isfinite(t) & (t > 0)
    angle = np.broadcast_to(np.asarray(angle_deg, float), ok.shape)[ok]
    obj = to_object_frame(pts[ok], angle, turntable)
    eye = to_object_frame(np.broadcast_to(camera.center, (len(angle), 3)), angle, turntable)
    return obj, ok, eye


def axial_radial(points: np.ndarray, turntable: Turntable) -> tuple[np.ndarray, np.ndarray]:
    """Height above the turntable surface along the axis, and distance from the axis."""
    rel = np.asarray(points) - turntable.center
    h = rel @ turntable.axis
    return h, np.linalg.norm(rel - np.outer(h, turntable.axis), axis=1)


def inside_volume(points: np.ndarray, turntable: Turntable, floor_margin: float) -> np.ndarray:
    """Points above the turntable surface (by floor_margin) and inside its working cylinder."""
    h, radial = axial_radial(points, turntable)
    return (h > floor_margin) & (h < turntable.height) & (radial < turntable.radius)
