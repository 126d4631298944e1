"""Reading frames from disk as linear float RGB, with errors that name the frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def read_frame(path, width: int | None = None, height: int | None = None, encoding: str = "linear") -> np.ndarray:
    """Return the frame as float32 (height, width, 3) in [0, 1], linear light.

    16-bit TIFF (what the Blender rig writes, linear) is read with tifffile; PNG and JPEG (real
    cameras, 8-bit) with imageio. `encoding` says whether stored values are linear or sRGB.
    """
    path = Path(path)
    if not path.exists():
        raise InputError("frame file is missing", path)
    try:
        if path.suffix.lower() in (".tif", ".tiff"):
            import tifffile
            raw = tifffile.imread(path)
        else:
            import imageio.v3 as iio
            raw = iio.imread(path)
    except Exception as exc:  # every decoder has its own exception types
        raise InputError(f"cannot decode the image ({type(exc).__name__}: {exc}); the file is corrupt "
                         "or truncated: delete it and rerun the scan with --resume", path) from None
    if raw.ndim == 2:
        raw = np.repeat(raw[..., None], 3, axis=2)
    if raw.ndim != 3 or raw.shape[2] < 3:
        raise InputError(f"expected an RGB image, found shape {raw.shape}", path)
    if (width is not None and raw.shape[1] != width) or (height is not None and raw.shape[0] != height):
        raise InputError(f"image is {raw.shape[1]}x{raw.shape[0]}, scan.json says {width}x{height}", path)
    if raw.dtype == np.uint8:
        img = raw[..., :3].astype(np.float32) / 255.0
    elif raw.dtype == np.uint16:
        img = raw[..., :3].astype(np.float32) / 65535.0
    else:
        img = raw[..., :3].astype(np.float32)
    if encoding == "srgb":
        img = srgb_to_linear(img).astype(np.float32)
    return img
