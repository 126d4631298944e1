"""Scans and reconstructions spread over processes and machines: a scan's frames in chunks, its
poses' clouds and its merge, run by N local processes (`--jobs N`) or by the workers of a Dask
cluster (`--scheduler ADDRESS`), for `scan`, `reconstruct` and `import-scan`.

Every task is the project's own command, run in a fresh process (bpy is one per process and not for
threads), and the result directory is the only thing tasks share (a network folder on a cluster):

- prepare: `scan MESH --out D --frame-range 0:0 --resume` checks the mesh, plans the poses, and
  writes `truth.ply` and every pose's `scan_NN/scan.json`, once;
- chunk: `scan MESH --out D --pose K --frame-range A:B --resume` renders turntable steps A to B-1
  of pose K (frames already on disk are reused, frames are written atomically) and records what
  it rendered in `scan_NN/chunks/`;
- pose (several poses only): `reconstruct D --pose K`, once pose K's chunks are done: that pose's
  cleaned cloud into `scan_NN/pose_cloud.npz` (core.multipose.reconstruct_pose);
- merge: `scan MESH --out D --resume` (or `reconstruct D --out OUT`), once every pose is: the
  one-process reconstruction, which reuses each pose's cloud (registration, merge, mesh, report),
  or with one pose the whole reconstruction, from the same bytes.

`reconstruct` and `import-scan` have no prepare (import-scan's import runs in the client) and no
chunks: their poses' tasks and merges only. The client (this module, in the command's process)
submits the tasks with their dependencies, prints progress (objects and frames done, ETA), and
writes the batch summary as objects finish (core.batch). A task whose process dies (a worker
killed, out of memory) is retried, on another worker under Dask; a failing object fails its row
only, as in the local batch.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import threading
import time
import uuid
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputError

PARENT_ENV = "TURNTABLE_SCANNER_PARENT_PID"  # a task's process exits when the worker that started it dies
RETRIES = 2  # a task whose process died is run again (Dask: on another worker), this many times
CLUSTER_CHUNK_STEPS = 50  # turntable steps per chunk on a cluster (locally: the steps / --jobs)
OUTPUT_TAIL = 20_000  # characters of a task's stdout and stderr sent back to the client
_PACKAGE = __name__.rsplit(".", 2)[0]  # turntable_scanner (or bl_ext.<repo>.turntable_scanner in Blender)


class TaskDied(RuntimeError):
    """A task's process ended without one of the command's exit codes (killed by a signal)."""


def command_prefix() -> list[str]:
    """The project's own command in this environment: this Python, the CLI module."""
    return [sys.executable, "-m", f"{_PACKAGE}.addon.cli"]


def run_task(argv: list[str], *after: dict, prefix: list[str] | None = None) -> dict:
    """Run one task (the command with `argv`) in a fresh process and return its exit code, output
    and timing. `after`: the results of the tasks it depends on; if one of them failed, this one
    is not run and returns that result. Exit codes 0-3 are the command's (success, internal error,
    input error, flagged); any other end (a signal) raises TaskDied, so the task is retried."""
    for dep in after:
        if dep["rc"] != 0:
            return dep
    env = {**os.environ, PARENT_ENV: str(os.getpid())}
    t0 = time.perf_counter()
    proc = subprocess.run([*(prefix or command_prefix()), *argv], capture_output=True, text=True, env=env,
                          stdin=subprocess.DEVNULL)
    if proc.returncode not in (0, 1, 2, 3):
        raise TaskDied(f"`{' '.join(argv[:1] + argv[-6:])}` ended with {proc.returncode}: "
                       f"{proc.stderr.strip().splitlines()[-1:] or ''}")
    return {"rc": proc.returncode, "stdout": proc.stdout[-OUTPUT_TAIL:], "stderr": proc.stderr[-OUTPUT_TAIL:],
            "seconds": round(time.perf_counter() - t0, 3), "host": socket.gethostname()}


def watch_parent() -> None:
    """In a task's process (PARENT_ENV set): exit when the process that started it is gone, so a
    killed worker leaves no render running (its task is rendered again elsewhere)."""
    parent = os.environ.get(PARENT_ENV)
    if not parent or not parent.isdigit():
        return

    def watch():
        while os.getppid() == int(parent):
            time.sleep(0.5)
        os._exit(137)

    threading.Thread(target=watch, name="watch-parent", daemon=True).start()


# ---------------------------------------------------------------- where tasks run

class LocalBackend:
    """N processes on this machine: a task starts once the tasks it depends on are done."""

    def __init__(self, jobs: int, prefix: list[str] | None = None):
        self.pool = ThreadPoolExecutor(max_workers=jobs, thread_name_prefix="scan-task")
        self.prefix = prefix
        self.where = f"{jobs} local processes"

    def submit(self, argv, after=(), key=None) -> Future:
        out, after = Future(), list(after)
        left = [len(after)]
        lock = threading.Lock()

        def copy(inner):
            exc = inner.exception()
            out.set_exception(exc) if exc is not None else out.set_result(inner.result())

        def start():
            try:
                deps = [d.result() for d in after]
            except BaseException as exc:  # noqa: BLE001 - a dependency's failure is this task's
                out.set_exception(exc)
                return
            self.pool.submit(self._run, argv, deps).add_done_callback(copy)

        def dep_done(_):
            with lock:
                left[0] -= 1
                ready = left[0] == 0
            if ready:
                start()

        if not after:
            start()
        for d in after:
            d.add_done_callback(dep_done)
        return out

    def _run(self, argv, deps):
        for attempt in range(RETRIES + 1):
            try:
                return run_task(argv, *deps, prefix=self.prefix)
            except TaskDied:
                if attempt == RETRIES:
                    raise

    def wait(self, futures):
        return wait_futures(futures, return_when=FIRST_COMPLETED)[0]

    def close(self):
        self.pool.shutdown(wait=False, cancel_futures=True)


class DaskBackend:
    """A Dask cluster: `tcp://HOST:PORT` or `tls://HOST:PORT` (a running scheduler), or `local:N`
    (a LocalCluster of N single-thread worker processes on 127.0.0.1, for a quick try)."""

    def __init__(self, address: str, security=None):
        from distributed import Client, LocalCluster
        self.cluster = None
        if address.startswith("local:"):
            n = address.split(":", 1)[1]
            if not n.isdigit() or int(n) < 1:
                raise InputError(f"'{address}': expected local:N with N >= 1 worker processes", "--scheduler")
            tls = security is not None and security.require_encryption
            self.cluster = LocalCluster(n_workers=int(n), threads_per_worker=1, processes=True, host="127.0.0.1",
                                        dashboard_address="127.0.0.1:0", protocol="tls://" if tls else "tcp://",
                                        security=security)
            self.client = Client(self.cluster, security=security)
        else:
            if "://" not in address:
                raise InputError(f"'{address}': expected tcp://HOST:PORT, tls://HOST:PORT or local:N", "--scheduler")
            try:
                self.client = Client(address, security=security, timeout=30)
            except OSError as exc:
                raise InputError(f"cannot reach the Dask scheduler ({exc})", address, "--scheduler") from None
        self.where = f"Dask scheduler {self.client.scheduler.address}"

    @property
    def dashboard(self) -> str | None:
        """The scheduler's dashboard address when its page is the dashboard; None when it has none
        or serves only Dask's "Dask needs bokeh" note (bokeh is missing on the scheduler's machine)."""
        import urllib.request
        try:
            link = self.client.dashboard_link
            with urllib.request.urlopen(link, timeout=5) as page:  # noqa: S310 - the scheduler's own http(s) address
                body = page.read(4096).decode("utf-8", "replace")
        except (KeyError, AttributeError, OSError, ValueError):
            return None
        return None if "needs bokeh" in body else link

    def submit(self, argv, after=(), key=None):
        return self.client.submit(run_task, list(argv), *after, key=key, retries=RETRIES, pure=False)

    def wait(self, futures):
        from distributed import wait
        return wait(futures, return_when="FIRST_COMPLETED").done

    def close(self):
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def dask_security(address: str, ca_file=None, cert=None, key=None):
    """distributed.Security for the client: TLS with the given CA, certificate and key, or, where
    none is given, Dask's own configuration (DASK_DISTRIBUTED__COMM__TLS__CA_FILE,
    DASK_DISTRIBUTED__COMM__TLS__CLIENT__CERT, DASK_DISTRIBUTED__COMM__TLS__CLIENT__KEY)."""
    from distributed.security import Security
    if ca_file or cert or key:
        missing = [n for n, v in (("--tls-ca-file", ca_file), ("--tls-cert", cert), ("--tls-key", key)) if not v]
        if missing:
            raise InputError(f"TLS needs a CA file, a certificate and its key; missing {', '.join(missing)}", "--scheduler")
        for p in (ca_file, cert, key):
            if not Path(p).is_file():
                raise InputError("not found", p)
        files = {"tls_ca_file": str(ca_file)}
        for role in ("client", "scheduler", "worker"):  # a local:N cluster's own processes use them too
            files.update({f"tls_{role}_cert": str(cert), f"tls_{role}_key": str(key)})
        return Security(**files, require_encryption=True)
    sec = Security()
    if address.startswith("tls://") and not (sec.tls_ca_file and sec.tls_client_cert):
        raise InputError("a tls:// scheduler needs a CA file and this client's certificate and key: --tls-ca-file, "
                         "--tls-cert, --tls-key (or DASK_DISTRIBUTED__COMM__TLS__CA_FILE, ...__CLIENT__CERT, "
                         "...__CLIENT__KEY)", address, "--scheduler")
    return sec


# ---------------------------------------------------------------- the client

@dataclass
class _Object:
    index: int
    name: str
    spec: str  # as given (the summary's input)
    path: str  # as the tasks get it (absolute)
    out: Path
    started: float = field(default_factory=time.perf_counter)
    poses: int = 0  # known once prepared
    chunks_left: int = 0
    merges: bool = True  # a merge task ends the object (False: render only, the chunks do)
    result: dict | None = None  # the task result that ended the object (its reconstruction, or the failure)
    reason: str | None = None  # why the object failed (None: it did not)


def failure_reason(result: dict | None, exc: BaseException | None = None) -> str | None:
    """The batch summary's reason for a failed task, worded as the local batch words it; None when
    the task succeeded or was flagged."""
    if exc is not None:
        return f"internal error: {type(exc).__name__}: {exc}"
    if result["rc"] in (0, 3):
        return None
    err = result["stderr"]
    for tag, kind in (("turntable-scanner: error: ", "input error"), ("turntable-scanner: internal error: ", "internal error")):
        at = err.rfind(tag)
        if at >= 0:
            text = err[at + len(tag):].strip().removesuffix("(rerun with --debug for the traceback)").strip()
            return f"{kind}: {text}"
    return f"internal error: exit {result['rc']}: {err.strip()[-500:]}"


def _steps(n: int, per_chunk: int) -> list[range]:
    return [range(a, min(n, a + per_chunk)) for a in range(0, n, per_chunk)]


class _Spread:
    """The client's loop: tasks submitted to `backend` with their dependencies, progress lines,
    and `on_done(obj, finished)` as each object finishes (its merge, or its failure)."""

    def __init__(self, objs, backend, stream, on_done, steps_per_pose: int = 0):
        self.objs, self.backend, self.stream, self.on_done = objs, backend, stream or sys.stderr, on_done
        self.t0 = time.perf_counter()
        self.finished: list[_Object] = []
        self.steps = steps_per_pose  # frames a pose: each object's are counted as one pose until its prepare says
        self.frames = {"done": 0, "total": len(objs) * steps_per_pose}
        self.tasks = {}

    def submit(self, kind, obj, argv, after=(), size=0):
        f = self.backend.submit(argv, after, key=f"{kind}-{obj.name}-{uuid.uuid4().hex[:8]}")
        self.tasks[f] = (kind, obj, size)
        return f

    def graph(self, obj, chunks, pose_argv, merge_argv) -> None:
        """One object's tasks: `chunks` ((pose, argv, steps) each), then, with several poses, each
        pose's reconstruction (`pose_argv(k)`), after that pose's chunks only, then the merge
        (`merge_argv`; None: render only), after every pose (with one pose: after every chunk)."""
        by_pose = {}
        for k, argv, size in chunks:
            by_pose.setdefault(k, []).append(self.submit("chunk", obj, argv, size=size))
        obj.chunks_left = len(chunks)
        if merge_argv is None:
            return
        after = [f for fs in by_pose.values() for f in fs]
        if obj.poses > 1:
            after = [self.submit("pose", obj, pose_argv(k), after=by_pose.get(k, ())) for k in range(obj.poses)]
        self.submit("merge", obj, merge_argv, after=after)

    def progress(self):
        el = time.perf_counter() - self.t0
        eta = ""
        if self.frames["done"]:
            eta = f", ETA {_clock(el / self.frames['done'] * (self.frames['total'] - self.frames['done']))}"
        frames = f", frames {self.frames['done']}/{self.frames['total']} rendered{eta}" if self.frames["total"] else ""
        print(f"[{_clock(el)}] objects {len(self.finished)}/{len(self.objs)} done{frames}", file=self.stream, flush=True)

    def finish(self, obj, result=None, reason=None):
        obj.result, obj.reason = result, reason
        self.finished.append(obj)
        if self.on_done is not None:
            self.on_done(obj, self.finished)
        self.progress()

    def run(self, prepared=None) -> None:
        """Until every task is done; `prepared(obj)` when an object's prepare task succeeded."""
        try:
            while self.tasks:
                for f in self.backend.wait(list(self.tasks)):
                    kind, obj, size = self.tasks.pop(f)
                    exc = f.exception()
                    result = None if exc is not None else f.result()
                    reason = failure_reason(result, exc)
                    if obj in self.finished:
                        continue
                    if kind == "prepare":
                        if reason:
                            self.frames["total"] -= self.steps
                            self.finish(obj, result, reason)
                        else:
                            obj.poses = len(list(obj.out.glob("scan_*/scan.json")))
                            self.frames["total"] += (obj.poses - 1) * self.steps
                            prepared(obj)
                    elif kind == "chunk":
                        obj.chunks_left -= 1
                        if not reason:
                            self.frames["done"] += size
                        if obj.merges:
                            self.progress()
                        elif reason or obj.chunks_left == 0:  # render only: done with its chunks
                            self.finish(obj, result, reason)
                    elif kind == "merge":
                        self.finish(obj, result, reason)
        finally:
            for f in self.tasks:
                f.cancel()


def spread_scan(objects, out_dir, batch: bool, scan_argv: list[str], steps_per_pose: int, backend,
                chunk_steps: int | None = None, reconstruct: bool = True,
                stream=None, on_done=None, pose_argv: list[str] | None = None) -> list[_Object]:
    """Scan `objects` ((name, spec) pairs; into out_dir/NAME for a batch, out_dir for one) as tasks on
    `backend`: each object's prepare, its chunks, its poses' reconstructions, its merge.
    `scan_argv`: the scan command's own options, passed to every scan task; `pose_argv`: the
    reconstruct command's options that make the scan's reconstruct settings (a pose's task is
    `reconstruct OUT --pose K`). `on_done(obj, finished)` is called as each object finishes (the
    batch summary); returns the objects."""
    out_dir = Path(out_dir)
    per_chunk = max(1, chunk_steps or steps_per_pose)
    objs = [_Object(i, name, spec, spec if spec.lower() == "suzanne" else str(Path(spec).resolve()),
                    (out_dir / name if batch else out_dir).resolve(), merges=reconstruct)
            for i, (name, spec) in enumerate(objects)]
    run = _Spread(objs, backend, stream, on_done, steps_per_pose)

    def scan(obj, *extra):
        return [*scan_argv, obj.path, "--out", str(obj.out), *extra]

    def prepared(obj):
        chunks = [(k, scan(obj, "--pose", str(k), "--frame-range", f"{r.start}:{r.stop}", "--resume"), len(r))
                  for k in range(obj.poses) for r in _steps(steps_per_pose, per_chunk)]
        run.graph(obj, chunks, lambda k: [*(pose_argv or ["reconstruct"]), str(obj.out), "--pose", str(k)],
                  scan(obj, "--resume") if reconstruct else None)

    for obj in objs:
        # always --resume: the client checked --out as the local batch does (empty, or --resume given), and a
        # prepare retried after its worker died finds what the killed run wrote and checks it, not refuses it
        run.submit("prepare", obj, scan(obj, "--frame-range", "0:0", "--resume"))
    run.run(prepared)
    return objs


def spread_reconstruct(objects, reconstruct_argv: list[str], backend, stream=None, on_done=None,
                       prepare=None) -> list[_Object]:
    """Reconstruct `objects` ((name, DIR, OUT) each: DIR a scan or result directory, OUT where its
    results go) as tasks on `backend`: with several poses, each pose's
    reconstruction (`reconstruct DIR --pose K`: scan_NN/pose_cloud.npz), then the merge
    (`reconstruct DIR --out OUT`) after them; with one pose, the reconstruction alone.
    `reconstruct_argv`: the reconstruct command's options. `prepare(obj)`, in this process before
    an object's tasks: its result directory (import-scan's import; an InputError fails the object
    as the local batch's does); returns the objects."""
    from .errors import InputError
    from .scan_format import find_scans
    objs = [_Object(i, name, spec, str(Path(spec).resolve()), Path(out).resolve())
            for i, (name, spec, out) in enumerate(objects)]
    run = _Spread(objs, backend, stream, on_done)
    for obj in objs:
        try:
            src = Path(prepare(obj) if prepare is not None else obj.path)
            obj.poses = len(find_scans(src))
        except InputError as exc:
            run.finish(obj, None, f"input error: {exc}")
            continue
        except Exception as exc:  # noqa: BLE001 - one object's internal error fails its row only
            run.finish(obj, None, failure_reason(None, exc))
            continue
        run.graph(obj, [], lambda k, src=src: [*reconstruct_argv, str(src), "--pose", str(k)],
                  [*reconstruct_argv, str(src), "--out", str(obj.out)])
    run.run()
    return objs


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def default_chunk_steps(steps_per_pose: int, jobs: int | None) -> int:
    """Locally, one chunk per process and pose (shader compilation once per process and pose); on
    a cluster, CLUSTER_CHUNK_STEPS (a dead worker loses little, work spreads over many machines)."""
    return math.ceil(steps_per_pose / jobs) if jobs else CLUSTER_CHUNK_STEPS
