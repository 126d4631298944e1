"""How far a calibration is from the rig that rendered its frames (a simulator knows the truth).

- reprojection RMS (px) of the corners under the calibrated model;
- fx, fy (% of the truth), cx, cy (px, signed);
- distortion: the largest error over the image (a grid of pixels) of the displacement each lens
  model predicts (distorted minus undistorted position, each model with its own camera matrix), px;
- the turntable axis: its direction (degrees), its position (the largest distance between the two
  axis lines over the working height, % of L) and the plate's height along it (% of L);
- each laser plane: its normal (degrees) and its offset (% of L: how far the calibrated plane lies
  from the true plane's point nearest the axis at mid-height).

Geometry is compared in the camera frame, as each calibration sees it through its own pixels: the
true geometry is first turned by the rotation that maps each pixel's true ray onto its calibrated
ray (least squares over the image). A principal point off by d px turns the calibrated camera's
axes by about d / f against the true ones while every pixel still sees the same point of the scene;
that turn moves nothing in a scan, and would otherwise read as the axis and the planes moved
sideways by d / f times their distance. L is the object's longest axis (core.evaluate's).
"""

from __future__ import annotations

import math

import numpy as np

from .scan_format import Camera

GRID = 24  # pixels per image side sampled for the distortion and ray alignment


def _pixel_grid(cam: Camera, n: int = GRID) -> np.ndarray:
    u, v = np.meshgrid(np.linspace(0.5, cam.width - 0.5, n), np.linspace(0.5, cam.height - 0.5, n))
    return np.stack([u.ravel(), v.ravel()], axis=1)


def _rays(pix: np.ndarray, cam: Camera) -> np.ndarray:
    """Unit rays in camera coordinates through pixels (scan.json convention)."""
    from .triangulate import undistort
    x, y = undistort(pix[:, 0], pix[:, 1], cam)
    d = np.stack([x, y, np.ones_like(x)], axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def displacement(pix: np.ndarray, cam: Camera) -> np.ndarray:
    """(n, 2) distorted minus undistorted pixel position of each pixel under cam's lens model."""
    from .triangulate import undistort
    x, y = undistort(pix[:, 0], pix[:, 1], cam)
    ideal = np.stack([cam.fx * x + cam.cx, cam.fy * y + cam.cy], axis=1)
    return pix - ideal


def ray_alignment(true_cam: Camera, cam: Camera) -> np.ndarray:
    """The rotation (camera coordinates) taking each pixel's true ray onto its calibrated ray."""
    from scipy.spatial.transform import Rotation
    pix = _pixel_grid(true_cam)
    rot, _ = Rotation.align_vectors(_rays(pix, cam), _rays(pix, true_cam))
    return rot.as_matrix()


def _deg(a: np.ndarray, b: np.ndarray, unsigned: bool = False) -> float:
    c = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
    return math.degrees(math.acos(min(1.0, abs(c) if unsigned else max(-1.0, c))))


def score(result, true_camera: Camera, true_lasers: list, true_turntable, longest_axis: float) -> dict:
    """Errors of a CalibrationResult (core.calibration) against the true rig (in the truth's own
    turntable frame), lengths in % of `longest_axis`."""
    cam = result.camera
    L = float(longest_axis)
    pix = _pixel_grid(true_camera)
    dist_err = float(np.linalg.norm(displacement(pix, cam) - displacement(pix, true_camera), axis=1).max())
    align = ray_alignment(true_camera, cam)
    to_cam = np.linalg.inv(true_camera.cam_to_table)  # truth: table -> camera

    def tc(p, w=1.0):  # truth table frame -> estimated camera frame (rays aligned)
        return align @ (to_cam[:3, :3] @ np.asarray(p, float) + w * to_cam[:3, 3])

    a_true = tc(true_turntable.axis, 0.0)
    o_true = tc(true_turntable.center)
    a_est, o_est = result.axis_c, result.origin_c
    heights = np.linspace(0.0, float(true_turntable.height), 5)

    def line_gap(h):  # distance of the true axis point at height h from the calibrated axis line
        p = o_true + h * a_true - o_est
        return float(np.linalg.norm(p - (p @ a_est) * a_est))

    mid = o_true + a_true * 0.5 * float(true_turntable.height)
    lasers = []
    fits = {f.laser_id: f for f in result.laser_fits}
    for la in true_lasers:
        f = fits.get(la.id)
        if f is None:
            continue
        n_t, p_t = tc(la.normal, 0.0), tc(la.point)
        q = mid - ((mid - p_t) @ n_t) * n_t  # the true plane's point nearest the axis at mid-height
        lasers.append({"laser": int(la.id), "normal_deg": _deg(n_t, f.normal_c, unsigned=True),
                       "offset_pct_L": 100.0 * abs(float((q - f.point_c) @ f.normal_c)) / L,
                       "plane_rms_pct_L": 100.0 * f.rms / L})
    return {
        "longest_axis": L,
        "reprojection_rms_px": float(result.reprojection_rms),
        "fx_pct": 100.0 * (cam.fx / true_camera.fx - 1.0), "fy_pct": 100.0 * (cam.fy / true_camera.fy - 1.0),
        "cx_px": cam.cx - true_camera.cx, "cy_px": cam.cy - true_camera.cy,
        "distortion_px": dist_err,
        "camera_turn_deg": math.degrees(math.acos(min(1.0, (np.trace(align) - 1.0) / 2.0))),
        "axis_deg": _deg(a_true, a_est),
        "axis_position_pct_L": 100.0 * max(line_gap(h) for h in heights) / L,
        "plate_height_pct_L": 100.0 * float((o_est - o_true) @ a_est) / L,
        "lasers": lasers,
    }


# the bars of a clean simulated calibration of the default rig (realistic capture: twice these)
BARS = {"reprojection_rms_px": 0.2, "fx_pct": 0.2, "fy_pct": 0.2, "cx_px": 1.5, "cy_px": 1.5, "axis_deg": 0.1,
        "axis_position_pct_L": 0.1, "plate_height_pct_L": 0.1, "normal_deg": 0.1, "offset_pct_L": 0.1}


def judge(scores: dict, factor: float = 1.0) -> dict:
    """{name: (value, bar, within)} of each score against BARS x factor (lasers as laser_K_name)."""
    out = {}
    for k, bar in BARS.items():
        if k in scores:
            out[k] = (scores[k], bar * factor, abs(scores[k]) <= bar * factor)
    for la in scores.get("lasers", []):
        for k in ("normal_deg", "offset_pct_L"):
            out[f"laser_{la['laser']}_{k}"] = (la[k], BARS[k] * factor, abs(la[k]) <= BARS[k] * factor)
    return out
