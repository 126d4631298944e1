"""Reading frames from disk, with errors that name the frame.

`read_raw` returns the stored pixels as they are (uint8/uint16/float; uncompressed TIFFs read in
one call, without decoding); `read_frame` converts them to linear float RGB. The stripe
detector works on the raw pixels and converts only the few above its threshold (core.detect).
"""

from __future__ import annotations

from dataclasses import dataclass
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


@dataclass(frozen=True)
class RawFrame:
    """Stored pixels (height, width, >= 3 channels) and how they map to linear light in [0, 1]:
    linear = decode(pixels * scale), decode being the identity or the sRGB curve."""

    pixels: np.ndarray
    scale: float
    encoding: str = "linear"

    def linear(self, pixels: np.ndarray | None = None) -> np.ndarray:
        """Linear float32 RGB of these pixels (all of them by default, or a gathered subset)."""
        p = self.pixels[..., :3] if pixels is None else pixels
        img = p.astype(np.float32) / np.float32(1.0 / self.scale) if self.scale != 1.0 else p.astype(np.float32)
        if self.encoding == "srgb":
            img = srgb_to_linear(img).astype(np.float32)
        return img

    def stored_value(self, linear: float) -> float:
        """The stored value of a linear level (the encoding is monotonic, so thresholds map)."""
        x = float(linear_to_srgb(linear)) if self.encoding == "srgb" else float(linear)
        return x / self.scale


def read_raw(path, width: int | None = None, height: int | None = None, encoding: str = "linear",
             orient=()) -> RawFrame:
    """The frame's stored pixels, checked to be RGB of the scan's size.

    16-bit TIFF (what the Blender rig and the analytic renderer write, linear) is read with
    tifffile (uncompressed ones in one read, no decoding); PNG and JPEG (real cameras, 8-bit) with imageio.
    `orient` (scan.json image.orient) turns the stored frame (a view) before its size is checked.
    """
    path = Path(path)
    if not path.exists():
        raise InputError("frame file is missing", path)
    try:
        if path.suffix.lower() in (".tif", ".tiff"):
            raw = _read_tiff(path)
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
        raw = orient_image(raw, orient)
    if (width is not None and raw.shape[1] != width) or (height is not None and raw.shape[0] != height):
        turned = f" after image.orient {list(orient)}" if orient else ""
        raise InputError(f"image is {raw.shape[1]}x{raw.shape[0]}{turned}, scan.json says {width}x{height}", path)
    scale = {np.dtype(np.uint8): 1 / 255.0, np.dtype(np.uint16): 1 / 65535.0}.get(raw.dtype, 1.0)
    return RawFrame(raw, scale, encoding)


def _read_tiff(path: Path) -> np.ndarray:
    import tifffile
    with tifffile.TiffFile(path) as tf:
        page = tf.pages[0]
        if page.is_memmappable:  # uncompressed and contiguous: one read, no decode (faster than a memmap's page faults)
            dtype, offset, shape = page.dtype.newbyteorder(tf.byteorder), page.dataoffsets[0], page.shape
        else:
            return page.asarray()
    return np.fromfile(path, dtype=dtype, count=int(np.prod(shape)), offset=offset).reshape(shape)


def read_frame(path, width: int | None = None, height: int | None = None, encoding: str = "linear",
               orient=()) -> np.ndarray:
    """Return the frame as float32 (height, width, 3) in [0, 1], linear light."""
    return read_raw(path, width, height, encoding, orient).linear()
