"""Capture: render the turntable sequence into a scan directory, one frame at a time.

`ScanJob.step()` renders one frame of one pose, writes it atomically, and feeds it to the
reconstruction in-process (the frame is read back from disk: in background mode Render Result holds
no pixels). `ObjectScan` runs every pose of one object: it places the object for each pose as
planned (core.poses) and steps through the poses' ScanJobs. The command line loops over its
step(); the UI calls it from a timer. Frames already on disk are reused on --resume, so a
cancelled or crashed scan loses nothing.

A chunk (`steps`, and `pose` for ObjectScan: `scan --pose K --frame-range A:B`) renders only
those turntable steps and reconstructs nothing, so several processes can share one scan's frames
(core.distribute); each frame depends on its pose and step only, so they are the bytes one process
would write.
"""

from __future__ import annotations

import os
import time
from contextlib import contextmanager
from pathlib import Path

import bpy
import numpy as np

from ..core import pipeline
from ..core.cloud_builder import CloudBuilder
from ..core.errors import InputError
from ..core.images import read_frame
from ..core.mesh_io import TriMesh, read_face_colors, write_mesh
from ..core.progress import Progress
from ..core.scan_format import FRAME_DIR, SCAN_JSON, Scan, check_output, chunk_steps, save_scan, turntable_frames
from ..core.sensor_effects import (apply_effects, calibration_error, calibration_record, effects_from_preset,
                                   perturb_calibration, write_encoded_frame)
from ..core.timing import StageTimer
from ..core.validate import MAX_FACES, check_mesh_file, inspect_mesh, remove_stale_temporaries
from . import rig as rigmod

CHUNK_DIR = "chunks"  # in scan_NN/: what each chunk task of a spread scan rendered (steps_A-B.json)


class ScanJob:
    """One pose of one object: rig built, scan.json written, frames rendered by step()."""

    def __init__(self, scene, ob, out_dir, preset: dict, resume: bool = False, pose_index: int = 0,
                 progress_stream=None, object_name: str | None = None, units: str = "m", truth_pose=None,
                 pose_info: dict | None = None, steps: range | None = None, merge: bool = False,
                 rig_size: tuple[float, float] | None = None):
        """`steps`: a chunk (see the module doc): those turntable steps only, nothing fed to the
        reconstruction, scan.json and truth.ply written only where missing (a scan.json found is
        checked as by resume). `merge`: a pose of a multi-pose scan (its frames are detected as the
        merge detects them: CloudBuilder's `merge`). `rig_size` (radius, height): the rig sized to that
        cylinder (one rig for every pose of a calibrated scan, core.one_rig)."""
        self.scene, self.ob, self.preset = scene, ob, preset
        self.pose_index = pose_index
        self.out_dir = Path(out_dir)
        self.scan_dir = self.out_dir / f"scan_{pose_index:02d}"
        self.timer = StageTimer()
        cap = preset["capture"]
        n = int(cap.get("frames", 400))
        self.geo = rigmod.create_rig(scene, ob, preset, rig_size)
        self.n = n
        # the realistic camera (core.sensor_effects): applied to each rendered frame before it is written
        self.effects = effects_from_preset(preset)
        lasers = list(self.geo.lasers or (self.geo.laser,))
        frames, off = turntable_frames(n, bool(cap.get("laser_off")), [la.id for la in lasers], self.effects.suffix)
        render = {"engine": scene.render.engine, "samples": int(cap.get("samples", 4)),
                  "resolution_percent": int(cap.get("resolution_percent", 100)),
                  "view_transform": scene.view_settings.view_transform,
                  "file_format": {"tiff16": "TIFF 16-bit linear", "png8": "PNG 8-bit sRGB",
                                  "jpeg": "JPEG 8-bit sRGB"}[self.effects.frame_format],
                  "blender": bpy.app.version_string, "preset": preset.get("name"),
                  **({"texture": cap["texture"]} if cap.get("texture", "none") != "none" else {}),
                  **({"effects": self.effects.record()} if self.effects.active else {}),
                  **({"rig_size": {"radius": float(rig_size[0]), "height": float(rig_size[1])}}
                     if rig_size is not None else {})}
        # a calibration error: the rig renders the true geometry, scan.json records a wrong one
        error = calibration_error(preset)
        camera, written, turntable = perturb_calibration(self.geo.camera, lasers, self.geo.turntable, error, units)
        truth = {"mesh": "../truth.ply", "pose": (np.eye(4) if truth_pose is None else np.asarray(truth_pose)).tolist()}
        if error:
            truth["calibration"] = calibration_record(self.geo.camera, lasers, self.geo.turntable, error)
        self.scan = Scan(camera=camera, lasers=written, turntable=turntable,
                         frames=frames, laser_off=off, encoding=self.effects.encoding, units=units, render=render,
                         truth=truth,
                         source={"object": object_name or ob.name, **({"pose": pose_info} if pose_info else {})},
                         root=self.scan_dir)
        check_output(self.scan, resume)
        self.chunk = steps is not None
        self.steps = chunk_steps(steps, n)
        if not self.chunk:  # a chunk leaves other processes' temporaries alone
            remove_stale_temporaries(self.scan_dir / FRAME_DIR)
        elif not self.steps:  # the prepare of a spread scan: the chunks of an earlier run recorded nothing of this one
            for old in (self.scan_dir / CHUNK_DIR).glob("steps_*.json"):
                old.unlink(missing_ok=True)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.scan_dir / FRAME_DIR).mkdir(parents=True, exist_ok=True)
        if pose_index == 0 and not (self.chunk and (self.out_dir / "truth.ply").exists()):
            self._write_truth()  # truth.ply is in the first pose's frame
        if not (self.chunk and (self.scan_dir / SCAN_JSON).exists()):
            save_scan(self.scan, self.scan_dir)
        self.builder = CloudBuilder(self.scan, preset["reconstruct"], self.timer, merge=merge)
        self.index = 0
        self._deferred = []  # frames of the second laser, added to the cloud after the turn
        self.rendered = 0
        self.reused = 0
        self.render_seconds = []
        self.progress = Progress(len(self.steps), "frame", progress_stream)

    def _write_truth(self):
        verts, faces = rigmod.mesh_arrays(self.ob)
        write_mesh(TriMesh(verts, faces), self.out_dir / "truth.ply")

    @property
    def total(self) -> int:
        """Turntable steps of this job (every step of the pose, or a chunk's)."""
        return len(self.steps)

    @property
    def done(self) -> bool:
        return self.index >= self.total

    def _frame_on_disk(self, path: Path) -> bool:
        if not path.exists():
            return False
        try:
            read_frame(path, self.scan.camera.width, self.scan.camera.height)
            return True
        except InputError:
            path.unlink()  # a truncated frame from a crash: render it again
            return False

    def _render_to(self, frame, laser_on: bool) -> bool:
        """Make sure the frame's file exists (rendering it if not); True when it was rendered."""
        path = self.scan.frame_path(frame)
        if self._frame_on_disk(path):
            return False
        t0 = time.perf_counter()
        with self.timer.stage("render"):
            rigmod.set_turntable_angle(frame.angle_deg)
            rigmod.set_laser(laser_on, frame.laser_id)
            tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.tif")
            self.scene.render.filepath = str(tmp)
            with _quiet_stdout():
                bpy.ops.render.render(write_still=True, scene=self.scene.name)
            rigmod.set_laser(True, self.scan.lasers[0].id)
            if not tmp.exists():
                raise RuntimeError(f"Blender rendered frame {frame.index} but wrote no file {tmp}")
            if self.effects.active:
                self._write_with_effects(tmp, path, frame, laser_on)
            else:
                _fixed_timestamp(tmp)
                os.replace(tmp, path)
        self.render_seconds.append(time.perf_counter() - t0)
        return True

    def _write_with_effects(self, tmp: Path, path: Path, frame, laser_on: bool) -> None:
        """The rendered linear frame through the realistic camera (core.sensor_effects, as the
        analytic renderer's frames), written in the preset's frame format."""
        import tifffile
        img = tifffile.imread(tmp).astype(np.float32)[..., :3] / 65535.0
        tmp.unlink()
        lid = frame.laser_id if laser_on else self.scan.lasers[0].id
        colour = next((la.color for la in (self.geo.lasers or (self.geo.laser,)) if la.id == lid), self.geo.laser.color)
        img = apply_effects(img, self.effects, frame.index, laser_on, colour, lid)
        write_encoded_frame(path, img, self.effects, self.preset["capture"].get("frame_compression", "deflate"))

    def step(self) -> bool:
        """Render (or reuse) the next frame (and its laser-off partner) and feed it to the
        reconstruction. False when done."""
        if self.done:
            return False
        step = self.steps[self.index]
        frames = [f for f in self.scan.frames if f.index % self.n == step]  # one per laser
        rendered = False
        for frame in frames:
            rendered |= self._render_to(frame, True)
        if step < len(self.scan.laser_off):
            rendered |= self._render_to(self.scan.laser_off[step], False)
        if not self.chunk:
            # laser 0's frame now (the live preview); the other lasers' after the turn, so the cloud
            # is built in scan.json's order (laser by laser), as from the frames on disk
            self.builder.read_and_add(frames[0])
            self._deferred.extend(frames[1:])
        if rendered:
            self.rendered += 1
            note = f"{self.render_seconds[-1]:.1f} s"
        else:
            self.reused += 1
            note = "on disk"
        self.index += 1
        self.progress.step(note)
        if self.chunk and self.done:
            self._record_chunk()
        return not self.done

    def _record_chunk(self) -> None:
        """What this chunk rendered, in scan_NN/chunks/steps_A-B.json: the merge's report counts the
        frames as the chunks rendered them (capture_summary), not as it found them on disk."""
        from ..core.scan_format import write_json_atomic
        (self.scan_dir / CHUNK_DIR).mkdir(exist_ok=True)
        write_json_atomic(self.scan_dir / CHUNK_DIR / f"steps_{self.steps.start:04d}-{self.steps.stop:04d}.json",
                          {"steps": [self.steps.start, self.steps.stop], "rendered": self.rendered,
                           "reused": self.reused, "render_seconds": self.render_seconds})

    def run(self) -> None:
        while self.step():
            pass

    def fed(self) -> CloudBuilder:
        """The builder with every frame of the pose in it (the other lasers' frames, deferred during
        the turn, added now)."""
        if self._deferred:
            self.builder.read_and_add_all(sorted(self._deferred, key=lambda f: f.index))
            self._deferred = []
        return self.builder

    def reconstruct(self, progress_stream=None, extra: dict | None = None) -> dict:
        rigmod.set_turntable_angle(0.0)
        self.fed()
        return pipeline.reconstruct(self.scan_dir, self.preset, out_dir=self.out_dir, progress_stream=progress_stream,
                                    timer=self.timer, builder=self.builder,
                                    extra={"capture": capture_summary([self], self.scene.render.engine), **(extra or {})})


class ObjectScan:
    """Every pose of one object's scan, one frame per step(), for the command line and the UI alike.

    `poses` as `scan --poses` (default: the preset's capture.poses): `1` scans the object where it
    is (one ScanJob, no placement); otherwise the poses are planned on the object's mesh as it is
    now (core.poses.plan_poses, `auto` from the scannable surface) and each pose's ScanJob is made
    when its turn comes, with the object's matrix set to that pose's placement. cancel() and the
    end of a pose sequence put the object back; a resumed scan plans the same poses again and
    reuses every frame on disk, so it continues at the pose and frame where it stopped."""

    def __init__(self, scene, ob, out_dir, preset: dict, poses=None, pose_seed: int = 0, resume: bool = False,
                 progress_stream=None, object_name: str | None = None, units: str = "m", pose: int | None = None,
                 steps: range | None = None, one_rig=None):
        """`pose`: only that pose (default every pose); `steps`: a chunk (see the module doc), only
        those turntable steps; reconstruct() is not for chunks. `one_rig`: one rig for every pose (a
        calibrated scan, core.one_rig): a function of the poses' sizing record (core.one_rig.
        sizing_record) returning the rig's (radius, height), or None for each pose's own rig."""
        from ..core.poses import check_pose_dirs, check_pose_index, parse_spec, plan_poses
        from ..core.scannable import pose_coverage
        self.scene, self.ob, self.preset = scene, ob, preset
        self.out_dir = Path(out_dir)
        self._job_args = {"resume": resume, "progress_stream": progress_stream, "object_name": object_name,
                          "units": units, "steps": steps}
        spec = preset["capture"].get("poses", 1) if poses is None else poses
        self.plan = None
        if parse_spec(spec) != []:
            _turntable_home()
            self.base = ob.matrix_world.copy()
            self.plan = plan_poses(TriMesh(*rigmod.mesh_arrays(ob)), spec, pose_seed, coverage=pose_coverage(preset))
            check_pose_dirs(self.out_dir, len(self.plan))
        check_pose_index(pose, self.n_poses)
        self.sizing = None
        if one_rig is not None:
            from ..core import one_rig as one
            _turntable_home()
            mesh = TriMesh(*rigmod.mesh_arrays(ob))
            plan = self.plan or one.pose_plan(mesh, preset, "1")
            self.sizing = one.sizing_record(object_name or ob.name, preset, spec, pose_seed, plan,
                                            one.pose_extents(mesh, plan))
            size = one_rig(self.sizing)
            if size is not None:
                self._job_args["rig_size"] = size
        self._poses = list(range(self.n_poses)) if pose is None else [pose]
        self.jobs: list[ScanJob] = []
        self._start_pose(self._poses[0])

    def _place(self, k: int) -> None:
        from mathutils import Matrix
        _turntable_home()  # the turntable (the object's parent) back at 0 first
        self.ob.matrix_world = Matrix(self.plan[k].placement.tolist()) @ self.base

    def _start_pose(self, k: int) -> None:
        extra = {}
        if self.plan is not None:
            from ..core.poses import truth_pose
            self._place(k)
            extra = {"pose_index": k, "truth_pose": truth_pose(self.plan, k), "pose_info": self.plan[k].scan_info(),
                     "merge": len(self.plan) > 1}
        self.jobs.append(ScanJob(self.scene, self.ob, self.out_dir, self.preset, **self._job_args, **extra))
        if self.n_poses > 1:  # progress lines name the pose: "pose 2/3  frame 12/60  elapsed ...  ETA ..."
            self.job.progress.label = f"pose {k + 1}/{self.n_poses}  frame"

    @property
    def job(self) -> ScanJob:
        """The current pose's ScanJob."""
        return self.jobs[-1]

    @property
    def builder(self):
        return self.job.builder

    @property
    def n_poses(self) -> int:
        return 1 if self.plan is None else len(self.plan)

    @property
    def pose(self) -> int:
        return self.job.pose_index

    @property
    def total(self) -> int:
        """Frames of every pose (each pose has the same turntable sequence)."""
        return len(self._poses) * self.job.total

    @property
    def index(self) -> int:
        """Frames done over every pose."""
        return (len(self.jobs) - 1) * self.job.total + self.job.index

    @property
    def rendered(self) -> int:
        return sum(j.rendered for j in self.jobs)

    @property
    def reused(self) -> int:
        return sum(j.reused for j in self.jobs)

    @property
    def done(self) -> bool:
        return self.job.done and len(self.jobs) >= len(self._poses)

    def step(self) -> bool:
        """One frame of the current pose (the next pose is set up once its predecessor is done).
        False when every pose is done."""
        if self.job.done and not self.done:
            self._start_pose(self._poses[len(self.jobs)])
        self.job.step()
        return not self.done

    def run(self) -> None:
        while self.step():
            pass

    def cancel(self) -> None:
        """Put the object back as it was before the scan (the frames stay on disk)."""
        if self.plan is not None:
            _turntable_home()
            self.ob.matrix_world = self.base

    def reconstruct(self, progress_stream=None, extra: dict | None = None, registration: dict | None = None) -> dict:
        """One pose: its cloud, mesh and report (ScanJob.reconstruct). Several: the object back in the
        first pose (the result's frame), then registration, merge, mesh and report of every pose."""
        if self.plan is None:
            return self.job.reconstruct(progress_stream, extra)
        self._place(0)
        # every pose's frames were detected as they were rendered (or read on resume): the merge
        # takes those clouds instead of decoding every frame again
        builders = [job.fed() for job in self.jobs] if len(self.jobs) == self.n_poses else None
        return pipeline.reconstruct(self.out_dir, self.preset, out_dir=self.out_dir, progress_stream=progress_stream,
                                    builder=builders,
                                    extra={**(extra or {}), "capture": capture_summary(self.jobs, self.scene.render.engine)},
                                    registration=registration)


def capture_summary(jobs, engine: str) -> dict:
    """report.json `capture`: frames rendered and reused, and the render time apart from the
    first frame this process rendered, which includes Eevee's shader compilation (paid once per
    process: each pose's own first frame shows whether a later pose paid it again). After a spread
    scan (`--jobs`, `--scheduler`), the frames the chunk tasks rendered count as rendered, with
    their times (scan_NN/chunks/), though this process found them on disk."""
    counts = [_job_counts(j) for j in jobs]
    secs = [s for _, _, js in counts for s in js]
    rest = secs[1:] or secs
    per_frame = float(np.median(rest)) if rest else None
    out = {"engine": engine, "frames_rendered": sum(c[0] for c in counts), "frames_reused": sum(c[1] for c in counts),
           "first_frame_s": round(secs[0], 3) if secs else None,
           "seconds_per_frame": round(float(np.mean(rest)), 3) if rest else None,
           "shader_compile_s": round(max(0.0, secs[0] - per_frame), 3) if len(secs) > 1 else None,
           "render_total_s": round(float(np.sum(secs)), 3)}
    if engine.startswith("BLENDER_EEVEE") and secs:
        from .render_device import render_device
        out["device"] = render_device()
    if len(jobs) > 1:
        out["poses"] = [{"scan": j.scan_dir.name, "frames_rendered": r, "frames_reused": u,
                         "first_frame_s": round(js[0], 3) if js else None,
                         "seconds_per_frame": round(float(np.mean(js[1:] or js)), 3) if js else None}
                        for j, (r, u, js) in zip(jobs, counts)]
    return out


def _job_counts(job) -> tuple[int, int, list]:
    """A pose's frames rendered, reused and render times: this process's, with the frames it
    reused that a chunk task rendered (its record in scan_NN/chunks/) counted as rendered."""
    import json
    records = [json.loads(p.read_text()) for p in sorted((job.scan_dir / CHUNK_DIR).glob("steps_*.json"))]
    by_chunks = min(job.reused, sum(int(r["rendered"]) for r in records))
    return (job.rendered + by_chunks, job.reused - by_chunks,
            [s for r in records for s in r["render_seconds"]] + list(job.render_seconds))


FRAME_DATETIME = "2000:01:01 00:00:00"


def _fixed_timestamp(path: Path) -> None:
    """Blender stamps each TIFF with the time it was written (tag DateTime): overwritten in place with
    a fixed time, so the same frame rendered by any process, at any time, is the same bytes."""
    import tifffile
    with tifffile.TiffFile(path, mode="r+") as tif:
        tag = tif.pages[0].tags.get("DateTime")
        if tag is not None and len(str(tag.value)) == len(FRAME_DATETIME):
            tag.overwrite(FRAME_DATETIME)


def _turntable_home() -> None:
    """The turntable at 0 degrees and the scene's matrices updated (when there is a rig)."""
    if rigmod.TURNTABLE in bpy.data.objects:
        rigmod.set_turntable_angle(0.0)
        bpy.context.view_layer.update()


@contextmanager
def _quiet_stdout():
    """Blender prints a status line per render tile to stdout; keep our progress lines readable."""
    import sys
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        yield
        return
    sys.stdout.flush()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    try:
        yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


def reset_scene():
    """An empty scene for headless scans (keeps registered classes)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    return bpy.context.scene


def scan_file(mesh_spec: str, out_dir, preset: dict, resume: bool = False, progress_stream=None,
              reconstruct: bool = True, up: str = "+Z", units: str = "auto", max_faces: int = MAX_FACES,
              poses=None, pose_seed: int = 0, registration: dict | None = None, pose: int | None = None,
              steps: range | None = None, rig_size: tuple[float, float] | None = None) -> dict:
    """Headless scan of a mesh file (or 'suzanne'): new scene, rig, frames, reconstruction, report.

    The mesh is checked first (core.validate: size, units, faces, manifoldness, placement); what was
    found goes into report.json under `input`, its warnings to progress_stream (stderr). `poses` as
    `scan --poses` (core.poses; default the preset's capture.poses): each pose turns and places the
    object before its turn (ObjectScan, the same as the UI's Scan). `pose`, `steps`: render only
    that chunk, and reconstruct nothing (`scan --pose K --frame-range A:B`). `rig_size` (radius,
    height): one rig for every pose, sized to that cylinder (a calibrated scan, core.one_rig)."""
    import sys
    out_dir = Path(out_dir).resolve()
    name = "suzanne" if mesh_spec.lower() == "suzanne" else Path(mesh_spec).stem
    mesh, check = load_checked_mesh(mesh_spec, up, units, max_faces)
    for w in check.get("warnings", []):
        print(f"turntable-scanner: warning: {w}", file=progress_stream or sys.stderr)
    extra = {"input": check}
    poses = preset["capture"].get("poses", 1) if poses is None else poses
    if pose is not None and steps is None:  # one pose's every step, as a chunk
        steps = range(int(preset["capture"].get("frames", 400)))
    chunk = {"pose": pose, "steps": steps}
    reconstruct = reconstruct and steps is None
    colors = mesh_colors(mesh_spec, mesh, preset)
    if preset["capture"].get("engine") == "raycast":
        return _raycast_scan(mesh, name, out_dir, preset, resume, progress_stream, reconstruct, check["units"], extra,
                             poses, pose_seed, registration, chunk, colors, rig_size)
    scene = reset_scene()
    ob = (rigmod.mesh_object_from_file("suzanne", up=up) if mesh_spec.lower() == "suzanne"
          else rigmod.object_from_trimesh(mesh, name))
    if colors is not None:
        rigmod.set_face_colors(ob.data, colors)
    job = ObjectScan(scene, ob, out_dir, preset, poses, pose_seed, resume=resume, progress_stream=progress_stream,
                     object_name=name, units=check["units"], **chunk,
                     **({"one_rig": lambda _: rig_size} if rig_size is not None else {}))
    job.run()
    if not reconstruct:
        return {"scan_dir": str(job.jobs[0].scan_dir), "scan_dirs": [str(j.scan_dir) for j in job.jobs]}
    return job.reconstruct(progress_stream, extra, registration)


def mesh_colors(mesh_spec: str, mesh: TriMesh, preset: dict):
    """capture.texture 'mesh': the mesh file's own colours, a linear albedo per face
    (core.mesh_io.read_face_colors); None for the other textures. A file without colours is an error."""
    if preset["capture"].get("texture", "none") != "mesh":
        return None
    colors = None if mesh_spec.lower() == "suzanne" else read_face_colors(mesh_spec)
    if colors is None or len(colors) != len(mesh.faces):
        raise InputError(f"capture.texture 'mesh' scans the mesh's own vertex colours, and {mesh_spec} has none; "
                         "expected a PLY/OBJ with vertex colours, or texture 'checker' or 'none'",
                         preset.get("name"), "capture.texture")
    return colors


def load_checked_mesh(mesh_spec: str, up: str = "+Z", units: str = "auto", max_faces: int = MAX_FACES):
    """The mesh to scan, validated (core.validate.inspect_mesh) and re-centred on the turntable in
    double precision, and what the checks found. Blender's Suzanne is taken as it is (metres)."""
    if mesh_spec.lower() == "suzanne":
        mesh = load_trimesh("suzanne", up)
        return mesh, {"file": "suzanne", "units": "m" if units == "auto" else units, "units_source": "builtin",
                      "faces": int(len(mesh.faces)), "vertices": int(len(mesh.vertices)), "warnings": []}
    check_mesh_file(mesh_spec, max_faces)
    mesh, check = inspect_mesh(load_trimesh(mesh_spec, up), mesh_spec, units, max_faces)
    return mesh, check.as_dict()


def load_trimesh(mesh_spec: str, up: str = "+Z") -> TriMesh:
    """A mesh file as a TriMesh (its `up` axis turned to +Z), or Blender's Suzanne for 'suzanne'."""
    if mesh_spec.lower() != "suzanne":
        from ..core.mesh_io import read_mesh, set_up_axis
        return set_up_axis(read_mesh(mesh_spec), up)
    ob = rigmod.mesh_object_from_file("suzanne", up=up)
    mesh = TriMesh(*rigmod.mesh_arrays(ob))
    bpy.data.objects.remove(ob)
    return mesh


def _raycast_scan(mesh, name, out_dir, preset, resume, progress_stream, reconstruct, units="m", extra=None,
                  poses="1", pose_seed: int = 0, registration: dict | None = None, chunk: dict | None = None,
                  colors=None, rig_size=None):
    """The analytic renderer (core.simulate) instead of Blender's: same scan contract, no GPU path.
    `chunk` ({"pose", "steps"}): only those frames (simulate_poses, simulate_scan); `rig_size`: one
    rig for every pose."""
    from ..core.poses import check_pose_index
    from ..core.raycast_render import RaycastSettings
    from ..core.simulate import simulate_poses, simulate_scan
    chunk = chunk or {}
    timer = StageTimer()
    # the preset's ambient light (as Eevee's world colour); the renderer's own default otherwise
    settings = RaycastSettings(ambient=float(preset["rig"].get("ambient", RaycastSettings.ambient)), face_colors=colors,
                               supersample=int(preset["capture"].get("raycast_supersample", 1)))
    with timer.stage("render"):
        if str(poses).strip() == "1":
            check_pose_index(chunk.get("pose"), 1)
            scans = [simulate_scan(mesh, out_dir, preset, settings, progress_stream=progress_stream, object_name=name,
                                   resume=resume, units=units, steps=chunk.get("steps"), rig_size=rig_size)]
        else:
            scans = simulate_poses(mesh, out_dir, preset, poses, pose_seed, settings=settings,
                                   progress_stream=progress_stream, object_name=name, resume=resume, units=units,
                                   rig_size=rig_size, **chunk)
    if not reconstruct:
        return {"scan_dir": str(scans[0].root), "scan_dirs": [str(s.root) for s in scans]}
    source = scans[0].root if len(scans) == 1 else out_dir
    return pipeline.reconstruct(source, preset, out_dir=out_dir, progress_stream=progress_stream, timer=timer,
                                extra=extra, registration=registration)
