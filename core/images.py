"""Reading frames from disk as linear float RGB, with errors that name the frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError


def srgb_to_linear(x: np.ndarray) -> np.ndarray:
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055)


def orient_image(img: np.ndarray, ops=()) -> np.ndarray:
    """Apply scan.json `image.orient` operations in order (views, no copy): "transpose" swaps rows
    and columns (OpenCV cv2.transpose), "hflip" mirrors left-right (cv2.flip 1), "vflip" top-bottom."""
    for op in ops:
        img = np.swapaxes(img, 0, 1) if op == "transpose" else img[:, ::-1] if op == "hflip" else img[::-1]
    return img


def unorient_image(img: np.ndarray, ops=()) -> np.ndarray:
    """The stored frame whose orient_image(., ops) is img (each operation is its own inverse)."""
    return orient_image(img, tuple(reversed(tuple(ops))))


def read_frame(path, width: int | None = None, height: int | None = None, encoding: str = "linear",
               orient=()) -> np.ndarray:
    """Return the frame as float32 (height, width, 3) in [0, 1], linear light.

    16-bit TIFF (what the Blender rig writes, linear) is read with tifffile; PNG and JPEG (real
    cameras, 8-bit) with imageio. `encoding` says whether stored values are linear or sRGB;
    `orient` (scan.json image.orient) turns the stored frame before its size is checked.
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
    if orient:
        raw = np.ascontiguousarray(orient_image(raw, orient))
    if (width is not None and raw.shape[1] != width) or (height is not None and raw.shape[0] != height):
        turned = f" after image.orient {list(orient)}" if orient else ""
        raise InputError(f"image is {raw.shape[1]}x{raw.shape[0]}{turned}, scan.json says {width}x{height}", path)
    if raw.dtype == np.uint8:
        img = raw[..., :3].astype(np.float32) / 255.0
    elif raw.dtype == np.uint16:
        img = raw[..., :3].astype(np.float32) / 65535.0
    else:
        img = raw[..., :3].astype(np.float32)
    if encoding == "srgb":
        img = srgb_to_linear(img).astype(np.float32)
    return img
