"""The calibration capture in Blender: the chessboard as a board object (its print an image
texture, the albedo) standing on the rig's turntable, rendered through the rig's own camera and
lasers with the scene's engine (Eevee or Cycles), frame by frame (`CalibrationCapture.step()`, for
the command line's loop and the UI's timer alike), then calibrated and scored as the analytic
renderer's capture is (core.calibration_output.finish_simulated).

The frames are core.calibration_capture's plan: the lit pattern frames with the scanner's LEDs on
(the print glowing by its albedo x core.calibration_capture.LIT_AMBIENT, an even light that needs
no light sampling, so Cycles' frames are as clean as Eevee's; every laser off; no background: a
transparent film, black in the RGB frame; the plate's disc hidden for the hand-held views, which
the plate would otherwise cut), the dark
frames with one laser on in the rig's own ambient light; the scanned object is hidden meanwhile (a
real scanner is calibrated with the plate empty) and everything is put back by finish() or
cancel(). The lit frames render with at least `samples` samples (default CALIBRATION_SAMPLES) and
the engines' default 1.5 px pixel filter: one sample, or no filter, aliases every corner to the
pixel grid (0.3-0.4 px), and the corners' errors bias the calibration.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

import bpy
import numpy as np
from mathutils import Matrix

from ..core.calibration_capture import (LIT_AMBIENT, CapturePlan, ChessboardPattern, board_texture, capture_plan,
                                        frame_pose, pattern_for)
from ..core.mesh_io import TriMesh
from ..core.progress import Progress
from ..core.sensor_effects import apply_effects, effects_from_preset, write_encoded_frame
from . import rig as rigmod
from .compat import node_tree

BOARD = "Scanner Calibration Board"
CALIBRATION_SAMPLES = 16  # render samples of the lit pattern frames (at least; the preset's if more)
LIT_MIX = "Lit by the LEDs"  # the board material's mix: 0 the matte print (laser frames), 1 its glow (lit frames)


def add_board(scene, pattern: ChessboardPattern) -> bpy.types.Object:
    """The board object (made anew): one quad over the board's outline in the pattern frame, its
    print an image texture sampled at the nearest texel (core.calibration_capture.board_texture:
    the squares' edges on texel boundaries, so the edges are exact), a matte material."""
    remove_board()
    albedo, (tx0, tx1, ty0, ty1) = board_texture(pattern)
    ny, nx = albedo.shape
    img = bpy.data.images.new(BOARD, width=nx, height=ny, alpha=False, float_buffer=True)
    img.colorspace_settings.name = "Non-Color"  # the texels are linear albedo
    rgba = np.ones((ny, nx, 4), np.float32)
    rgba[..., :3] = albedo[..., None]
    img.pixels.foreach_set(rgba.ravel())
    img.update()
    x0, x1, y0, y1 = pattern.outline()
    me = bpy.data.meshes.new(BOARD)
    me.from_pydata([(x0, y0, 0.0), (x1, y0, 0.0), (x1, y1, 0.0), (x0, y1, 0.0)], [], [(0, 1, 2, 3)])
    uv = me.uv_layers.new(name="UVMap")
    for loop, (x, y) in zip(uv.data, ((x0, y0), (x1, y0), (x1, y1), (x0, y1))):
        loop.uv = ((x - tx0) / (tx1 - tx0), (y - ty0) / (ty1 - ty0))
    me.update()
    mat = bpy.data.materials.get(BOARD) or rigmod._matte(BOARD, 1.0)
    nt = node_tree(mat)
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    tex = next((n for n in nt.nodes if n.type == "TEX_IMAGE"), None) or nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    tex.interpolation = "Closest"
    tex.extension = "EXTEND"
    nt.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    # the lit frames: the print glows by its albedo x LIT_AMBIENT (the LEDs' even light, as the
    # analytic renderer's lit frames have it), no light sampled: no noise in Cycles either
    glow = nt.nodes.new("ShaderNodeEmission")
    glow.inputs["Strength"].default_value = LIT_AMBIENT
    nt.links.new(tex.outputs["Color"], glow.inputs["Color"])
    mix = nt.nodes.new("ShaderNodeMixShader")
    mix.name = LIT_MIX
    out = next(n for n in nt.nodes if n.type == "OUTPUT_MATERIAL")
    nt.links.new(bsdf.outputs[0], mix.inputs[1])
    nt.links.new(glow.outputs[0], mix.inputs[2])
    nt.links.new(mix.outputs[0], out.inputs["Surface"])
    me.materials.append(mat)
    ob = bpy.data.objects.new(BOARD, me)
    rigmod.ensure_collection(scene).objects.link(ob)
    return ob


def remove_board() -> None:
    """The board, its mesh, material and image gone (if there)."""
    for coll in (bpy.data.objects, bpy.data.meshes, bpy.data.materials, bpy.data.images):
        item = coll.get(BOARD)
        if item is not None:
            coll.remove(item)


LIT_FILTER_PX = 1.5  # the engines' default pixel filter (Blackman-Harris) width: each pixel integrates its area


def _pixel_filters(scene) -> dict:
    """{(owner, attribute): value} of the pixel filter widths the engines have (a 1-sample scan may
    render unfiltered: a calibration's lit frames must not)."""
    out = {}
    for owner, name in ((scene.render, "filter_size"), (getattr(scene, "cycles", None), "filter_width")):
        if owner is not None and hasattr(owner, name):
            out[(owner, name)] = getattr(owner, name)
    return out


def _samples_attr(scene) -> tuple:
    return (scene.eevee, "taa_render_samples") if scene.render.engine != "CYCLES" else (scene.cycles, "samples")


class CalibrationCapture:
    """A calibration capture of the rig built around `ob` (rig.create_rig, as a scan builds it):
    step() renders the next frame into out_dir/frames; finish() calibrates, scores and writes
    CAL/ (and puts the scene back), cancel() only puts the scene back."""

    def __init__(self, scene, ob, out_dir, preset: dict, plan: CapturePlan = CapturePlan(),
                 pattern: ChessboardPattern | None = None, samples: int = CALIBRATION_SAMPLES, progress_stream=None,
                 object_name: str | None = None, units: str = "m", corners: str = "subpix", lens: str = "k1k2",
                 columns: int = 9, rows: int = 6, rig_size: dict | None = None):
        """`rig_size` (core.one_rig.sizing_record): the rig sized to its radius and height (the union
        of the scan's poses), recorded in calibration.json; default the object as it is."""
        self.scene, self.ob, self.preset = scene, ob, preset
        self.rig_size = rig_size
        self.out_dir = Path(out_dir)
        self.units, self.corners, self.lens = units, corners, lens
        self.object_name = object_name or ob.name
        size = None if rig_size is None else (float(rig_size["radius"]), float(rig_size["height"]))
        self.geo = rigmod.create_rig(scene, ob, preset, size)
        radius, height = rigmod.object_cylinder(ob) if size is None else size
        self.longest_axis = TriMesh(*rigmod.mesh_arrays(ob)).longest_axis
        self.pattern = (pattern or pattern_for(radius, height, columns, rows)).check()
        self.lasers = list(self.geo.lasers or (self.geo.laser,))
        self.effects = effects_from_preset(preset)
        self.plan = replace(plan, suffix=self.effects.suffix)
        self.frames = capture_plan(self.plan, [la.id for la in self.lasers])
        holder, attr = _samples_attr(scene)
        self._samples = (holder, attr, getattr(holder, attr))
        self._filters = _pixel_filters(scene)
        self.lit_samples = max(int(samples), int(getattr(holder, attr)))
        self._hidden = ob.hide_render
        self._transparent = scene.render.film_transparent
        self.disc = bpy.data.objects.get(rigmod.TURNTABLE + " Disc")
        self._disc_hidden = self.disc.hide_render if self.disc is not None else False
        ob.hide_render = True
        self.board = add_board(scene, self.pattern)
        (self.out_dir / "frames").mkdir(parents=True, exist_ok=True)
        self.index = 0
        self.render_seconds = []
        self.progress = Progress(len(self.frames), "calibration frame", progress_stream,
                                 every=max(1, len(self.frames) // 10))

    @property
    def total(self) -> int:
        return len(self.frames)

    @property
    def done(self) -> bool:
        return self.index >= self.total

    def step(self) -> bool:
        """Render the next frame (board posed, lights set); False when every frame is done."""
        from .capture import _quiet_stdout
        if self.done:
            return False
        f = self.frames[self.index]
        holder, attr, preset_samples = self._samples
        t0 = time.perf_counter()
        self.board.matrix_world = Matrix(frame_pose(self.pattern, f, self.geo.camera, self.plan.held_fill).tolist())
        lit = f.laser_id is None
        rigmod.set_turntable_angle(0.0)  # the board is posed by itself; the plate's disc is round
        rigmod.set_laser(not lit, f.laser_id)
        self.board.active_material.node_tree.nodes[LIT_MIX].inputs[0].default_value = 1.0 if lit else 0.0
        setattr(holder, attr, self.lit_samples if lit else preset_samples)
        for (owner, name), value in self._filters.items():  # the lit frames integrate each pixel's area
            setattr(owner, name, LIT_FILTER_PX if lit else value)
        # the LEDs light the board, not the world behind it: the camera sees no background in a lit frame
        self.scene.render.film_transparent = lit
        if self.disc is not None:  # a board held in front of the camera may reach down behind the plate
            self.disc.hide_render = f.kind == "handheld" or self._disc_hidden
        path = self.out_dir / f.file
        tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.tif")
        self.scene.render.filepath = str(tmp)
        with _quiet_stdout():
            bpy.ops.render.render(write_still=True, scene=self.scene.name)
        if not tmp.exists():
            raise RuntimeError(f"Blender rendered calibration frame {f.index} but wrote no file {tmp}")
        import tifffile
        img = tifffile.imread(tmp).astype(np.float32)[..., :3] / 65535.0
        tmp.unlink()
        lid = f.laser_id if not lit else self.lasers[0].id
        if self.effects.image_effects:
            colour = next(la.color for la in self.lasers if la.id == lid)
            img = apply_effects(img, self.effects, f.index, not lit, colour, lid)
        write_encoded_frame(path, img, self.effects)
        self.render_seconds.append(time.perf_counter() - t0)
        self.index += 1
        self.progress.step(f"{self.render_seconds[-1]:.1f} s")
        return not self.done

    def run(self) -> None:
        while self.step():
            pass

    def restore(self) -> None:
        """The scene as it was: the board gone, the object shown, the rig's samples, filters and lasers."""
        holder, attr, preset_samples = self._samples
        setattr(holder, attr, preset_samples)
        for (owner, name), value in self._filters.items():
            setattr(owner, name, value)
        self.scene.render.film_transparent = self._transparent
        if self.disc is not None:
            self.disc.hide_render = self._disc_hidden
        remove_board()
        self.ob.hide_render = self._hidden
        rigmod.set_turntable_angle(0.0)
        rigmod.set_laser(True, self.lasers[0].id)

    cancel = restore

    def finish(self):
        """Calibrate from the frames, score against the rig, write CAL/: (calibration.json's data,
        the CalibrationResult)."""
        from ..core.calibration_output import finish_simulated
        self.restore()
        engine = "cycles" if self.scene.render.engine == "CYCLES" else "eevee"
        return finish_simulated(self.out_dir, self.frames, self.pattern, self.geo, self.preset, self.plan,
                                self.longest_axis, self.units, self.corners, self.lens,
                                {"object": self.object_name, "engine": engine, "lit_samples": self.lit_samples,
                                 "blender": bpy.app.version_string,
                                 "render_s": round(float(np.sum(self.render_seconds)), 3)}, self.rig_size)


def capture_from_settings(scene, ob, settings, out_dir) -> CalibrationCapture:
    """The Calibrate panel's capture: the Scan's preset (engine, resolution, rig, capture effects)
    and the panel's pattern and views."""
    from ..core.calibration_capture import HELD_VIEWS
    preset = settings.preset_dict()
    plan = CapturePlan(views=settings.calib_views, sweep_deg=settings.calib_sweep_deg,
                       laser_max_deg=min(30.0, settings.calib_sweep_deg),
                       held=HELD_VIEWS if settings.calib_held else ())
    sizing = scan_sizing(ob, preset)
    pattern = pattern_for(sizing["radius"], sizing["height"], settings.calib_columns, settings.calib_rows,
                          settings.calib_square or None)
    return CalibrationCapture(scene, ob, out_dir, preset, plan, pattern, settings.calib_samples,
                              object_name=ob.name, rig_size=sizing)


def scan_sizing(ob, preset: dict) -> dict:
    """What the Scan's one rig is sized for when it takes this calibration (core.one_rig): the poses
    the Scan plans for `ob` (the preset's capture.poses, seed 0, as ObjectScan plans them), the
    union of their bounding cylinders."""
    from ..core import one_rig
    from .capture import _turntable_home
    _turntable_home()
    mesh = TriMesh(*rigmod.mesh_arrays(ob))
    plan = one_rig.pose_plan(mesh, preset)
    return one_rig.sizing_record(ob.name, preset, None, 0, plan, one_rig.pose_extents(mesh, plan))


def show_calibration(settings, data: dict, path) -> None:
    """The Calibrate panel's results table from calibration.json's scores, and its file."""
    from ..core.calibration_score import judge
    settings.calibration_scores.clear()
    scores = data.get("scores") or {}
    rows = [(k, v, bar, ok) for k, (v, bar, ok) in judge(scores).items()]
    if "distortion_px" in scores:
        rows.append(("distortion_px", scores["distortion_px"], -1.0, True))
    for name, value, bar, ok in rows:
        row = settings.calibration_scores.add()
        row.name, row.value, row.bar, row.ok = name, float(value), float(bar), bool(ok)
    settings.calibration_file = str(path)
