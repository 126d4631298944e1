"""Scans spread over processes (`scan --jobs N`) and over a Dask cluster (`scan --scheduler`): the
same frames, clouds, meshes and report numbers as one process, a killed worker included, and TLS."""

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
        for i in range(n_workers):
            self.workers.append(self._start(f"worker{i}", ["worker", self.address, "--nthreads", "1", "--no-nanny",
                                                           "--host", "127.0.0.1", "--no-dashboard", "--name", f"w{i}",
                                                           "--death-timeout", "60", *self.tls]))
        self._wait_for_workers(n_workers)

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
    return [sys.executable, "-m", "turntable_scanner.addon.cli", "scan", str(folder), "--out", str(out), *TINY,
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
    rc = cli.run(["scan", str(folder), "--out", str(local), *TINY])
    return folder, local, rc


@pytest.fixture
def cluster(tmp_path):
    c = Cluster(tmp_path)
    yield c
    c.stop()


def test_dask_batch_equals_the_local_batch_even_when_a_worker_is_killed(collection, cluster, tmp_path):
    folder, local, local_rc = collection
    out = tmp_path / "dask"
    client = subprocess.Popen(_client_command(folder, out, cluster.address), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        t0 = time.time()  # kill a worker once the first chunk's frames are on disk, in the middle of the batch
        while time.time() - t0 < 150 and len(list(out.glob("*/scan_00/frames/*.tif"))) < 4:
            time.sleep(0.2)
        cluster.kill(cluster.workers[0])
        stdout, stderr = client.communicate(timeout=240)
    finally:
        if client.poll() is None:
            os.killpg(client.pid, signal.SIGKILL)
    assert client.returncode == local_rc, stderr + cluster.logs()
    assert "3 object(s) on Dask scheduler tcp://127.0.0.1" in stderr
    assert "objects 3/3 done, frames 72/72 rendered" in stderr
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
