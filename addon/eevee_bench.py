"""Eevee's time per frame on this machine, setting by setting (`bench --eevee`).

Each variant starts from the rig's render configuration (addon.rig.configure_render) and
changes a few settings; it renders the same turntable angles of Suzanne at the workload's size,
and its stripe is detected and compared with the reference variant's (the rig's configuration
at 16 samples, a converged render): RMS difference of the stripe centres in pixels and the share of rows
found in one but not the other, so a faster setting that loses the stripe or its shadows shows.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import bpy
import numpy as np

from ..core.detect import detect_frame
from ..core.errors import InputError
from ..core.images import read_raw
from . import rig as rigmod
from .capture import _quiet_stdout, reset_scene


def _blender_defaults(scene):
    """Every Eevee scene setting and the world probe back to Blender's defaults (RNA defaults)."""
    ee = scene.eevee
    for prop in ee.bl_rna.properties:
        if prop.is_readonly or prop.identifier == "rna_type" or getattr(prop, "is_array", False):
            continue
        if prop.type in {"BOOLEAN", "INT", "FLOAT", "ENUM"}:
            try:
                setattr(ee, prop.identifier, prop.default)
            except (TypeError, AttributeError):
                pass
    if scene.world is not None and hasattr(scene.world, "probe_resolution"):
        scene.world.probe_resolution = scene.world.bl_rna.properties["probe_resolution"].default
    scene.render.use_compositing = True


def _set(**eevee):
    def apply(scene):
        for k, v in eevee.items():
            if hasattr(scene.eevee, k):
                setattr(scene.eevee, k, v)
    return apply


def _chain(*fns):
    def apply(scene):
        for f in fns:
            f(scene)
    return apply


def _output(fmt):
    def apply(scene):
        img = scene.render.image_settings
        if fmt == "EXR":
            img.file_format, img.color_depth, img.exr_codec = "OPEN_EXR", "16", "ZIP"
        elif fmt == "TIFF-NONE":
            img.tiff_codec = "NONE"
        elif fmt == "PNG":
            img.file_format, img.color_depth, img.compression = "PNG", "16", 15
    return apply


def _probe(res):
    def apply(scene):
        if scene.world is not None and hasattr(scene.world, "probe_resolution"):
            scene.world.probe_resolution = res
    return apply


# name, description, change applied after configure_render
VARIANTS = (
    ("reference-16-samples", "the rig's configuration at 16 samples: the reference stripe",
     _set(taa_render_samples=16)),
    ("blender-defaults", "before tuning: Blender's Eevee defaults (64 samples, world probe 1024, compositing on)",
     _blender_defaults),
    ("rig-4-samples", "the rig's configuration (default preset): 4 samples, no raytracing/AO, probe 128, "
                      "no compositing, TIFF 16 deflate", _set(taa_render_samples=4)),
    ("rig-1-sample", "as rig-4-samples with 1 sample (demo/quick presets)", _set(taa_render_samples=1)),
    ("1-sample-shadow-rays-1-steps-1", "1 sample, shadow_ray_count 1, shadow_step_count 1",
     _set(taa_render_samples=1, shadow_ray_count=1, shadow_step_count=1)),
    ("1-sample-shadow-res-0.5", "1 sample, shadow_resolution_scale 0.5",
     _set(taa_render_samples=1, shadow_resolution_scale=0.5)),
    ("1-sample-probe-1024", "1 sample, world probe_resolution 1024 (Blender's default; the rig uses 128, the least)",
     _chain(_set(taa_render_samples=1), _probe("1024"))),
    ("1-sample-no-shadows", "1 sample, use_shadows off (WRONG: the laser lights what the object hides)",
     _set(taa_render_samples=1, use_shadows=False)),
    ("1-sample-tiff-uncompressed", "1 sample, TIFF 16 without compression", _chain(_set(taa_render_samples=1),
                                                                                   _output("TIFF-NONE"))),
    ("1-sample-exr-half", "1 sample, OpenEXR half float ZIP", _chain(_set(taa_render_samples=1), _output("EXR"))),
    ("1-sample-png16", "1 sample, PNG 16-bit", _chain(_set(taa_render_samples=1), _output("PNG"))),
)


def _suzanne_rig(preset: dict):
    """A new scene with Suzanne on the rig of `preset`, rendered by Eevee: (scene, rig geometry, preset)."""
    scene = reset_scene()
    ob = rigmod.mesh_object_from_file("suzanne")
    preset = {**preset, "capture": {**preset["capture"], "engine": "eevee"}}
    return scene, rigmod.create_rig(scene, ob, preset), preset


def _render(scene, angle: float, path: Path) -> float:
    """Render the turntable at `angle` to `path`; the seconds it took (render and write)."""
    rigmod.set_turntable_angle(angle)
    scene.render.filepath = str(path)
    t0 = time.perf_counter()
    with _quiet_stdout():
        bpy.ops.render.render(write_still=True, scene=scene.name)
    return time.perf_counter() - t0


def eevee_timing(preset: dict, angles=(0.0, 37.0, 74.0, 111.0), variants=VARIANTS, progress_stream=None) -> dict:
    """Seconds per frame (first render of a variant excluded: shader compilation) and stripe
    agreement with the first variant, for each variant."""
    scene, geo, preset = _suzanne_rig(preset)
    w, h = geo.camera.width, geo.camera.height
    settings = preset["reconstruct"]
    out, reference = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for name, description, change in variants:
            rigmod.configure_render(scene, preset, w, h)
            try:
                change(scene)
            except (TypeError, AttributeError, ValueError) as exc:  # a setting this Blender lacks
                out.append({"name": name, "description": description, "error": str(exc)})
                continue
            ext = {"OPEN_EXR": ".exr", "PNG": ".png"}.get(scene.render.image_settings.file_format, ".tif")
            times, stripes = [], []
            for i, angle in enumerate((angles[0], *angles)):  # the first render warms up and is not timed
                path = Path(tmp) / f"{name}_{i}{ext}"
                seconds = _render(scene, angle, path)
                if i:
                    times.append(seconds)
                    stripes.append(detect_frame(_load(path, w, h), settings))
            entry = {"name": name, "description": description, "seconds_per_frame": round(float(np.mean(times)), 3),
                     "samples": int(scene.eevee.taa_render_samples), "points": int(sum(len(s) for s in stripes))}
            if reference is None:
                reference = stripes
            else:
                entry.update(_agreement(reference, stripes))
            out.append(entry)
            if progress_stream is not None:
                print(f"eevee {name}: {entry['seconds_per_frame']:.2f} s/frame", file=progress_stream, flush=True)
    rigmod.set_turntable_angle(0.0)
    return {"image": [w, h], "angles": list(angles), "blender": bpy.app.version_string, "variants": out}


def _load(path: Path, w: int, h: int):
    if path.suffix == ".exr":
        img = bpy.data.images.load(str(path))
        try:
            px = np.array(img.pixels[:], np.float32).reshape(h, w, img.channels)[::-1, :, :3]
        finally:
            bpy.data.images.remove(img)
        from ..core.images import RawFrame
        return RawFrame(np.ascontiguousarray(px), 1.0)
    return read_raw(path, w, h)


def _agreement(reference, stripes) -> dict:
    """RMS stripe-centre difference (px) over rows found in both, and the share of rows found in
    only one of them (missing or extra stripe, e.g. light where a shadow should be)."""
    diffs, only, total = [], 0, 0
    for a, b in zip(reference, stripes):
        ra = {int(r): u for r, u in zip(a.rows, a.u)}
        rb = {int(r): u for r, u in zip(b.rows, b.u)}
        common = ra.keys() & rb.keys()
        diffs += [ra[r] - rb[r] for r in common]
        only += len(ra.keys() ^ rb.keys())
        total += len(ra.keys() | rb.keys())
    rms = float(np.sqrt(np.mean(np.square(diffs)))) if diffs else None
    return {"stripe_rms_px": None if rms is None else round(rms, 4),
            "rows_differing_pct": round(100.0 * only / max(1, total), 2)}


# Frame formats a scan could write: name, description, (file_format, color_depth, codec or PNG
# compression, view transform), the scan.json image.encoding of the result.
FORMATS = (
    ("tiff16-none", "TIFF 16-bit linear, uncompressed", ("TIFF", "16", "NONE", "Raw"), "linear"),
    ("tiff16-deflate", "TIFF 16-bit linear, deflate (the rig's default)", ("TIFF", "16", "DEFLATE", "Raw"), "linear"),
    ("tiff16-lzw", "TIFF 16-bit linear, LZW", ("TIFF", "16", "LZW", "Raw"), "linear"),
    ("tiff16-packbits", "TIFF 16-bit linear, PackBits", ("TIFF", "16", "PACKBITS", "Raw"), "linear"),
    ("png16", "PNG 16-bit linear, compression 15 %", ("PNG", "16", 15, "Raw"), "linear"),
    ("png8-srgb", "PNG 8-bit sRGB (view transform Standard), compression 15 %", ("PNG", "8", 15, "Standard"), "srgb"),
    ("tiff8-srgb-none", "TIFF 8-bit sRGB, uncompressed", ("TIFF", "8", "NONE", "Standard"), "srgb"),
)


def _format(scene, spec) -> str:
    fmt, depth, codec, view = spec
    img = scene.render.image_settings
    img.file_format, img.color_mode, img.color_depth = fmt, "RGB", depth
    if fmt == "TIFF":
        img.tiff_codec = codec
    else:
        img.compression = int(codec)
    scene.view_settings.view_transform = view
    return ".png" if fmt == "PNG" else ".tif"


def frame_format_timing(preset: dict, angles=(0.0, 37.0), formats=FORMATS, progress_stream=None,
                        read_repeats: int = 5) -> dict:
    """For each frame format: Eevee's seconds per frame rendering and writing it (first render of
    the process excluded: shader compilation), bytes on disk, seconds to read a frame back
    (core.images.read_raw, from the page cache, best of `read_repeats`) and to detect its stripe,
    and the stripe's agreement with the uncompressed 16-bit frames (8-bit quantisation shows)."""
    import os
    scene, geo, preset = _suzanne_rig(preset)
    w, h = geo.camera.width, geo.camera.height
    settings = preset["reconstruct"]
    out, stripes_by = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        warm = True
        for name, description, spec, encoding in formats:
            rigmod.configure_render(scene, preset, w, h)
            try:
                ext = _format(scene, spec)
            except (TypeError, AttributeError, ValueError) as exc:
                out.append({"name": name, "description": description, "error": str(exc)})
                continue
            times, paths = [], []
            for i, angle in enumerate(((angles[0],) if warm else ()) + tuple(angles)):
                path = Path(tmp) / f"{name}_{i}{ext}"
                seconds = _render(scene, angle, path)
                if warm and i == 0:
                    continue
                times.append(seconds)
                paths.append(path)
            warm = False
            written = {"name": name, "description": description, "render_and_write_s": round(float(np.mean(times)), 3),
                       "bytes_per_frame": int(np.mean([os.path.getsize(p) for p in paths]))}
            read, det, stripes = [], [], []
            try:
                for _ in range(read_repeats):
                    for p in paths:
                        t0 = time.perf_counter()
                        raw = read_raw(p, w, h, encoding)
                        t1 = time.perf_counter()
                        s = detect_frame(raw, settings)
                        read.append(t1 - t0)
                        det.append(time.perf_counter() - t1)
                        if len(stripes) < len(paths):
                            stripes.append(s)
            except InputError as exc:  # a format this project's reader cannot decode (no codec installed)
                out.append({**written, "error": str(exc)})
                continue
            entry = {**written, "encoding": encoding,
                     "read_ms": round(1e3 * float(np.min(read)), 2), "detect_ms": round(1e3 * float(np.min(det)), 2),
                     "points": int(sum(len(s) for s in stripes))}
            stripes_by[name] = stripes
            if name != "tiff16-none" and "tiff16-none" in stripes_by:
                entry.update(_agreement(stripes_by["tiff16-none"], stripes))
            out.append(entry)
            if progress_stream is not None:
                print(f"frame format {name}: {entry['render_and_write_s']:.2f} s render+write, "
                      f"{entry['bytes_per_frame'] / 1e6:.2f} MB, read {entry['read_ms']} ms", file=progress_stream, flush=True)
    rigmod.set_turntable_angle(0.0)
    return {"image": [w, h], "angles": list(angles), "blender": bpy.app.version_string, "formats": out}


def resolution_timing(preset: dict, percents=(30, 50, 60, 100), angles=(0.0, 37.0), progress_stream=None) -> dict:
    """Eevee's seconds per frame at each resolution percentage of the preset's image (the rig's
    render configuration and samples; the process's first render, shader compilation, excluded
    and reported apart as `first_frame_s`)."""
    from ..core.presets import with_overrides
    from ..core.rig_geometry import image_size
    scene, _, preset = _suzanne_rig(preset)
    cap = preset["capture"]
    out, first = [], None
    with tempfile.TemporaryDirectory() as tmp:
        for pct in percents:
            w, h = image_size(with_overrides(preset, **{"capture.resolution_percent": pct}))  # as a scan's frames
            rigmod.configure_render(scene, preset, w, h)
            times = []
            for i, angle in enumerate(((angles[0],) if first is None else ()) + tuple(angles)):
                seconds = _render(scene, angle, Path(tmp) / f"r{pct}_{i}.tif")
                if first is None:
                    first = seconds
                    continue
                times.append(seconds)
            out.append({"resolution_pct": pct, "image": [w, h], "seconds_per_frame": round(float(np.mean(times)), 3)})
            if progress_stream is not None:
                print(f"eevee {pct} % ({w}x{h}): {out[-1]['seconds_per_frame']:.2f} s/frame", file=progress_stream, flush=True)
    rigmod.set_turntable_angle(0.0)
    return {"blender": bpy.app.version_string, "samples": int(cap.get("samples", 4)), "first_frame_s": round(first, 3),
            "resolutions": out}
