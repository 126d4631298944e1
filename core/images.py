"""Reading frames from disk, with errors that name the frame.

`read_raw` returns the stored pixels as they are (uint8/uint16/float; uncompressed TIFFs mapped
from the page cache, without decoding); `read_frame` converts them to linear float RGB. The stripe
detector works on the raw pixels and converts only the few above its threshold (core.detect).
"""

from __future__ import annotations

import os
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
             orient=(), layout: "TiffLayout | None" = None) -> RawFrame:
    """The frame's stored pixels, checked to be RGB of the scan's size.

    16-bit TIFF (what the Blender rig and the analytic renderer write, linear) is read with
    tifffile, uncompressed ones mapped straight from the page cache (no copy, no decoding); PNG and
    JPEG (real cameras, 8-bit) with imageio. `layout` is the frame's TiffLayout when the caller has
    read its header already (core.validate.check_frames), so the header is not parsed twice.
    `orient` (scan.json image.orient) turns the stored frame (a view) before its size is checked.
    """
    path = Path(path)
    if not path.exists():
        raise InputError("frame file is missing", path)
    try:
        if path.suffix.lower() in (".tif", ".tiff"):
            raw = _read_tiff(path, layout)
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


@dataclass(frozen=True)
class TiffLayout:
    """Where a TIFF's first image lies: its shape and pixel type (with byte order), the byte offset
    of its data when stored uncompressed in one piece (`offset`; None: it must be decoded), and the
    byte where its data ends (a shorter file is truncated)."""

    shape: tuple
    dtype: str
    offset: int | None
    end: int
    head: int = 0  # leading bytes that hold the whole header, IFD and tag values (0: not all before the data)


def tiff_layout(path) -> TiffLayout:
    """The TiffLayout of a TIFF file, from its header (tifffile; the pixels are not read)."""
    import tifffile
    with tifffile.TiffFile(path) as tf:
        page = tf.pages[0]
        end = max((o + c for o, c in zip(page.dataoffsets, page.databytecounts)), default=0)
        offset = int(page.dataoffsets[0]) if page.is_memmappable else None
        fmt = tf.tiff
        meta_end = max([page.offset + fmt.tagnosize + len(page.tags) * fmt.tagsize + fmt.offsetsize,
                        *(t.valueoffset + t.valuebytecount for t in page.tags.values())])
        head = offset if offset is not None and len(tf.pages) == 1 and meta_end <= offset else 0
        return TiffLayout(tuple(page.shape), page.dtype.newbyteorder(tf.byteorder).str, offset, int(end), int(head))


def same_tiff_layout(path, size: int, known: dict) -> TiffLayout | None:
    """The layout of a TIFF whose leading bytes (header, IFD, tag values) and size equal those of
    one already parsed (`known`: size -> (leading bytes, TiffLayout), filled by remember_tiff_layout):
    the frames of one scan, written by one writer, differ only in their pixels. None otherwise."""
    ref = known.get(size)
    if ref is None:
        return None
    with open(path, "rb") as fh:
        return ref[1] if fh.read(len(ref[0])) == ref[0] else None


def remember_tiff_layout(path, size: int, layout: TiffLayout, known: dict) -> None:
    """Keep a parsed layout for same_tiff_layout (only when its metadata all precedes its data)."""
    if layout.head and layout.end == size and size not in known:
        with open(path, "rb") as fh:
            known[size] = (fh.read(layout.head), layout)


def _read_tiff(path: Path, layout: TiffLayout | None = None) -> np.ndarray:
    layout = layout or tiff_layout(path)
    if layout.offset is None:
        import tifffile
        # one thread: the reader already decodes frames in parallel threads, and tifffile's own pool of
        # threads per frame made a deflate frame of Blender's (21 strips) slower: 32 -> 21 ms at 1152x648
        return tifffile.imread(path, key=0, maxworkers=1)
    # uncompressed and contiguous: map the file, pre-faulted in one call, instead of copying it (the
    # pixels are a read-only view of the page cache; about 2 ms less a 4.5 MB frame, `make bench`)
    import mmap
    import os
    fd = os.open(path, os.O_RDONLY)
    try:
        if hasattr(mmap, "MAP_POPULATE"):  # Linux
            buf = mmap.mmap(fd, 0, flags=mmap.MAP_SHARED | mmap.MAP_POPULATE, prot=mmap.PROT_READ)
        else:
            buf = mmap.mmap(fd, 0, access=mmap.ACCESS_READ)
    finally:
        os.close(fd)
    if len(buf) < layout.end:
        raise ValueError(f"truncated: the image data ends at byte {layout.end}, the file has {len(buf)} bytes")
    return np.frombuffer(buf, dtype=np.dtype(layout.dtype), count=int(np.prod(layout.shape)),
                         offset=layout.offset).reshape(layout.shape)


def read_frame(path, width: int | None = None, height: int | None = None, encoding: str = "linear",
               orient=()) -> np.ndarray:
    """Return the frame as float32 (height, width, 3) in [0, 1], linear light."""
    return read_raw(path, width, height, encoding, orient).linear()


def write_frame(path: Path, rgb: np.ndarray, compression: str = "deflate") -> None:
    """A linear frame as 16-bit TIFF, written atomically: the analytic renderer's frames, in the
    format the Blender rig writes. Uncompressed frames are mapped back from the file without
    decoding (`read_raw`)."""
    import tifffile
    tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.tif")
    tifffile.imwrite(tmp, np.round(np.clip(rgb, 0, 1) * 65535).astype(np.uint16),
                     compression="zlib" if compression == "deflate" else None)
    os.replace(tmp, path)
