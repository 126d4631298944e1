"""Scans spread over processes (`scan --jobs N`) and over a Dask cluster (`scan --scheduler`): the
same frames, clouds, meshes and report numbers as one process, a killed worker included, and TLS;
each pose's cloud its own task, reused by the merge; `reconstruct` and `import-scan` of several
scans spread the same way; the capture counts of a spread Blender scan."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import bpy  # noqa: F401  - before open3d: in the other order bpy's libopenvdb fails to load (tbb symbols)
import pytest

from turntable_scanner.addon import cli

MESHES = Path(__file__).parents[1] / "data" / "meshes"
# three of the shared meshes (the smallest); tiny captures with the analytic renderer
OBJECTS = ("bust_demosthenes_lowres.ply", "figurine_owl_ggg.ply", "vase_blackVase_ggg.ply")
TINY = ["--preset", "quick", "--frames", "24", "--resolution", "10", "--engine", "raycast"]
BATCH = [*TINY, "--frames", "16", "--poses", "2"]  # the collection's: each object's poses are tasks of their own
NOT_COMPARED = ("created", "timings_s", "truth")  # wall-clock time, measured durations, this run's absolute path
COMPARED = ("truth.ply", "cloud.ply", "cloud.pcd", "mesh.ply", "mesh.obj", "mesh.stl")


def _report(d: Path, same_input_path: bool = True) -> dict:
    r = json.loads((d / "report.json").read_text())
    if not same_input_path:
        r["input"].pop("file")
    return {k: v for k, v in r.items() if k not in NOT_COMPARED}


def _frames(d: Path) -> dict:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.glob("scan_*/frames/*"))}


def _assert_same_object(a: Path, b: Path, same_input_path: bool = True):
    for name in COMPARED:
        assert (a / name).read_bytes() == (b / name).read_bytes(), (b, name)
    for s in sorted(p.relative_to(a) for p in a.glob("scan_*/scan.json")):
        assert (a / s).read_bytes() == (b / s).read_bytes(), (b, s)
    fa, fb = _frames(a), _frames(b)
    assert sorted(fa) == sorted(fb) and all(fa[k] == fb[k] for k in fa), b
    assert not list(b.glob("scan_*/frames/.*")), "temporary files left"
    assert _report(a, same_input_path) == _report(b, same_input_path)


def _assert_same_batch(a: Path, b: Path):
    ra, rb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    strip = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in rows]  # noqa: E731
    assert strip(ra["rows"]) == strip(rb["rows"])
    assert {k: v for k, v in ra.items() if k != "rows"} == {k: v for k, v in rb.items() if k != "rows"}
    for row in ra["rows"]:
        _assert_same_object(a / row["object"], b / row["object"])


def test_jobs_2_gives_the_frames_and_mesh_of_jobs_1(tmp_path, capsys):
    """One object in two poses, its frames rendered in chunks by two processes."""
    mesh = str(MESHES / OBJECTS[0])
    args = [mesh, *TINY, "--frames", "16", "--up", "+Y", "--poses", "2"]
    rc1 = cli.run(["scan", *args, "--out", str(tmp_path / "one")])
    rc2 = cli.run(["scan", *args, "--out", str(tmp_path / "two"), "--jobs", "2"])  # 2 chunks a pose
    err = capsys.readouterr().err
    assert rc1 == rc2 and rc1 in (cli.EXIT_OK, cli.EXIT_FLAGGED), err
    assert "2 local processes" in err and "frames 32/32 rendered" in err and "ETA" in err
    _assert_same_object(tmp_path / "one", tmp_path / "two")
    two = tmp_path / "two"
    assert sorted(p.relative_to(two).as_posix() for p in two.glob("scan_*/pose_cloud.npz")) == \
        ["scan_00/pose_cloud.npz", "scan_01/pose_cloud.npz"]  # the per-pose tasks'
    assert not list((tmp_path / "one").glob("scan_*/pose_cloud.npz"))  # one process keeps its clouds in memory


def test_the_merge_reuses_each_poses_cloud_while_its_inputs_are_unchanged(tmp_path, capsys, monkeypatch):
    """Each pose's task (`reconstruct OUT --pose K`) writes the cloud the merge would make itself:
    reconstructing from those files alone (reading frames forbidden) gives the one-process files;
    a frame written again since (another modification time) makes that pose's cloud stale."""
    from turntable_scanner.core import multipose
    mesh = str(MESHES / OBJECTS[0])
    args = [mesh, *TINY, "--frames", "16", "--up", "+Y", "--poses", "2"]
    assert cli.run(["scan", *args, "--out", str(tmp_path / "one")]) in (cli.EXIT_OK, cli.EXIT_FLAGGED)
    out = tmp_path / "poses"
    assert cli.run(["scan", *args, "--out", str(out), "--no-reconstruct"]) == cli.EXIT_OK
    for k in (0, 1):
        assert cli.run(["reconstruct", str(out), "--pose", str(k), "--preset", "quick"]) == cli.EXIT_OK
    capsys.readouterr()

    def no_frames(*a, **k):
        raise AssertionError("read the frames of a pose whose cloud is on disk")
    monkeypatch.setattr(multipose, "_read_pose", no_frames)
    rc = cli.run(["scan", *args, "--out", str(out), "--resume"])
    assert rc in (cli.EXIT_OK, cli.EXIT_FLAGGED), capsys.readouterr().err
    assert "scan_01: cleaned cloud reused from scan_01/pose_cloud.npz" in capsys.readouterr().err
    _assert_same_object(tmp_path / "one", out)
    frame = sorted((out / "scan_01" / "frames").iterdir())[3]
    os.utime(frame, ns=(frame.stat().st_atime_ns, frame.stat().st_mtime_ns + 10**9))
    assert cli.run(["reconstruct", str(out), "--preset", "quick"]) == cli.EXIT_INTERNAL
    assert "read the frames of a pose" in capsys.readouterr().err
    assert cli.run(["reconstruct", str(out), "--pose", "2"]) == cli.EXIT_INPUT


@pytest.mark.render
def test_blender_chunks_are_the_frames_of_one_process(tmp_path, capsys):
    """Cycles: frames rendered by two processes are the bytes one process writes (Blender's TIFF
    time stamp is fixed)."""
    args = ["suzanne", "--preset", "quick", "--frames", "4", "--resolution", "10", "--engine", "cycles",
            "--no-reconstruct"]
    assert cli.run(["scan", *args, "--out", str(tmp_path / "one")]) == cli.EXIT_OK
    assert cli.run(["scan", *args, "--out", str(tmp_path / "two"), "--jobs", "2"]) == cli.EXIT_OK
    assert "frames 4/4 rendered" in capsys.readouterr().err
    one, two = _frames(tmp_path / "one"), _frames(tmp_path / "two")
    assert len(one) == 4 and one == two
    for name in ("truth.ply", "scan_00/scan.json"):
        assert (tmp_path / "one" / name).read_bytes() == (tmp_path / "two" / name).read_bytes()


def test_a_chunk_renders_its_frames_only(tmp_path, capsys):
    mesh = str(MESHES / OBJECTS[0])
    out = tmp_path / "chunks"
    assert cli.run(["scan", mesh, *TINY, "--out", str(out), "--frame-range", "0:0"]) == cli.EXIT_OK
    assert (out / "truth.ply").exists() and (out / "scan_00/scan.json").exists()
    assert not list(out.glob("scan_00/frames/*"))
    assert cli.run(["scan", mesh, *TINY, "--out", str(out), "--pose", "0", "--frame-range", "3:5",
                    "--resume"]) == cli.EXIT_OK
    assert sorted(p.name for p in out.glob("scan_00/frames/*")) == ["laser_0003.tif", "laser_0004.tif"]
    assert not (out / "report.json").exists()
    capsys.readouterr()
    assert cli.run(["scan", mesh, *TINY, "--out", str(out), "--frame-range", "5:30", "--resume"]) == cli.EXIT_INPUT
    assert "0 <= A <= B <= 24" in capsys.readouterr().err
    assert cli.run(["scan", mesh, *TINY, "--out", str(out), "--pose", "1", "--resume"]) == cli.EXIT_INPUT
    assert "1 pose(s)" in capsys.readouterr().err
    assert cli.run(["scan", mesh, *TINY, "--out", str(out), "--frame-range", "2-4"]) == cli.EXIT_INPUT
    assert cli.run(["scan", mesh, mesh, *TINY, "--out", str(out), "--frame-range", "0:2"]) == cli.EXIT_INPUT
    assert cli.run(["scan", mesh, *TINY, "--out", str(out), "--frame-range", "0:2", "--jobs", "2"]) == cli.EXIT_INPUT
    capsys.readouterr()
    for bad in (["--jobs", "0"], ["--scheduler", "local:0"], ["--scheduler", "HOST:8786"],
                ["--scheduler", "tls://127.0.0.1:1"]):
        assert cli.run(["scan", mesh, *TINY, "--out", str(tmp_path / "bad"), *bad]) == cli.EXIT_INPUT, bad
        assert "--jobs" in capsys.readouterr().err or bad[0] == "--scheduler"


# ---------------------------------------------------------------- a real Dask cluster on 127.0.0.1

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask(*args) -> list[str]:
    """The `dask` command of this environment (`dask scheduler`, `dask worker`)."""
    exe = Path(sys.executable).with_name("dask")
    return [str(exe), *args] if exe.exists() else [sys.executable, "-m", f"distributed.cli.dask_{args[0]}", *args[1:]]


class Cluster:
    """`dask scheduler` and `dask worker --nthreads 1` processes on 127.0.0.1, each in its own
    process group (stopped by the test, or killed at the end)."""

    def __init__(self, tmp: Path, n_workers: int = 2, tls: dict | None = None):
        self.tmp, self.procs, self.workers = tmp, [], []
        self.proto = "tls" if tls else "tcp"
        self.tls = []
        if tls:
            self.tls = ["--tls-ca-file", tls["ca"], "--tls-cert", tls["cert"], "--tls-key", tls["key"]]
        port = _free_port()
        self.address = f"{self.proto}://127.0.0.1:{port}"
        self._start("scheduler", ["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
                                  "--protocol", self.proto, *self.tls])
        for _ in range(n_workers):
            self.add_worker()
        self._wait_for_workers(n_workers)

    def add_worker(self) -> subprocess.Popen:
        """One more `dask worker --nthreads 1` (a machine joining, or replacing a lost one)."""
        i = len(self.workers)
        self.workers.append(self._start(f"worker{i}", ["worker", self.address, "--nthreads", "1", "--no-nanny",
                                                       "--host", "127.0.0.1", "--no-dashboard", "--name", f"w{i}",
                                                       "--death-timeout", "60", *self.tls]))
        return self.workers[-1]

    def _start(self, name, args):
        log = open(self.tmp / f"{name}.log", "w")
        p = subprocess.Popen(_dask(*args), stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                             cwd=self.tmp)
        self.procs.append(p)
        return p

    def _wait_for_workers(self, n, timeout=90):
        from distributed import Client
        from turntable_scanner.core.distribute import dask_security
        sec = dask_security(self.address, *self.tls[1::2]) if self.tls else None
        t0 = time.time()
        while time.time() - t0 < timeout:
            try:
                with Client(self.address, timeout=10, security=sec) as c:
                    c.wait_for_workers(n, timeout=timeout)
                    return
            except (OSError, TimeoutError):
                time.sleep(1)
        raise TimeoutError(f"{n} workers did not join {self.address}: {self.logs()}")

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted(self.tmp.glob("*.log")))

    def kill(self, proc):
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)

    def stop(self):
        for p in reversed(self.procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)


def _client_command(folder: Path, out: Path, scheduler: str, extra=()) -> list[str]:
    return [sys.executable, "-m", "turntable_scanner.addon.cli", "scan", str(folder), "--out", str(out), *BATCH,
            "--scheduler", scheduler, *extra]  # one chunk a pose (the default, 50 steps): fewer processes


@pytest.fixture(scope="module")
def collection(tmp_path_factory):
    """Three shared meshes in a folder, and their batch scanned locally, one process, no Dask."""
    d = tmp_path_factory.mktemp("collection")
    folder = d / "meshes"
    folder.mkdir()
    for name in OBJECTS:
        shutil.copy(MESHES / name, folder / name)
    local = d / "local"
    rc = cli.run(["scan", str(folder), "--out", str(local), *BATCH])
    return folder, local, rc


@pytest.fixture
def cluster(tmp_path):
    c = Cluster(tmp_path, n_workers=2)
    yield c
    c.stop()


def _busy(worker: subprocess.Popen, *argv_parts: str) -> bool:
    """Whether the worker runs a task whose command line holds every one of argv_parts now."""
    import psutil
    try:
        lines = [" ".join(c.cmdline()) for c in psutil.Process(worker.pid).children(recursive=True)]
    except psutil.Error:
        return False
    return any(all(p in line for p in argv_parts) for line in lines)


def test_dask_batch_equals_the_local_batch_even_when_a_worker_is_killed(collection, cluster, tmp_path):
    """Two workers; one is killed while it renders a chunk and a fresh worker takes its place (a
    machine replaced), then one is killed while it reconstructs a pose; the other finishes the
    batch: the same files."""
    folder, local, local_rc = collection
    out = tmp_path / "dask"
    client = subprocess.Popen(_client_command(folder, out, cluster.address), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        killed = []
        for what in ((" scan ", "--frame-range"), (" reconstruct ", "--pose")):  # a chunk; a pose's cloud
            t0 = time.time()
            while time.time() - t0 < 150 and client.poll() is None:
                busy = [w for w in cluster.workers if w not in killed and _busy(w, *what)]
                if busy:
                    cluster.kill(busy[0])
                    killed.append(busy[0])
                    if len(killed) == 1:
                        cluster.add_worker()
                    break
                time.sleep(0.1)
        stdout, stderr = client.communicate(timeout=300)
    finally:
        if client.poll() is None:
            os.killpg(client.pid, signal.SIGKILL)
    assert len(killed) == 2, "no worker was caught rendering a chunk and another reconstructing a pose"
    assert client.returncode == local_rc, stderr + cluster.logs()
    assert "3 object(s) on Dask scheduler tcp://127.0.0.1" in stderr
    assert "objects 3/3 done, frames 96/96 rendered" in stderr
    _assert_same_batch(local, out)
    assert "| vase_blackVase_ggg |" in stdout


def _certificates(d: Path) -> dict:
    """A throw-away CA and one certificate it signed (for 127.0.0.1), made with the openssl binary."""
    d.mkdir()

    def ssl(*args):
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True)
    ssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem", "-days", "1",
        "-subj", "/CN=throw-away test CA")
    ssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", "node.key", "-out", "node.csr", "-subj", "/CN=127.0.0.1")
    (d / "ext.cnf").write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    ssl("x509", "-req", "-in", "node.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-out", "node.pem",
        "-days", "1", "-extfile", "ext.cnf")
    return {"ca": str(d / "ca.pem"), "cert": str(d / "node.pem"), "key": str(d / "node.key")}


def test_dask_batch_over_tls(collection, tmp_path, capsys):
    """A TLS cluster (throw-away CA and certificate): a client with the certificate scans a batch
    (one object of the collection, to keep the test short) to the local batch's files; a client
    without one is refused before anything is submitted, one with another CA's cannot connect."""
    folder, local, _ = collection
    certs = _certificates(tmp_path / "certs")
    cluster = Cluster(tmp_path, n_workers=2, tls=certs)
    try:
        one = tmp_path / "one"
        one.mkdir()
        shutil.copy(folder / OBJECTS[1], one)
        assert cli.run(["scan", str(one), "--out", str(tmp_path / "refused"), *TINY,
                        "--scheduler", cluster.address]) == cli.EXIT_INPUT
        assert "--tls-ca-file" in capsys.readouterr().err
        other = _certificates(tmp_path / "other")
        from distributed import Client
        from turntable_scanner.core.distribute import dask_security
        with pytest.raises((OSError, TimeoutError)):
            Client(cluster.address, security=dask_security(cluster.address, other["ca"], other["cert"], other["key"]),
                   timeout=5)
        out = tmp_path / "tls"
        tls = ["--tls-ca-file", certs["ca"], "--tls-cert", certs["cert"], "--tls-key", certs["key"]]
        done = subprocess.run(_client_command(one, out, cluster.address, tls), capture_output=True, text=True,
                              timeout=240)
        local_row = next(r for r in json.loads((local / "summary.json").read_text())["rows"]
                         if r["object"] == Path(OBJECTS[1]).stem)
        assert done.returncode == (cli.EXIT_OK if local_row["status"] == "ok" else cli.EXIT_FLAGGED), \
            done.stderr + cluster.logs()
        assert "1 object(s) on Dask scheduler tls://127.0.0.1" in done.stderr
        row = json.loads((out / "summary.json").read_text())["rows"][0]
        assert {k: v for k, v in row.items() if k not in ("seconds", "input")} == \
            {k: v for k, v in local_row.items() if k not in ("seconds", "input")}
        _assert_same_object(local / row["object"], out / row["object"], same_input_path=False)
    finally:
        cluster.stop()


def _exported_captures(local: Path, d: Path) -> list[Path]:
    """The collection's first poses as FabScanPi captures, one an object (export-scan)."""
    caps = []
    for name in OBJECTS[1:]:
        cap = d / Path(name).stem
        assert cli.run(["export-scan", str(local / cap.name / "scan_00"), "--to", "fabscan", "--out", str(cap)]) == 0
        caps.append(cap)
    return caps


def test_reconstruct_and_import_scan_of_several_scans_over_dask_equal_their_local_batches(collection, tmp_path,
                                                                                          capsys):
    """`reconstruct FOLDER` (the collection's scans, two poses each: a task a pose, then the merge)
    and `import-scan CAPTURE... --batch` over `--scheduler local:2` give the summary, exit code
    and files of the same commands without Dask."""
    _, local, _ = collection
    local = shutil.copytree(local, tmp_path / "scans")  # the poses' tasks write their clouds beside the frames
    runs = {}
    for how, extra in (("local", []), ("dask", ["--scheduler", "local:2"])):
        rc = cli.run(["reconstruct", str(local), "--out", str(tmp_path / f"rec_{how}"), "--preset", "quick", *extra])
        runs[how] = rc, capsys.readouterr()
    assert runs["local"][0] == runs["dask"][0] and runs["local"][0] in (cli.EXIT_OK, cli.EXIT_FLAGGED), runs
    assert "3 object(s) on Dask scheduler tcp://127.0.0.1" in runs["dask"][1].err
    assert "objects 3/3 done" in runs["dask"][1].err
    assert len(list((tmp_path / "rec_dask").glob("*/mesh.ply"))) == 3
    assert len(list(local.glob("*/scan_*/pose_cloud.npz"))) == 6  # the poses' tasks wrote them beside the frames
    _assert_same_results(tmp_path / "rec_local", tmp_path / "rec_dask")

    caps = _exported_captures(local, tmp_path / "captures")
    for how, extra in (("local", []), ("dask", ["--scheduler", "local:2"])):
        rc = cli.run(["import-scan", *map(str, caps), "--batch", "--from", "fabscan", "--out",
                      str(tmp_path / f"imp_{how}"), "--preset", "quick", *extra])
        runs[how] = rc, capsys.readouterr()
    assert runs["local"][0] == runs["dask"][0] and runs["local"][0] in (cli.EXIT_OK, cli.EXIT_FLAGGED), runs
    assert "2 object(s) on Dask scheduler" in runs["dask"][1].err
    assert len(list((tmp_path / "imp_dask").glob("*/mesh.ply"))) == 2
    _assert_same_results(tmp_path / "imp_local", tmp_path / "imp_dask")


def _assert_same_results(a: Path, b: Path):
    """Two batches of reconstructions: the same summary rows and files (but the report's input
    paths, which name each run's own result folder)."""
    ra, rb = (json.loads((d / "summary.json").read_text()) for d in (a, b))
    strip = lambda rows: [{k: v for k, v in r.items() if k not in ("seconds", "input")} for r in rows]  # noqa: E731
    assert strip(ra["rows"]) == strip(rb["rows"]) and len(ra["rows"]) >= 2
    for row in ra["rows"]:
        for name in ("cloud.ply", "cloud.pcd", "mesh.ply", "mesh.obj", "mesh.stl"):
            assert (a / row["object"] / name).read_bytes() == (b / row["object"] / name).read_bytes(), (row, name)
        reports = [_report(d / row["object"]) for d in (a, b)]
        for r in reports:
            for s in r["scans"]:
                s["dir"] = Path(s["dir"]).name
        assert reports[0] == reports[1]


@pytest.mark.render
def test_capture_counts_after_jobs_are_the_frames_the_chunks_rendered(tmp_path, capsys):
    """Cycles, --jobs 2: report.json's capture section counts the frames as rendered (by the chunk
    tasks), as a one-process scan does, not as the merge found them on disk."""
    args = ["suzanne", "--preset", "quick", "--frames", "8", "--resolution", "10", "--engine", "cycles"]
    rc1 = cli.run(["scan", *args, "--out", str(tmp_path / "one")])
    rc2 = cli.run(["scan", *args, "--out", str(tmp_path / "two"), "--jobs", "2"])
    assert rc1 == rc2 and rc1 in (cli.EXIT_OK, cli.EXIT_FLAGGED), capsys.readouterr().err
    caps = [json.loads((tmp_path / d / "report.json").read_text())["capture"] for d in ("one", "two")]
    for cap in caps:
        assert (cap["frames_rendered"], cap["frames_reused"]) == (8, 0), cap
    assert caps[1]["seconds_per_frame"] is not None
    assert sorted(p.name for p in (tmp_path / "two/scan_00/chunks").iterdir()) == ["steps_0000-0004.json",
                                                                                 "steps_0004-0008.json"]
