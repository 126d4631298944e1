"""core.validate without the command line: frame headers (TIFF, PNG, JPEG), mesh checks, units."""

import numpy as np
import pytest

from turntable_scanner.core.errors import InputError
from turntable_scanner.core.mesh_io import TriMesh, write_mesh
from turntable_scanner.core.validate import (OutputSet, check_mesh_file, edge_counts, frame_header, frame_ok,
                                             header_face_count, infer_units, inspect_mesh)


@pytest.mark.parametrize("suffix", [".tif", ".png", ".jpg"])
def test_frame_header_reads_size_and_catches_truncation(tmp_path, suffix):
    import imageio.v3 as iio
    img = (np.random.default_rng(0).random((30, 40, 3)) * 255).astype(np.uint8)
    path = tmp_path / f"f{suffix}"
    iio.imwrite(path, img)
    assert frame_header(path)[:3] == (40, 30, 3)
    assert frame_ok(path, 40, 30) and not frame_ok(path, 41, 30)
    path.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    with pytest.raises(InputError, match="truncated|cannot read") as exc:
        frame_header(path)
    assert str(path) in str(exc.value)
    assert not frame_ok(path, 40, 30)


def test_edge_counts_and_mesh_warnings(tmp_path, icosphere):
    assert edge_counts(icosphere.faces) == (0, 0)
    open_mesh = TriMesh(icosphere.vertices, icosphere.faces[1:])
    assert edge_counts(open_mesh.faces)[0] == 3
    placed, check = inspect_mesh(open_mesh, "open.ply")
    assert check.boundary_edges == 3 and any("open mesh" in w for w in check.warnings)
    lo = placed.vertices.min(axis=0)
    hi = placed.vertices.max(axis=0)
    assert abs(lo[2]) < 1e-12 and np.allclose((lo + hi)[:2] / 2, 0)
    assert not any("fragments" in w for w in check.warnings)


def test_floating_fragments_are_named_in_the_mesh_warnings(icosphere):
    """Scan debris (a tiny triangle floating beside the object) is scanned as it is, and the warning
    says how the accuracy treats it."""
    n = len(icosphere.vertices)
    speck = np.array([[0.2, 0.0, 0.0], [0.202, 0.0, 0.0], [0.2, 0.002, 0.0]])
    mesh = TriMesh(np.concatenate([icosphere.vertices, speck]), np.concatenate([icosphere.faces, [[n, n + 1, n + 2]]]))
    placed, check = inspect_mesh(mesh, "debris.ply")
    assert len(placed.vertices) == n + 3
    warning = next(w for w in check.warnings if "floating fragments" in w)
    assert warning.startswith("debris.ply: 1 floating fragments (3 vertices") and "truth_fragments" in warning


def test_units_policy():
    assert infer_units(0.3, "a.ply") == ("m", "size")
    assert infer_units(300.0, "a.ply") == ("mm", "size")
    assert infer_units(30.0, "a.ply", "cm") == ("cm", "given")
    with pytest.raises(InputError, match="no unit makes it"):
        infer_units(1e7, "a.ply")
    with pytest.raises(InputError, match="larger than the turntable"):
        infer_units(300.0, "a.ply", "m")
    with pytest.raises(InputError, match="smaller than"):
        infer_units(0.5, "a.ply", "mm")


def test_face_count_from_headers(tmp_path, icosphere):
    for suffix in (".ply", ".stl", ".obj"):
        p = write_mesh(icosphere, tmp_path / f"m{suffix}")
        assert header_face_count(p) == len(icosphere.faces), suffix
        with pytest.raises(InputError, match="--max-faces"):
            check_mesh_file(p, max_faces=10)
        check_mesh_file(p, max_faces=0)


def test_output_set_moves_all_or_nothing(tmp_path):
    with OutputSet(tmp_path) as staged:
        (staged.dir / "mesh.ply").write_text("new")
        (staged.dir / "report.json").write_text("{}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mesh.ply", "report.json"]
    with pytest.raises(RuntimeError):
        with OutputSet(tmp_path) as staged:
            (staged.dir / "mesh.ply").write_text("half")
            raise RuntimeError("failed")
    assert (tmp_path / "mesh.ply").read_text() == "new"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mesh.ply", "report.json"]


def test_frame_layouts_from_the_header_check_serve_the_reader(tmp_path):
    """check_frames' TIFF layouts let read_raw map an uncompressed frame without parsing its header
    again; the pixels equal tifffile's, and a frame truncated since is an error naming the file."""
    import tifffile

    from turntable_scanner.core.images import read_raw, tiff_layout
    img = (np.random.default_rng(0).random((30, 40, 3)) * 65535).astype(np.uint16)
    path = tmp_path / "f.tif"
    tifffile.imwrite(path, img)
    lay = tiff_layout(path)
    assert lay.offset is not None and lay.shape == (30, 40, 3)
    frame = read_raw(path, 40, 30, layout=lay)
    assert np.array_equal(frame.pixels, img) and not frame.pixels.flags.writeable
    tifffile.imwrite(tmp_path / "z.tif", img, compression="zlib")
    assert tiff_layout(tmp_path / "z.tif").offset is None
    assert np.array_equal(read_raw(tmp_path / "z.tif").pixels, img)
    path.write_bytes(path.read_bytes()[:-100])
    with pytest.raises(InputError, match="truncated") as exc:
        read_raw(path, 40, 30, layout=lay)
    assert str(path) in str(exc.value)


def test_saturated_fraction_counts_pixels_full_in_every_channel():
    from turntable_scanner.core.images import RawFrame
    from turntable_scanner.core.validate import saturated_fraction
    px = np.zeros((64, 64, 3), np.uint16)
    px[:32, :, :] = 65535  # the top half white: saturated
    px[32:48, :, 0] = 65535  # a red band: not saturated in every channel
    frame = RawFrame(px, 1 / 65535)
    assert saturated_fraction(frame) == pytest.approx(0.5)
    sample = px[::4, ::4]  # the previous definition, on the same sample
    assert saturated_fraction(frame) == float(np.mean(np.all(sample >= frame.stored_value(0.999), axis=-1)))
    assert saturated_fraction(RawFrame(np.zeros((8, 8, 3), np.uint8), 1 / 255)) == 0.0


def _frame_checks(counts):
    """FrameChecks after frames with these stripe point counts (dark frames where 0)."""
    from types import SimpleNamespace

    from turntable_scanner.core.images import RawFrame
    from turntable_scanner.core.validate import FrameChecks
    checks = FrameChecks(threshold=0.1)
    dark = RawFrame(np.zeros((8, 8, 3), np.float32), 1.0)
    for i, c in enumerate(counts):
        checks.frame(SimpleNamespace(index=i, laser_id=0), f"laser_{i:04d}.tif", dark, c, saturated=0.0)
    scan = SimpleNamespace(frames=list(range(len(counts))),
                           turntable=SimpleNamespace(radius=1.0, height=1.0))
    return checks.summary(scan)


def test_frames_where_the_stripe_fades_out_are_expected_not_flagged():
    """The laser sheet leaves the object over a few turntable steps: the stripe shrinks, then is
    gone (here also across the wrap-around from the last frame to the first)."""
    s = _frame_checks([0, 0, 5, 40, 100, 100, 120, 100, 60, 12, 3, 0, 0, 0, 4, 30, 100, 90, 20, 2])
    assert s["flags"] == [] and s["frames"] == []
    assert s["frames_without_stripe_expected"]["frames"] == [0, 1, 11, 12, 13]
    assert "misses the object" in s["frames_without_stripe_expected"]["why"]


def test_a_stripe_that_vanishes_in_one_step_is_flagged_with_its_neighbours():
    s = _frame_checks([100, 110, 0, 105, 100, 2, 0, 0, 80, 100, 0, 0, 0, 120])
    assert [p["frame"] for p in s["frames"]] == [2, 10, 11, 12]  # full stripes on both sides
    assert s["flags"] == ["4 of 14 frames without a laser stripe where one was expected: 2, 10, 11, 12"]
    assert "110 and 105 stripe points" in s["frames"][0]["expected"]
    assert s["frames_without_stripe_expected"]["frames"] == [6, 7]  # faded (2 points) on one side


def test_frames_with_the_same_leading_bytes_share_one_parsed_layout(tmp_path):
    """check_frames parses one TIFF header per writer and size (images.same_tiff_layout); a frame
    whose header or size differs is parsed on its own, so a truncated or resized one is still caught."""
    from turntable_scanner.core.images import remember_tiff_layout, same_tiff_layout, tiff_layout, write_frame
    rng = np.random.default_rng(0)
    paths = []
    for k, shape in enumerate([(20, 30, 3), (20, 30, 3), (21, 30, 3)]):
        paths.append(tmp_path / f"f{k}.tif")
        write_frame(paths[-1], rng.random(shape), "none")
    known = {}
    first = tiff_layout(paths[0])
    assert first.head == first.offset > 0
    remember_tiff_layout(paths[0], paths[0].stat().st_size, first, known)
    assert same_tiff_layout(paths[1], paths[1].stat().st_size, known) == tiff_layout(paths[1])  # other pixels, same layout
    assert same_tiff_layout(paths[2], paths[2].stat().st_size, known) is None  # another size: parsed on its own
    data = paths[1].read_bytes()
    paths[1].write_bytes(data[:8] + bytes([data[8] ^ 1]) + data[9:])  # same size, a header byte changed
    assert same_tiff_layout(paths[1], paths[1].stat().st_size, known) is None
    write_frame(paths[0], rng.random((20, 30, 3)), "deflate")  # compressed: its data offset is not fixed
    assert tiff_layout(paths[0]).head == 0
