"""Worker processes for the independent steps of a reconstruction (a pose's clean-up, a pair of
poses' registration, the Poisson solve), so that they run beside the frame reading and beside each
other on separate cores: in threads they would share one GIL (Open3D's Poisson and normals hold it
for their whole run, and the frame reading needs it between frames).

`pool()` gives worker processes forked from this one (no imports to repeat, nothing to set up)
where forking is safe: a Linux-style fork, no other thread running (a fork copies only the calling
thread; a lock another thread held would stay locked in the child), not inside Blender (bpy
loaded). Elsewhere, or with TURNTABLE_SCANNER_WORKERS=thread, it gives threads with the same
interface. The steps are pure functions of their arguments, so both give the same results, byte
for byte (tests/core/test_workers.py).
"""

from __future__ import annotations

import multiprocessing
import os
import sys
import threading
from concurrent.futures import Executor, ProcessPoolExecutor, ThreadPoolExecutor

ENV = "TURNTABLE_SCANNER_WORKERS"  # "process", "thread" or unset (process where safe)
WORKERS = 2


def fork_is_safe() -> bool:
    """Whether worker processes may be forked from this process now."""
    return ("fork" in multiprocessing.get_all_start_methods() and "bpy" not in sys.modules
            and threading.active_count() == 1)


def pool(workers: int = WORKERS) -> Executor:
    """An executor of `workers` worker processes (forked now, before any thread of this
    reconstruction starts) or, where that is not safe or TURNTABLE_SCANNER_WORKERS=thread, threads."""
    kind = os.environ.get(ENV, "")
    if kind != "thread" and fork_is_safe():
        ex = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork"))
        ex.submit(int).result()  # forks every worker now (the fork context starts them all at once)
        return ex
    return ThreadPoolExecutor(max_workers=workers)
