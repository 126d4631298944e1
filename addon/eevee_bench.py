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
from .render_device import render_device


def _blender_defaults(scene, geo):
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
    def apply(scene, geo):
        for k, v in eevee.items():
            if hasattr(scene.eevee, k):
                setattr(scene.eevee, k, v)
    return apply


def _render_set(**render):
    def apply(scene, geo):
        for k, v in render.items():
            setattr(scene.render, k, v)
    return apply


def _chain(*fns):
    def apply(scene, geo):
        for f in fns:
            f(scene, geo)
    return apply


def _output(fmt):
    def apply(scene, geo):
        img = scene.render.image_settings
        if fmt == "TIFF-NONE":
            img.tiff_codec = "NONE"
    return apply


def _probe(res):
    def apply(scene, geo):
        if scene.world is not None and hasattr(scene.world, "probe_resolution"):
            scene.world.probe_resolution = res
    return apply


def _hard_sheet(scene, geo):
    """The laser as a hard-edged sheet 3 px thick (the dense preset's), instead of the rig's."""
    from ..core.rig_geometry import sheet_scale_x
    for ob in rigmod.laser_objects():
        rigmod.shape_sheet(ob, geo, blend=0.0, scale_x=sheet_scale_x(3.0, geo.camera.fx, geo.spot_size_rad),
                           scale_y=1.0)


def _object_border(scene, geo):
    """The render cropped to where the object can appear: the turntable's working cylinder's
    outline on the image (rows and columns outside it are left black)."""
    from ..core.rig_geometry import cylinder_image_box
    (u0, v0), (u1, v1) = cylinder_image_box(geo)
    w, h = geo.camera.width, geo.camera.height
    r = scene.render
    r.use_border, r.use_crop_to_border = True, False
    r.border_min_x, r.border_max_x = max(0.0, u0 / w), min(1.0, u1 / w)
    r.border_min_y, r.border_max_y = max(0.0, 1.0 - v1 / h), min(1.0, 1.0 - v0 / h)


NO_WRITE = "no-file-written"

# name, description, change applied after configure_render (the lasers as the rig made them)
VARIANTS = (
    ("reference-16-samples", "the default preset's configuration at 16 samples: the reference stripe",
     _set(taa_render_samples=16)),
    ("blender-defaults", "before tuning: Blender's Eevee defaults (64 samples, world probe 1024, compositing on)",
     _blender_defaults),
    ("default", "the default preset: 1 sample, smooth laser sheet, shadow pool 16 MB, no raytracing/AO, probe 128, "
                "no compositing, TIFF 16 deflate", lambda scene, geo: None),
    ("4-samples", "as default with 4 samples", _set(taa_render_samples=4)),
    ("shadow-pool-512", "as default with Blender's 512 MB shadow pool", _set(shadow_pool_size="512")),
    ("hard-edged-sheet", "as default with a hard-edged 3 px sheet (the dense preset's laser)", _hard_sheet),
    ("hard-edged-sheet-4-samples", "hard-edged 3 px sheet, 4 samples, pool 512 MB (the dense preset)",
     _chain(_hard_sheet, _set(taa_render_samples=4, shadow_pool_size="512"))),
    ("shadow-rays-1-steps-1", "as default with shadow_ray_count 1, shadow_step_count 1",
     _set(shadow_ray_count=1, shadow_step_count=1)),
    ("shadow-res-0.5", "as default with shadow_resolution_scale 0.5", _set(shadow_resolution_scale=0.5)),
    ("probe-1024", "as default with world probe_resolution 1024 (Blender's default; the rig uses 128, the least)",
     _probe("1024")),
    ("film-filter-0", "as default with the film filter at 0 px", _render_set(filter_size=0.0)),
    ("border-to-object", "as default, the render cropped to the working cylinder's outline on the image",
     _object_border),
    ("no-persistent-data", "as default without persistent data between frames", _render_set(use_persistent_data=False)),
    ("tiff-uncompressed", "as default, TIFF 16 without compression", _output("TIFF-NONE")),
    (NO_WRITE, "as default, rendered but no file written (the render alone)", lambda scene, geo: None),
    ("no-shadows", "as default with use_shadows off (WRONG: the laser lights what the object hides)",
     _set(use_shadows=False)),
)


def _restore(scene, geo) -> None:
    """The render configuration and the lasers as the rig made them (a variant changes both)."""
    for ob in rigmod.laser_objects():
        rigmod.shape_sheet(ob, geo)
    r = scene.render
    r.use_border = False
    r.filter_size = 1.5
    ee = scene.eevee
    for k in ("shadow_ray_count", "shadow_step_count", "shadow_resolution_scale"):
        if hasattr(ee, k):
            setattr(ee, k, ee.bl_rna.properties[k].default)
    if scene.world is not None and hasattr(scene.world, "probe_resolution"):
        scene.world.probe_resolution = "128"


def _suzanne_rig(preset: dict):
    """A new scene with Suzanne on the rig of `preset`, rendered by Eevee: (scene, rig geometry, preset)."""
    scene = reset_scene()
    ob = rigmod.mesh_object_from_file("suzanne")
    preset = {**preset, "capture": {**preset["capture"], "engine": "eevee"}}
    return scene, rigmod.create_rig(scene, ob, preset), preset


def _cpu_seconds() -> float:
    """CPU seconds this process has used, every thread (Blender's render threads with it): on a
    shared machine a render's CPU varies less than its wall time."""
    import resource
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _render(scene, angle: float, path: Path, write: bool = True) -> float:
    """Render the turntable at `angle` to `path`; the seconds it took (render and write). Without
    `write`, the render is saved from Blender's Render Result after the clock stops."""
    rigmod.set_turntable_angle(angle)
    scene.render.filepath = str(path)
    t0 = time.perf_counter()
    with _quiet_stdout():
        bpy.ops.render.render(write_still=write, scene=scene.name)
    seconds = time.perf_counter() - t0
    if not write:
        bpy.data.images["Render Result"].save_render(str(path), scene=scene)
    return seconds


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
            _restore(scene, geo)
            try:
                change(scene, geo)
            except (TypeError, AttributeError, ValueError) as exc:  # a setting this Blender lacks
                out.append({"name": name, "description": description, "error": str(exc)})
                continue
            ext = {"OPEN_EXR": ".exr", "PNG": ".png"}.get(scene.render.image_settings.file_format, ".tif")
            times, cpu, stripes = [], [], []
            for i, angle in enumerate((angles[0], *angles)):  # the first render warms up and is not timed
                path = Path(tmp) / f"{name}_{i}{ext}"
                c0 = _cpu_seconds()
                seconds = _render(scene, angle, path, write=name != NO_WRITE)
                if i:
                    times.append(seconds)
                    cpu.append(_cpu_seconds() - c0)
                    stripes.append(detect_frame(_load(path, w, h), settings))
            entry = {"name": name, "description": description, "seconds_per_frame": round(float(np.mean(times)), 3),
                     "cpu_seconds_per_frame": round(float(np.mean(cpu)), 3),
                     "samples": int(scene.eevee.taa_render_samples), "points": int(sum(len(s) for s in stripes))}
            if reference is None:
                reference = stripes
            else:
                entry.update(_agreement(reference, stripes))
            out.append(entry)
            if progress_stream is not None:
                print(f"eevee {name}: {entry['seconds_per_frame']:.2f} s/frame", file=progress_stream, flush=True)
    _restore(scene, geo)
    rigmod.set_turntable_angle(0.0)
    return {"image": [w, h], "angles": list(angles), "blender": bpy.app.version_string, "device": render_device(),
            "variants": out}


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


def scan_wait(preset_name: str, mesh_spec: str = "suzanne", sample: int = 3, progress_stream=None) -> dict:
    """The render a user waits for, scanning `mesh_spec` with `preset_name` in a fresh Blender
    process (the CLI's `scan`, one process): `sample` frames of each pose are rendered at the
    preset's angles (steps spread over the turn), and the wait is the process's shader compilation
    (its first frame less that pose's median frame) plus, for each pose, its frames times its
    median seconds a frame. Run in a child process, so each preset pays its own compilation as a
    scan does."""
    import json
    import subprocess
    import sys
    with tempfile.TemporaryDirectory() as tmp:
        result = Path(tmp) / "wait.json"
        cmd = [sys.executable, "-m", "turntable_scanner.addon.eevee_bench", preset_name, mesh_spec, str(sample),
               str(Path(tmp) / "scan"), str(result)]
        proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        if proc.returncode != 0 or not result.exists():
            raise RuntimeError(f"the wait of preset {preset_name!r} was not measured (exit {proc.returncode}):\n"
                               + proc.stdout[-2000:])
        out = json.loads(result.read_text())
    if progress_stream is not None:
        print(f"eevee wait {preset_name}: {out['frames']} frames x {out['seconds_per_frame']:.2f} s "
              f"+ {out['shader_compile_s']:.1f} s compilation = {out['render_s']:.0f} s", file=progress_stream, flush=True)
    return out


def _scan_wait_child(preset_name: str, mesh_spec: str, sample: int, out_dir: str, result: str) -> None:
    import json
    from ..core.presets import load_preset
    from ..core.rig_geometry import image_size
    from ..core.scan_format import write_json_atomic
    from .capture import CHUNK_DIR, scan_file
    preset = load_preset(preset_name)
    cap = preset["capture"]
    frames = int(cap.get("frames", 400))
    # at least two frames a pose: the process's first frame holds the shader compilation, and a
    # pose's seconds a frame are the median of its frames after the process's first
    steps = range(0, frames, max(1, frames // max(2, int(sample))))
    t0 = time.perf_counter()
    done = scan_file(mesh_spec, out_dir, preset, reconstruct=False, steps=steps)
    wall = time.perf_counter() - t0
    poses = []
    for d in done["scan_dirs"]:
        secs = [s for p in sorted((Path(d) / CHUNK_DIR).glob("steps_*.json"))
                for s in json.loads(p.read_text())["render_seconds"]]
        poses.append(secs)
    first = poses[0][0]
    per_pose = [float(np.median(s[1:] if len(s) > 1 else s)) for s in poses]
    compile_s = max(0.0, first - per_pose[0])
    render = compile_s + sum(frames * s for s in per_pose)
    write_json_atomic(Path(result), {
        "preset": preset["name"], "object": mesh_spec, "poses": len(poses), "frames_per_pose": frames,
        "frames": frames * len(poses), "image": list(image_size(preset)), "samples": int(cap.get("samples", 4)),
        "engine": cap.get("engine", "eevee"), "sampled_frames_per_pose": len(steps),
        "seconds_per_frame_by_pose": [round(s, 3) for s in per_pose],
        "seconds_per_frame": round(float(np.mean(per_pose)), 3), "first_frame_s": round(first, 3),
        "shader_compile_s": round(compile_s, 2), "render_s": round(render, 1), "sampling_wall_s": round(wall, 1),
        "device": render_device(), "blender": bpy.app.version_string})


def wait_comparison(before: str = "dense", after: str = "default", mesh_spec: str = "suzanne", sample: int = 3,
                    progress_stream=None) -> dict:
    """Both presets' render wait (scan_wait), measured one after the other on the same machine,
    and their ratio `wait_ratio` (before / after)."""
    b = scan_wait(before, mesh_spec, sample, progress_stream)
    a = scan_wait(after, mesh_spec, sample, progress_stream)
    return {"before": b, "after": a, "wait_ratio": round(b["render_s"] / a["render_s"], 2) if a["render_s"] else None,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def eevee_account(mesh_spec: str = "suzanne", tiny: bool = False, progress_stream=None) -> dict:
    """Everything `bench --eevee` measures of Eevee with the default preset: seconds a frame
    setting by setting (with each one's stripe against the 16-sample reference), the frame formats,
    the resolutions, and the render wait of a scan of `mesh_spec` with the dense and the default
    presets (wait_comparison). `tiny`: at 10 % and a few settings, to check it works."""
    from ..core.presets import load_preset, with_overrides
    preset = load_preset("default")
    if tiny:
        preset = with_overrides(preset, **{"capture.resolution_percent": 10})
    angles = (0.0, 40.0) if tiny else (0.0, 37.0, 74.0)
    eevee = eevee_timing(preset, angles=angles, variants=VARIANTS[:3] if tiny else VARIANTS,
                         progress_stream=progress_stream)
    eevee["frame_formats"] = frame_format_timing(preset, angles=(0.0,) if tiny else (0.0, 37.0),
                                                 formats=FORMATS[:2] if tiny else FORMATS, progress_stream=progress_stream)
    eevee["resolutions"] = resolution_timing(preset, percents=(10,) if tiny else (30, 50, 60, 100),
                                             angles=(0.0,) if tiny else (0.0, 37.0), progress_stream=progress_stream)
    eevee["wait"] = wait_comparison("dense", "default", mesh_spec, sample=2 if tiny else 3,
                                    progress_stream=progress_stream)
    eevee["created"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    return eevee


if __name__ == "__main__":
    import sys
    _scan_wait_child(sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5])
