"""Robustness: every bad input gives exit 2 or 3 with a message naming the culprit; no
partial output; a killed scan resumes to the same result; the same scan twice is byte-identical;
a batch keeps going past a failing object.

Inputs are tiny (a 0.2-unit sphere, 12 frames at 192x108, the analytic renderer): one scan is made
per module and corrupted copies of it are reconstructed.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from turntable_scanner.addon import cli

TINY = ["--preset", "quick", "--frames", "12", "--resolution", "10", "--engine", "raycast"]


def _sphere(resolution=12):
    import open3d as o3d
    from turntable_scanner.core.mesh_io import TriMesh
    return TriMesh.from_open3d(o3d.geometry.TriangleMesh.create_sphere(radius=0.1, resolution=resolution))


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    from turntable_scanner.core.mesh_io import TriMesh, write_mesh
    d = tmp_path_factory.mktemp("meshes")
    s = _sphere()
    fin = TriMesh(np.vstack([s.vertices, [[0.3, 0.0, 0.0]]]),
                  np.vstack([s.faces, [[s.faces[0][0], s.faces[0][1], len(s.vertices)]]]))
    plane = TriMesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]) * 0.1, np.array([[0, 1, 2]]))
    out = {"sphere": write_mesh(s, d / "sphere.ply"),
           "nonmanifold": write_mesh(fin, d / "fin.ply"),
           "far": write_mesh(TriMesh(s.vertices + [1e6, -2e6, 5e5], s.faces), d / "far.ply"),
           "mm": write_mesh(TriMesh(s.vertices * 1000, s.faces), d / "sphere_mm.ply"),
           "big": write_mesh(TriMesh(s.vertices * 25, s.faces), d / "sphere_5m.ply"),
           "flat": write_mesh(plane, d / "flat.ply"),
           "empty": d / "empty.ply"}
    out["empty"].write_text("ply\nformat ascii 1.0\nelement vertex 0\nelement face 0\n"
                            "property list uchar int vertex_indices\nend_header\n")
    return out


@pytest.fixture(scope="module")
def base(tmp_path_factory, meshes):
    """A tiny scan result (truth.ply + scan_00/) made by the command line, frames only."""
    out = tmp_path_factory.mktemp("base") / "r"
    assert cli.run(["scan", str(meshes["sphere"]), "--out", str(out), *TINY, "--no-reconstruct"]) == 0
    return out


def _copy(base, tmp_path) -> Path:
    d = tmp_path / "r"
    shutil.copytree(base, d)
    return d


def _edit_json(d, fn):
    p = d / "scan_00" / "scan.json"
    data = json.loads(p.read_text())
    fn(data)
    p.write_text(json.dumps(data))


def _write_tif(path, img):
    import tifffile
    tifffile.imwrite(path, img)


def _frame(d, i):
    return d / "scan_00" / "frames" / f"laser_{i:04d}.tif"


def _blank(value):
    def corrupt(d):
        for i in (2, 5):
            _write_tif(_frame(d, i), np.full((108, 192, 3), value, np.uint16))
    return corrupt


def _truncate(d):
    f = _frame(d, 3)
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])


def _swap_angles(data):
    f = data["frames"]
    f[2]["angle_deg"], f[3]["angle_deg"] = f[3]["angle_deg"], f[2]["angle_deg"]


def _all_black(d):
    for f in (d / "scan_00" / "frames").glob("laser_*.tif"):
        _write_tif(f, np.zeros((108, 192, 3), np.uint16))


def _shrink_turntable(keep_truth):
    def corrupt(d):
        def fn(data):
            data["turntable"]["radius"] *= 0.4
            if not keep_truth:
                data.pop("truth")
        _edit_json(d, fn)
        if not keep_truth:
            (d / "truth.ply").unlink()
    return corrupt


def _laser_through_camera(data):
    data["lasers"][0]["point"] = np.array(data["camera"]["cam_to_table"])[:3, 3].tolist()


def _nan_matrix(data):
    data["camera"]["cam_to_table"][0][1] = float("nan")


def _singular(data):
    m = np.array(data["camera"]["cam_to_table"])
    m[:3, :3] = 0
    data["camera"]["cam_to_table"] = m.tolist()


# (corruption of a copy of the base scan, expected exit code, strings the message must contain)
SCAN_CASES = {
    "frame-missing": (lambda d: _frame(d, 3).unlink(), 2, ["laser_0003.tif", "frame 3", "missing"]),
    "frame-corrupt": (lambda d: _frame(d, 3).write_bytes(b"not a tiff at all" * 10), 2,
                      ["laser_0003.tif", "frame 3", "corrupt"]),
    "frame-truncated": (_truncate, 2, ["laser_0003.tif", "frame 3", "truncated"]),
    "frame-wrong-size": (lambda d: _write_tif(_frame(d, 3), np.zeros((40, 50, 3), np.uint16)), 2,
                         ["laser_0003.tif", "frame 3", "50x40", "expected 192x108"]),
    "frames-out-of-order": (lambda d: _edit_json(d, _swap_angles), 2, ["scan.json", "frames[2].angle_deg", "out of order"]),
    "frame-missing-from-sequence": (lambda d: _edit_json(d, lambda x: x["frames"].pop(4)), 2,
                                    ["scan.json", "'frames'", "frame index 4 is missing"]),
    "scan-json-missing": (lambda d: (d / "scan_00" / "scan.json").unlink(), 2, [str(Path("r")), "no scan"]),
    "scan-json-malformed": (lambda d: (d / "scan_00" / "scan.json").write_text("{ not json"), 2,
                            ["scan.json", "not valid JSON", "line 1"]),
    "scan-json-unknown-version": (lambda d: _edit_json(d, lambda x: x.update(version=7)), 2,
                                  ["scan.json", "'version'", "unknown version 7"]),
    "scan-json-missing-field": (lambda d: _edit_json(d, lambda x: x["camera"].pop("fx")), 2,
                                ["scan.json", "'camera.fx'", "missing"]),
    "scan-json-nan": (lambda d: _edit_json(d, _nan_matrix), 2, ["scan.json", "'camera.cam_to_table'", "NaN"]),
    "scan-json-singular": (lambda d: _edit_json(d, _singular), 2, ["scan.json", "'camera.cam_to_table'", "singular"]),
    "laser-parallel-to-rays": (lambda d: _edit_json(d, _laser_through_camera), 2, ["scan.json", "lasers[0]", "parallel"]),
    "no-laser-anywhere": (_all_black, 2, ["scan_00", "no laser stripe found in any of 12 frames"]),
    "no-laser-in-some-frames": (_blank(0), 3, ["laser_0002.tif (frame 2): no_laser", "laser_0005.tif (frame 5)",
                                               "2 of 12 frames without a laser stripe where one was expected: 2, 5"]),
    "saturated-frames": (_blank(65535), 3, ["laser_0002.tif (frame 2): saturated", "100 % of pixels at full scale",
                                            "2 of 12 frames saturated"]),
    "object-larger-than-turntable": (_shrink_turntable(True), 2, ["scan.json", "'turntable.radius'",
                                                                  "larger than the turntable"]),
    "object-larger-than-turntable-no-truth": (_shrink_turntable(False), 3, ["outside the turntable",
                                                                            "turntable.radius", "larger than the turntable"]),
}


@pytest.mark.parametrize("case", list(SCAN_CASES))
def test_bad_scan_input(case, base, tmp_path, capsys):
    corrupt, code, expected = SCAN_CASES[case]
    d = _copy(base, tmp_path)
    corrupt(d)
    rc = cli.run(["reconstruct", str(d), "--preset", "quick"])
    err = capsys.readouterr().err
    assert rc == code, err
    for text in expected:
        assert text in err, f"{text!r} not in: {err}"
    if code == 2:  # refused before any output was written
        assert not (d / "report.json").exists() and not (d / "mesh.ply").exists()


# (mesh, extra arguments, expected exit code, strings in stderr)
MESH_CASES = {
    "mesh-empty": ("empty", [], 2, ["empty.ply", "no triangles", "expected a surface mesh"]),
    "mesh-flat": ("flat", [], 2, ["flat.ply", "flat", "expected a solid object"]),
    "mesh-huge": ("sphere", ["--max-faces", "100"], 2, ["sphere.ply", "declares 528 faces", "limit of 100",
                                                        "--max-faces"]),
    "mesh-non-manifold-warns": ("nonmanifold", [], 0, ["fin.ply", "1 non-manifold edges"]),
    "mesh-far-from-origin-recentred": ("far", [], 0, ["far.ply", "from the origin", "re-centred"]),
    "mesh-in-millimetres-detected": ("mm", [], 0, ["sphere_mm.ply", "read as millimetres (0.2 m)", "--units"]),
    "mesh-wrong-units-given": ("mm", ["--units", "m"], 2, ["sphere_mm.ply", "200 m", "larger than the turntable",
                                                           "0.2 m"]),
    "mesh-larger-than-turntable": ("big", ["--units", "m"], 2, ["sphere_5m.ply", "5 m", "larger than the turntable",
                                                                "up to 3 m"]),
}


@pytest.mark.parametrize("case", list(MESH_CASES))
def test_bad_mesh_input(case, meshes, tmp_path, capsys):
    key, extra, code, expected = MESH_CASES[case]
    out = tmp_path / "o"
    rc = cli.run(["scan", str(meshes[key]), "--out", str(out), *TINY, "--no-reconstruct", *extra])
    err = capsys.readouterr().err
    assert rc == code, err
    for text in expected:
        assert text in err, f"{text!r} not in: {err}"
    if code == 2:
        assert not (out / "scan_00").exists()


def test_far_mesh_is_placed_like_the_centred_one(meshes, base, tmp_path):
    from turntable_scanner.core.mesh_io import read_mesh
    out = tmp_path / "far"
    assert cli.run(["scan", str(meshes["far"]), "--out", str(out), *TINY, "--no-reconstruct"]) == 0
    assert np.abs(read_mesh(out / "truth.ply").vertices - read_mesh(base / "truth.ply").vertices).max() < 1e-9
    mm = tmp_path / "mm"
    assert cli.run(["scan", str(meshes["mm"]), "--out", str(mm), *TINY, "--no-reconstruct"]) == 0
    assert json.loads((mm / "scan_00" / "scan.json").read_text())["units"] == "mm"


def _readonly(path: Path):
    path.mkdir()
    path.chmod(0o555)
    if os.geteuid() == 0:  # root writes through permission bits: make it immutable instead
        subprocess.run(["chattr", "+i", str(path)], check=False, capture_output=True)
    try:
        (path / ".probe").write_bytes(b"")
    except OSError:
        return
    (path / ".probe").unlink()
    _undo_readonly(path)
    pytest.skip("cannot make a read-only directory on this machine")


def _undo_readonly(path: Path):
    if os.geteuid() == 0:
        subprocess.run(["chattr", "-i", str(path)], check=False, capture_output=True)
    path.chmod(0o755)


def test_output_read_only(meshes, tmp_path, capsys):
    ro = tmp_path / "ro"
    _readonly(ro)
    try:
        rc = cli.run(["scan", str(meshes["sphere"]), "--out", str(ro / "out"), *TINY])
        err = capsys.readouterr().err
        assert rc == 2, err
        assert str(ro / "out") in err and "'--out'" in err and "cannot write here" in err
    finally:
        _undo_readonly(ro)


def test_output_inside_the_input_folder(meshes, tmp_path, capsys):
    folder = tmp_path / "collection"
    folder.mkdir()
    shutil.copy(meshes["sphere"], folder / "a.ply")
    shutil.copy(meshes["mm"], folder / "b.ply")
    rc = cli.run(["scan", str(folder), "--out", str(folder / "results"), *TINY])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert str(folder / "results") in err and "inside the input folder" in err
    rc = cli.run(["scan", str(folder / "a.ply"), "--out", str(folder), *TINY])
    assert rc == 2 and "holds the input mesh" in capsys.readouterr().err


def test_output_holds_a_different_scan(meshes, base, tmp_path, capsys):
    d = _copy(base, tmp_path)
    rc = cli.run(["scan", str(meshes["sphere"]), "--out", str(d), *TINY, "--frames", "14", "--resume"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert str(d / "scan_00" / "scan.json") in err and "holds a different scan" in err
    rc = cli.run(["scan", str(meshes["sphere"]), "--out", str(d), *TINY])  # the same scan, without --resume
    assert rc == 2 and "--resume" in capsys.readouterr().err


def test_failed_run_leaves_no_partial_output(base, tmp_path, monkeypatch, capsys):
    """A failure after the mesh was written (evaluation) leaves neither the new mesh nor a report,
    and a previous result in the same folder stays whole."""
    from turntable_scanner.core import result_dir
    d = _copy(base, tmp_path)
    assert cli.run(["reconstruct", str(d), "--preset", "quick"]) in (cli.EXIT_OK, cli.EXIT_FLAGGED)
    before = {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()}
    fresh = _copy(base, tmp_path / "fresh")

    def boom(*a, **k):
        raise RuntimeError("injected failure during evaluation")

    monkeypatch.setattr(result_dir, "evaluate", boom)
    for target in (d, fresh):
        assert cli.run(["reconstruct", str(target), "--preset", "quick", "--mesher", "grid"]) == cli.EXIT_INTERNAL
        assert "injected failure" in capsys.readouterr().err
        assert not [p for p in target.iterdir() if p.name.startswith(".")], list(target.iterdir())
    assert sorted(p.name for p in fresh.iterdir()) == ["scan_00", "truth.ply"]
    assert {p.name: p.read_bytes() for p in d.iterdir() if p.is_file()} == before


RUN = ["--preset", "quick", "--frames", "96", "--resolution", "20", "--engine", "raycast"]
# report.json fields that differ between identical runs, and why: `created` is the wall-clock time,
# `timings_s` are measured durations, `truth` is the absolute path of this run's truth.ply.
NOT_COMPARED = ("created", "timings_s", "truth")
COMPARED_FILES = ("truth.ply", "cloud.ply", "cloud.pcd", "mesh.ply", "mesh.obj", "mesh.stl", "scan_00/scan.json")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted scan (96 frames at 384x216)."""
    d = tmp_path_factory.mktemp("ref")
    from turntable_scanner.core.mesh_io import write_mesh
    mesh = write_mesh(_sphere(16), d / "ball.ply")
    out = d / "out"
    assert cli.run(["scan", str(mesh), "--out", str(out), *RUN]) == 0
    return mesh, out


def _report(out: Path) -> dict:
    r = json.loads((out / "report.json").read_text())
    return {k: v for k, v in r.items() if k not in NOT_COMPARED}


def _assert_same_result(a: Path, b: Path):
    for name in COMPARED_FILES:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    frames = sorted(p.name for p in (a / "scan_00" / "frames").iterdir())
    assert frames == sorted(p.name for p in (b / "scan_00" / "frames").iterdir())
    for f in frames:
        assert (a / "scan_00" / "frames" / f).read_bytes() == (b / "scan_00" / "frames" / f).read_bytes(), f
    assert _report(a) == _report(b)


def test_same_scan_twice_is_byte_identical(reference, tmp_path):
    mesh, ref = reference
    out = tmp_path / "again"
    assert cli.run(["scan", str(mesh), "--out", str(out), *RUN]) == 0
    _assert_same_result(ref, out)


def _command() -> list[str]:
    exe = Path(sys.executable).with_name("turntable-scanner")
    if exe.exists():
        return [str(exe)]
    return [sys.executable, "-c", "from turntable_scanner.addon.cli import main; main()"]


def test_killed_scan_resumes_to_the_same_result(reference, tmp_path):
    """A real process is killed (SIGKILL) while rendering; `--resume` finishes it, and the result is
    byte for byte the uninterrupted one. A frame left truncated and a stale temporary file (what a
    non-atomic writer would leave) are not trusted."""
    mesh, ref = reference
    out = tmp_path / "killed"
    frames = out / "scan_00" / "frames"
    proc = subprocess.Popen([*_command(), "scan", str(mesh), "--out", str(out), *RUN],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=os.environ.copy())
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if frames.is_dir() and len(list(frames.glob("laser_*.tif"))) >= 10:
                break
            time.sleep(0.002)
        assert proc.poll() is None, "the scan finished (or failed) before it could be killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    on_disk = sorted(frames.glob("laser_*.tif"))
    assert 10 <= len(on_disk) < 96, len(on_disk)
    assert not (out / "report.json").exists() and not (out / "mesh.ply").exists()
    last = on_disk[-1]
    last.write_bytes(last.read_bytes()[: last.stat().st_size // 3])
    (frames / ".laser_0095.tmp12345.tif").write_bytes(b"half a frame")
    assert cli.run(["scan", str(mesh), "--out", str(out), *RUN, "--resume"]) == 0
    assert not list(frames.glob(".*"))
    _assert_same_result(ref, out)


def test_batch_keeps_going_and_summarises(meshes, tmp_path, capsys):
    folder = tmp_path / "collection"
    folder.mkdir()
    shutil.copy(meshes["sphere"], folder / "ball.ply")
    shutil.copy(meshes["empty"], folder / "broken.ply")
    (folder / "notes.txt").write_text("not a mesh")
    out = tmp_path / "batch"
    settings = [*TINY, "--frames", "24", "--resolution", "15"]  # enough for the sphere to pass the report's rule
    rc = cli.run(["scan", str(folder), "--out", str(out), *settings])
    captured = capsys.readouterr()
    assert rc == cli.EXIT_FLAGGED, captured.err
    summary = json.loads((out / "summary.json").read_text())
    rows = {r["object"]: r for r in summary["rows"]}
    assert sorted(rows) == ["ball", "broken"] and summary["ok"] == 1 and summary["failed"] == 1
    assert rows["ball"]["status"] == "ok" and rows["ball"]["forward_pct"] > 90
    assert rows["broken"]["status"] == "failed" and "broken.ply" in rows["broken"]["reason"]
    assert "no triangles" in rows["broken"]["reason"]
    assert (out / "ball" / "mesh.ply").exists() and not (out / "broken" / "mesh.ply").exists()
    csv_rows = (out / "summary.csv").read_text().splitlines()
    assert csv_rows[0].startswith("object,input,status,reason") and len(csv_rows) == 3
    assert "| broken | failed |" in (out / "summary.md").read_text()
    assert "| ball | ok |" in captured.out
    # a list of meshes is a batch too; rerunning into the same --out needs --resume
    rc = cli.run(["scan", str(folder / "ball.ply"), str(meshes["sphere"]), "--out", str(out), *settings])
    assert rc == 2 and "--resume" in capsys.readouterr().err
