"""Robustness: inputs checked before work starts, content checked while it runs, outputs all or nothing.

Every problem is an InputError (exit 2) or a flag in report.json (`checks`, exit 3) that names the
file, the field or frame, what was found and what was expected. The policy for each odd input is in
docs/robustness.md; in short:

- meshes: empty or flat -> error; non-manifold or open -> warning (the scanner images surfaces and the
  evaluation measures point-to-triangle distances, neither needs a closed manifold); more than
  `max_faces` faces -> error before the file is loaded (PLY/STL/OBJ headers), `--max-faces` raises the
  limit (the ground truth is never decimated: it is what the result is measured against); far from the
  origin -> re-centred on the turntable in double precision, with a warning; units -> `--units`, or
  inferred from the size (`auto`: a longest axis of 1 mm to 3 m is metres, 3 to 3000 is millimetres,
  with a warning), recorded in scan.json; larger than the turntable (over 3 m) or under 1 mm -> error.
- frames: every listed frame is checked from its header (exists, decodable header, size, channels,
  bit depth, not truncated) and the sequence (consecutive indices, increasing even angle steps) before
  any is decoded; frames with no laser or saturated are flagged per frame while processing.
- output directories: not writable, inside the input, or holding a different scan -> error.
"""

from __future__ import annotations

import os
import shutil
import stat
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .background import OutsidePoints
from .errors import InputError

MAX_FACES = 2_000_000
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254}
OBJECT_SIZE_M = (0.001, 3.0)  # longest axis of an object a turntable can carry, in metres
FAR_FROM_ORIGIN = 100.0  # warn when the mesh's centre is this many times its size from the origin
SATURATED_FRACTION = 0.5  # a frame with at least this share of pixels clipped in every channel
OUTSIDE_TURNTABLE_FRACTION = 0.05  # stripe points beyond the working cylinder that flag the scan
# frames without a stripe are expected where the stripe fades out: the laser sheet leaves the object
# (or grazes an edge) as the turntable turns, and the stripe shrinks over the frames before. A run
# of such frames is unexpected (flagged) when the frames on both sides of it have a stripe of at least
# this share of the scan's median stripe: a stripe does not vanish in one step and come back in the
# next few (a frame lost, the laser off); it fades on at least one side
FADED_STRIPE_FRACTION = 0.25
STAGING_PREFIX = ".staging-"
_HUGE_WHY = ("The ground truth is never decimated here: it is what the result is measured against, and "
             f"beyond {MAX_FACES:,} faces rendering and evaluating take minutes and gigabytes per object.")


# ---------------------------------------------------------------- meshes

def header_face_count(path) -> int | None:
    """Faces a mesh file declares, read from its header without loading it (PLY, binary STL);
    OBJ by counting face lines; None for other formats."""
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        if suffix == ".ply":
            with open(path, "rb") as fh:
                for _ in range(200):
                    line = fh.readline()
                    if not line or line.strip() == b"end_header":
                        break
                    parts = line.split()
                    if len(parts) == 3 and parts[0] == b"element" and parts[1] == b"face":
                        return int(parts[2])
            return None
        if suffix == ".stl":
            size = path.stat().st_size
            with open(path, "rb") as fh:
                head = fh.read(84)
            if len(head) == 84:
                n = int.from_bytes(head[80:84], "little")
                if 84 + 50 * n == size:  # binary STL (ASCII STL starts with 'solid' and has no count)
                    return n
            return None
        if suffix == ".obj":
            count, tail = 0, b"\n"
            with open(path, "rb") as fh:
                while chunk := fh.read(1 << 24):
                    block = tail + chunk
                    count += block.count(b"\nf ")
                    tail = block[-2:]
            return count
    except (OSError, ValueError):
        return None
    return None


def check_mesh_file(path, max_faces: int = MAX_FACES) -> None:
    """Before loading: the file exists and declares no more than max_faces faces (0 = no limit)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("mesh file not found" if not path.exists() else "is not a file", path)
    n = header_face_count(path)
    if max_faces and n is not None and n > max_faces:
        raise InputError(f"mesh declares {n:,} faces, more than the limit of {max_faces:,}; expected at most "
                         f"{max_faces:,} faces: decimate it, or pass --max-faces {n} (0 = no limit). "
                         f"{_HUGE_WHY}", path)


@dataclass
class MeshCheck:
    """What the checks found about an input mesh (goes into report.json under `input`)."""
    file: str
    faces: int
    vertices: int
    units: str
    units_source: str  # "given" (--units) or "size" (inferred from the size)
    longest_axis: float  # in the file's units
    longest_axis_m: float
    offset: float  # distance of the bounding-box centre from the origin before re-centring, file units
    boundary_edges: int
    non_manifold_edges: int
    warnings: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return dict(self.__dict__)


def edge_counts(faces: np.ndarray) -> tuple[int, int]:
    """(boundary edges: used by one face, non-manifold edges: used by three or more)."""
    if len(faces) == 0:
        return 0, 0
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2).astype(np.int64)
    e.sort(axis=1)
    key = e[:, 0] * (int(faces.max()) + 1) + e[:, 1]
    _, counts = np.unique(key, return_counts=True)
    return int(np.sum(counts == 1)), int(np.sum(counts > 2))


def infer_units(longest_axis: float, path, units: str = "auto") -> tuple[str, str]:
    """The mesh's length unit: given (checked for a plausible size), or inferred from its size."""
    lo, hi = OBJECT_SIZE_M
    if units != "auto":
        if units not in UNITS:
            raise InputError(f"unknown unit {units!r}; expected one of {['auto', *UNITS]}", path, "--units")
        size_m = longest_axis * UNITS[units]
        if size_m > hi:
            raise InputError(f"longest axis {longest_axis:.4g} {units} = {size_m:.4g} m: larger than the turntable "
                             f"(objects up to {hi:g} m); expected a smaller object, or the right --units "
                             f"(as millimetres it would be {longest_axis / 1000:.4g} m)", path)
        if size_m < lo:
            raise InputError(f"longest axis {longest_axis:.4g} {units} = {size_m:.4g} m: smaller than the "
                             f"{lo * 1000:g} mm the scanner resolves; expected an object of {lo * 1000:g} mm "
                             "to 3 m, or the right --units", path)
        return units, "given"
    if lo <= longest_axis <= hi:
        return "m", "size"
    if lo <= longest_axis / 1000.0 <= hi:
        return "mm", "size"
    raise InputError(f"longest axis {longest_axis:.4g} units: no unit makes it an object for a turntable "
                     f"({lo * 1000:g} mm to {hi:g} m; as metres {longest_axis:.4g} m, as millimetres "
                     f"{longest_axis / 1000:.4g} m); expected a mesh of that size, or pass --units", path)


def inspect_mesh(mesh, path, units: str = "auto", max_faces: int = MAX_FACES):
    """Check a loaded mesh (already turned to +Z up); return it re-centred on the turntable (in double
    precision, before Blender's single-precision vertices) and what was found."""
    from .evaluate import object_parts
    from .mesh_io import TriMesh
    from .rig_geometry import place_on_turntable
    v, f = mesh.vertices, mesh.faces
    if max_faces and len(f) > max_faces:
        raise InputError(f"mesh has {len(f):,} faces, more than the limit of {max_faces:,}; expected at most "
                         f"{max_faces:,} faces: decimate it, or pass --max-faces {len(f)} (0 = no limit). "
                         f"{_HUGE_WHY}", path)
    used = np.unique(f)
    if used.size < 3:
        raise InputError(f"mesh has no usable triangles ({len(f)} faces on {used.size} vertices)", path)
    vu = v[used]
    lo, hi = vu.min(axis=0), vu.max(axis=0)
    ext = hi - lo
    longest = float(ext.max())
    if not longest > 0 or ext[2] <= 1e-9 * longest:
        raise InputError(f"mesh is flat (extent {ext[0]:.4g} x {ext[1]:.4g} x {ext[2]:.4g} along x, y, z): "
                         "expected a solid object with height along its up axis; check --up", path)
    unit, source = infer_units(longest, path, units)
    centre = (lo + hi) / 2.0
    offset = float(np.linalg.norm([centre[0], centre[1], lo[2]]))
    boundary, non_manifold = edge_counts(f)
    check = MeshCheck(str(path), int(len(f)), int(len(v)), unit, source, longest, longest * UNITS[unit], offset,
                      boundary, non_manifold)
    name = Path(str(path)).name
    if source == "size" and unit != "m":
        check.warnings.append(f"{name}: longest axis {longest:.4g} units is too large for metres on a turntable: "
                              f"read as millimetres ({longest / 1000:.4g} m); pass --units to say otherwise")
    if offset > FAR_FROM_ORIGIN * longest:
        check.warnings.append(f"{name}: the mesh sits {offset:.4g} {unit} from the origin ({offset / longest:.0f} "
                              "times its size): re-centred on the turntable in double precision")
    if non_manifold:
        check.warnings.append(f"{name}: {non_manifold} non-manifold edges (shared by 3 or more faces): scanned "
                              "as a surface; the ground truth keeps them")
    if boundary:
        check.warnings.append(f"{name}: open mesh ({boundary} boundary edges): scanned as a surface; backward "
                              "accuracy counts the vertices around the holes too")
    fragments = object_parts(TriMesh(v, f))[1]
    if fragments:
        check.warnings.append(
            f"{name}: {fragments['fragments']} floating fragments ({fragments['vertices']} vertices, "
            f"{fragments['area_pct']:.2g} % of the area, up to {fragments['farthest_pct_L']:.3g} % of L from the rest): "
            "scan debris? Scanned as they are; backward accuracy on the scannable surface counts the object's "
            "parts (accuracy.truth_fragments reports the fragments apart)")
    if used.size < len(v):  # unreferenced vertices would shift the placement and the bounding box
        remap = np.full(len(v), -1, np.int64)
        remap[used] = np.arange(used.size)
        mesh = TriMesh(vu, remap[f])
        check.warnings.append(f"{name}: {len(v) - used.size} vertices used by no face were dropped")
    placed, _, _ = place_on_turntable(mesh)
    return placed, check


# ---------------------------------------------------------------- frames

PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"


def frame_header(path) -> tuple[int, int, int, str]:
    """(width, height, channels, dtype) of a frame from its header, without decoding the pixels;
    raises InputError for a missing, undecodable or truncated file."""
    return _frame_header(path)[0]


def _frame_header(path, known: dict | None = None) -> tuple[tuple[int, int, int, str], "TiffLayout | None"]:
    """frame_header and, for a TIFF, its core.images.TiffLayout (for the reader). `known`: the
    layouts of the sequence's frames parsed so far (images.same_tiff_layout: a frame whose leading
    bytes and size are those of one already parsed is not parsed again, 1 ms a frame)."""
    layout = None
    path = Path(path)
    try:
        st = os.stat(path)
    except OSError:
        st = None
    if st is None or not stat.S_ISREG(st.st_mode):
        raise InputError("frame file is missing", path)
    size = st.st_size
    suffix = path.suffix.lower()
    try:
        if suffix in (".tif", ".tiff"):
            from .images import remember_tiff_layout, same_tiff_layout, tiff_layout
            layout = same_tiff_layout(path, size, known) if known is not None else None
            if layout is None:
                layout = tiff_layout(path)
                if known is not None:
                    remember_tiff_layout(path, size, layout, known)
            shape, dtype, end = layout.shape, str(np.dtype(layout.dtype).newbyteorder("=")), layout.end
            if end > size:
                raise InputError(f"truncated: the image data ends at byte {end}, the file has {size} bytes; "
                                 "delete it and rerun the scan with --resume", path)
            h, w = shape[0], shape[1]
            ch = shape[2] if len(shape) == 3 else 1
        else:
            from PIL import Image
            with Image.open(path) as im:
                w, h = im.size
                ch = len(im.getbands())
                dtype = "uint16" if im.mode.startswith("I;16") else "uint8"
                fmt = im.format
            with open(path, "rb") as fh:
                fh.seek(max(0, size - 16))
                tail = fh.read()
            if (fmt == "PNG" and not tail.endswith(PNG_END)) or (fmt == "JPEG" and b"\xff\xd9" not in tail):
                raise InputError(f"truncated: no end-of-image marker in the last bytes of this {fmt} file "
                                 f"({size} bytes)", path)
    except InputError:
        raise
    except Exception as exc:  # every decoder has its own exception types
        raise InputError(f"cannot read the image header ({type(exc).__name__}: {exc}); expected a TIFF, PNG "
                         "or JPEG frame: the file is corrupt", path) from None
    return (int(w), int(h), int(ch), dtype), layout


def frame_ok(path, width: int, height: int) -> bool:
    """Whether a frame on disk has a sound header of the right size (to reuse it on --resume)."""
    try:
        w, h, _, _ = frame_header(path)
    except InputError:
        return False
    return (w, h) == (width, height)


def check_frames(scan) -> dict:
    """Before any frame is decoded: the sequence of frames in scan.json is whole and in order, and
    every listed frame file (laser on and off) has a sound header of the right size. Returns the
    TIFF frames' layouts by path (core.images.TiffLayout), for the reader."""
    from .scan_format import SCAN_JSON
    path = Path(scan.root or ".") / SCAN_JSON
    frames = scan.frames
    for prev, cur in zip(frames, frames[1:]):
        if cur.index != prev.index + 1:
            missing = list(range(prev.index + 1, cur.index))[:5]
            raise InputError(f"frame index {missing[0] if missing else cur.index} is missing from the sequence "
                             f"(after frame {prev.index} comes {cur.index}); expected consecutive indices, one "
                             "frame per turntable step", path, "frames")
    # each laser's frames (listed laser by laser) make one turn in even steps
    for laser_id in dict.fromkeys(f.laser_id for f in frames):
        pos = [i for i, f in enumerate(frames) if f.laser_id == laser_id]
        if len(pos) < 2:
            continue
        steps = np.diff([frames[i].angle_deg for i in pos])
        step = float(np.median(steps))
        if step <= 0:
            raise InputError("frame angles do not increase: frames are out of order", path, "frames")
        for j, s in enumerate(steps):
            if s <= 0 or abs(s - step) > 0.01 * abs(step) + 1e-9:
                prev, i = frames[pos[j]], pos[j + 1]
                f = frames[i]
                raise InputError(f"frame {f.index} is at {f.angle_deg:g} degrees, {s:g} after frame {prev.index}; "
                                 f"expected {prev.angle_deg + step:g} (even steps of {step:g} degrees): the "
                                 "frames are out of order or one is missing", path, f"frames[{i}].angle_deg")
    cam = scan.camera
    layouts, known = {}, {}
    for f in [*frames, *scan.laser_off]:
        fp = scan.frame_path(f)
        kind = "laser-off frame" if f.laser_id is None else "frame"
        try:
            (w, h, ch, dtype), layouts[fp] = _frame_header(fp, known)
        except InputError as exc:
            raise InputError(f"{kind} {f.index}: {exc}") from None
        if list(getattr(scan, "orient", ()) or ()).count("transpose") % 2:
            w, h = h, w  # image.orient turns the stored frame before use
        if (w, h) != (cam.width, cam.height):
            raise InputError(f"{kind} {f.index} is {w}x{h} pixels (after image.orient); expected "
                             f"{cam.width}x{cam.height} (scan.json image.width x image.height)", fp)
        if ch not in (1, 3, 4):
            raise InputError(f"{kind} {f.index} has {ch} channels; expected RGB (or grey)", fp)
        if dtype not in ("uint8", "uint16", "float32", "float64"):
            raise InputError(f"{kind} {f.index} has pixel type {dtype}; expected 8- or 16-bit", fp)
    return {p: lay for p, lay in layouts.items() if lay is not None}


@dataclass
class FrameChecks:
    """Content problems found per frame while processing: no laser, saturation, and stripe points
    beyond the turntable's working cylinder (an object larger than the turntable)."""
    threshold: float | None = None
    problems: list = field(default_factory=list)
    points_above_floor: int = 0
    points_outside: int = 0
    outside: OutsidePoints = field(default_factory=OutsidePoints)  # those points, for the background test
    stripe_points: dict = field(default_factory=dict)  # laser id -> [(frame index, stripe points)], in frame order

    def frame(self, frame, path, image, stripes: int, color=(1.0, 0.0, 0.0), saturated: float | None = None,
              peak: float | None = None) -> None:
        """Flag a saturated frame, or note one without a stripe (summary() decides whether that was
        expected). `image` is the frame as stored (core.images.RawFrame; None when the measures
        below are given); `saturated` its saturated_fraction and `peak` its brightest_laser when
        already measured (the frame readers do)."""
        saturated = saturated_fraction(image) if saturated is None else saturated
        self.stripe_points.setdefault(frame.laser_id, []).append((int(frame.index), int(stripes)))
        base = {"frame": int(frame.index), "file": str(path)}
        if saturated >= SATURATED_FRACTION:
            self.problems.append({**base, "problem": "saturated",
                                  "found": f"{100 * saturated:.0f} % of pixels at full scale in every channel",
                                  "expected": f"under {100 * SATURATED_FRACTION:.0f} % (lower the exposure or "
                                              "laser power)"})
        elif stripes == 0:
            peak = brightest_laser(image, color) if peak is None else peak
            self.problems.append({**base, "problem": "no_laser",
                                  "found": f"no stripe (brightest laser intensity {peak:.3g}, threshold "
                                           f"{self.threshold})", "laser_id": frame.laser_id})

    def points(self, above_floor: int, outside: int) -> None:
        self.points_above_floor += int(above_floor)
        self.points_outside += int(outside)

    def _stripe_neighbours(self) -> dict:
        """(laser id, frame index) of each frame without a stripe -> (stripe points in the nearest
        frame with a stripe before its run, and after it; the median stripe over frames with one).
        The turntable turns a full circle: the frames wrap around."""
        out = {}
        for laser_id, seq in self.stripe_points.items():
            counts = np.array([c for _, c in seq])
            if not (counts > 0).any():
                continue
            median = float(np.median(counts[counts > 0]))
            n = len(counts)
            has = np.flatnonzero(counts > 0)
            for i in np.flatnonzero(counts == 0):
                after = has[np.searchsorted(has, i) % len(has)]
                before = has[(np.searchsorted(has, i) - 1) % len(has)]
                out[(laser_id, seq[i][0])] = (int(counts[before]), int(counts[after]), median, n)
        return out

    def summary(self, scan) -> dict:
        flags = []
        by_kind = {}
        neighbours = self._stripe_neighbours()
        problems, expected_misses = [], []
        for p in self.problems:
            p = dict(p)
            if p["problem"] == "no_laser":
                before, after, median, _ = neighbours.get((p.pop("laser_id"), p["frame"]), (0, 0, 0.0, 0))
                if min(before, after) < FADED_STRIPE_FRACTION * median:  # the stripe faded out: the sheet missed
                    expected_misses.append(p["frame"])
                    continue
                p["expected"] = (f"a laser stripe: the nearest frames with one have {before} and {after} stripe points "
                                 f"(the scan's median {median:.0f}); a stripe leaving the object fades over several "
                                 "frames, it does not vanish in one (a lost frame, the laser off?)")
            problems.append(p)
            by_kind.setdefault(p["problem"], []).append(p["frame"])
        for kind, frames in by_kind.items():
            what = "saturated" if kind == "saturated" else "without a laser stripe where one was expected"
            flags.append(f"{len(frames)} of {len(scan.frames)} frames {what}: {_frame_list(frames)}")
        frames_per_laser = {lid: len(seq) for lid, seq in self.stripe_points.items()}
        background = int(self.outside.background(frames_per_laser, scan.turntable).sum())
        on_object = self.points_outside - background
        frac = on_object / max(1, self.points_above_floor - background)
        if frac > OUTSIDE_TURNTABLE_FRACTION:
            flags.append(f"{100 * frac:.1f} % of the stripe points lie outside the turntable's working cylinder "
                         f"(scan.json turntable.radius {scan.turntable.radius:.4g}, height "
                         f"{scan.turntable.height:.4g}) and were dropped: the object is larger than the "
                         f"turntable (those points turn with it, or join its inside part); expected under "
                         f"{100 * OUTSIDE_TURNTABLE_FRACTION:.0f} %: give scan.json a larger turntable.radius/height "
                         "if the scanner's plate allows, or scan a smaller object")
        out = {"frames": problems, "points_outside_turntable": on_object,
               "points_above_floor": self.points_above_floor - background, "points_background": background,
               "flags": flags}
        if background:
            out["background_why"] = (
                "stripe points outside the working cylinder that do not turn with the turntable (at one place in "
                f"at least {100 * self.outside.settings.static_fraction:.0f} % of a laser's frames) and are not "
                "joined to the object: the laser on the scanner's walls, housing or base; dropped, not flagged")
        if expected_misses:
            out["frames_without_stripe_expected"] = {
                "frames": expected_misses,
                "why": (f"the stripe fades out beside them (on one side at least, under {100 * FADED_STRIPE_FRACTION:.0f} % of "
                        "the median stripe): the laser sheet misses the object or grazes an edge there")}
        return out


def brightest_laser(image, color=(1.0, 0.0, 0.0)) -> float:
    """The frame's largest stripe intensity (core.detect.stripe_intensity), for the message of a
    frame in which no stripe was found."""
    from .detect import stripe_intensity
    intensity = stripe_intensity(image.linear(), None, color)
    return float(intensity.max()) if intensity.size else 0.0


def saturated_fraction(image) -> float:
    """Share of pixels at full scale in every channel, from every 4th pixel of every 4th row of
    the stored values (core.images.RawFrame), the red channel tested first."""
    sample = image.pixels[::4, ::4]
    full = image.stored_value(0.999)
    hit = np.flatnonzero(sample[..., 0] >= full)
    if hit.size == 0:
        return 0.0
    rows, cols = np.divmod(hit, sample.shape[1])
    return float(np.count_nonzero(np.all(sample[rows, cols, 1:3] >= full, axis=-1))) / (sample.shape[0] * sample.shape[1])


def _frame_list(frames) -> str:
    shown = ", ".join(str(f) for f in frames[:10])
    return shown + (f" and {len(frames) - 10} more" if len(frames) > 10 else "")


def check_truth_fits(scan) -> None:
    """A scan that names its ground truth: the object must fit the turntable's working cylinder
    (points outside it are dropped, which would cut the object silently)."""
    if not scan.truth or not scan.truth.get("mesh"):
        return
    p = (Path(scan.root or ".") / scan.truth["mesh"])
    if not p.exists():
        return
    from .mesh_io import read_mesh
    from .scan_format import SCAN_JSON
    from .triangulate import axial_radial
    m = read_mesh(p)
    pose = np.asarray(scan.truth.get("pose", np.eye(4)), dtype=float)
    v = m.vertices @ pose[:3, :3].T + pose[:3, 3]
    h, r = axial_radial(v, scan.turntable)
    tt = scan.turntable
    where = Path(scan.root or ".") / SCAN_JSON
    if r.max() > tt.radius:
        raise InputError(f"{tt.radius:.4g}, but the object ({p.name}) reaches {r.max():.4g} from the axis: it is "
                         f"larger than the turntable; expected a radius of at least {r.max():.4g}", where,
                         "turntable.radius")
    if h.max() > tt.height:
        raise InputError(f"{tt.height:.4g}, but the object ({p.name}) is {h.max():.4g} tall: expected a height of "
                         f"at least {h.max():.4g}", where, "turntable.height")


def remove_stale_temporaries(directory) -> int:
    """Delete the temporary files a killed writer left (.NAME.tmpPID...); returns how many."""
    directory = Path(directory)
    n = 0
    if directory.is_dir():
        for p in directory.glob(".*.tmp*"):
            if p.is_file():
                p.unlink(missing_ok=True)
                n += 1
    return n


# ---------------------------------------------------------------- output directories

def check_output_dir(out, input_folders=(), input_files=(), batch: bool | None = None, resume: bool = False) -> Path:
    """The output directory can be written, is not inside an input folder (its results would be read
    as input next time), holds no input mesh (a scan rewrites truth.ply there), and does not hold a
    result of the other kind (a batch's summary where one scan goes, or one scan where a batch goes;
    a batch again only with --resume). Whether it holds a different scan is check_output's job."""
    out = Path(out).resolve()
    for folder in input_folders:
        folder = Path(folder).resolve()
        if out == folder or out.is_relative_to(folder):
            raise InputError(f"is inside the input folder {folder}: the next run over that folder would take "
                             "these results for objects to scan; expected an output directory outside it",
                             out, "--out")
    for f in input_files:
        f = Path(f).resolve()
        if f.is_relative_to(out):
            raise InputError(f"holds the input mesh {f}, which the scan's outputs could overwrite; expected an "
                             "output directory that does not contain the inputs", out, "--out")
    if batch is not None and out.is_dir():
        from .scan_format import SCAN_JSON
        single = any(out.glob(f"scan_*/{SCAN_JSON}"))
        summary = (out / "summary.json").exists()
        if batch and single:
            raise InputError("already holds a single object's scan (scan_NN/); expected an empty directory or an "
                             "earlier batch's for a batch scan", out, "--out")
        if not batch and summary:
            raise InputError("already holds a batch (summary.json); expected an empty directory or an earlier "
                             "scan of this object", out, "--out")
        if batch and summary and not resume:
            raise InputError("already holds a batch (summary.json); pass --resume to continue it, or choose an "
                             "empty --out directory", out, "--out")
    probe = out
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise InputError(f"{probe} is a file, not a directory; expected a directory for the results", out, "--out")
    try:  # a probe file in the nearest folder that exists: nothing is created before the run starts
        test = probe / f".write-test-{os.getpid()}"
        test.write_bytes(b"")
        test.unlink()
    except OSError as exc:
        raise InputError(f"cannot write here ({exc.strerror or exc}); expected a writable directory",
                         out, "--out") from None
    return out


class OutputSet:
    """A run's result files (clouds, meshes, report), written into a hidden staging folder in the
    output directory and moved into place together when the run succeeds, report.json last; on a
    failure the staging folder is removed. A failed run leaves no half-written mesh or report, and a
    previous result in the same folder stays whole."""

    def __init__(self, out_dir):
        self.out = Path(out_dir)
        self.dir = self.out / f"{STAGING_PREFIX}{os.getpid()}"

    def __enter__(self) -> "OutputSet":
        self.out.mkdir(parents=True, exist_ok=True)
        for old in self.out.glob(f"{STAGING_PREFIX}*"):  # left by a killed run
            shutil.rmtree(old, ignore_errors=True)
        self.dir.mkdir()
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is not None:
            shutil.rmtree(self.dir, ignore_errors=True)
            return False
        names = sorted((p.name for p in self.dir.iterdir()), key=lambda n: (n == "report.json", n))
        for name in names:
            os.replace(self.dir / name, self.out / name)
        self.dir.rmdir()
        return False


# ---------------------------------------------------------------- results

def flag_reasons(report: dict) -> list[str]:
    """Why a finished result is flagged (exit 3): it fails the 2020 report's accuracy rule against
    the ground truth, the content checks found frames or points that make it untrustworthy, or a
    pose's registration was ambiguous or failed (that pose is left out of the merge)."""
    reasons = []
    acc = report.get("accuracy")
    if acc and not acc.get("passes_report_rule", True):
        reasons.append(f"fails the 2020 report's rule (forward {acc['forward_pct']:.2f} %, expected >= 90 %; "
                       f"max forward error {acc['forward']['max_pct_L']:.2f} % of L, expected <= 5 %)")
    reasons += list((report.get("checks") or {}).get("flags", []))
    for pose in (report.get("registration") or {}).get("poses", []):
        if pose.get("status") in ("ambiguous", "failed"):
            reasons.append(f"pose {pose['scan']} left out of the merge: registration {pose['status']}"
                           + (f" ({pose['message']})" if pose.get("message") else ""))
    return reasons
