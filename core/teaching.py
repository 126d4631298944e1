"""One frame, stage by stage, for teaching: the laser image, the detected stripe pixels, the camera
rays through them, where the rays meet the laser plane, and the object-frame points they give.

The same functions as the reconstruction (core.detect, core.triangulate), kept apart stage by
stage so each can be shown; `CloudBuilder.add_frame` runs them fused for speed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .detect import StripePoints, detect, stripe_intensity
from .images import RawFrame
from .scan_format import Frame, Scan
from .triangulate import inside_volume, intersect_plane, pixel_rays, to_object_frame


@dataclass(frozen=True)
class FrameStages:
    frame: Frame
    intensity: np.ndarray  # laser intensity image (rows top-down)
    stripes: StripePoints  # detected stripe centres (row, sub-pixel u)
    origin: np.ndarray  # camera centre, turntable frame at the frame's angle
    directions: np.ndarray  # unit ray per stripe point, turntable frame
    hits: np.ndarray  # where each ray meets the laser plane (nan when it does not, in front)
    kept: np.ndarray  # bool per stripe point: a hit inside the working volume (what the cloud keeps)
    points: np.ndarray  # the kept hits rotated back into the object frame (angle 0)


def frame_stages(scan: Scan, frame: Frame, rgb: np.ndarray, settings: dict,
                 background: np.ndarray | None = None) -> FrameStages:
    """Every stage of one frame's reconstruction; `settings` is a preset's reconstruct section.
    The frame (and background) as linear RGB, or as stored (core.images.RawFrame)."""
    rgb, background = (x.linear() if isinstance(x, RawFrame) else x for x in (rgb, background))
    laser = scan.laser(frame.laser_id)
    intensity = stripe_intensity(rgb, background, laser.color)
    stripes = detect(intensity, settings)
    dirs = pixel_rays(stripes.u, stripes.rows + 0.5, scan.camera)
    hits, t = intersect_plane(scan.camera.center, dirs, laser)
    ok = np.isfinite(t) & (t > 0)
    hits = np.where(ok[:, None], hits, np.nan)
    from .cloud_builder import floor_margin
    tt = scan.turntable
    obj = to_object_frame(np.nan_to_num(hits), frame.angle_deg, tt)
    kept = ok & inside_volume(obj, tt, floor_margin(scan, settings))
    return FrameStages(frame, intensity, stripes, scan.camera.center.copy(), dirs, hits, kept, obj[kept])
