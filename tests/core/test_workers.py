"""core.workers: a multi-pose reconstruction gives the same files, byte for byte, whether its
independent steps (each pose's clean-up, each pose's registration to pose 0, the two halves of the
Poisson solve, the OBJ's lines) run in forked worker processes or in threads."""

import json

from turntable_scanner.core import workers
from turntable_scanner.core.procedural import stepped_blocks


def test_pool_forks_processes_where_safe_and_gives_threads_when_told(monkeypatch):
    from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
    monkeypatch.delenv(workers.ENV, raising=False)
    with workers.pool() as ex:
        assert isinstance(ex, ProcessPoolExecutor if workers.fork_is_safe() else ThreadPoolExecutor)
        assert ex.submit(sum, [1, 2]).result() == 3
    monkeypatch.setenv(workers.ENV, "thread")
    with workers.pool() as ex:
        assert isinstance(ex, ThreadPoolExecutor)


RECONSTRUCT = """
import json, sys
from turntable_scanner.core import meshing, workers
from turntable_scanner.core.pipeline import reconstruct
meshing.SPLIT_MIN_POINTS = 1000  # this small scan's Poisson in two halves too
from turntable_scanner.core.presets import load_preset, with_overrides
assert workers.fork_is_safe()  # this process loads no bpy and runs no other thread
preset = with_overrides(load_preset("quick"), **{"capture.frames": 48, "capture.resolution_percent": 20})
r = reconstruct(sys.argv[1], preset, out_dir=sys.argv[2])
print(json.dumps({k: r[k] for k in ("registration", "accuracy", "points", "checks", "outputs")}))
"""


def test_processes_and_threads_give_identical_files(tmp_path):
    """In a process of its own (the test process has bpy loaded, where workers.pool gives threads)."""
    import os
    import subprocess
    import sys
    from turntable_scanner.core.presets import load_preset, with_overrides
    from turntable_scanner.core.raycast_render import RaycastSettings
    from turntable_scanner.core.simulate import simulate_poses
    preset = with_overrides(load_preset("quick"), **{"capture.frames": 48, "capture.resolution_percent": 20})
    scans = tmp_path / "scans"
    simulate_poses(stepped_blocks(), scans, preset, "3", seed=1, settings=RaycastSettings(noise=2 / 255), object_name="blocks")
    reports = {}
    for kind in ("process", "thread"):
        env = {**os.environ, workers.ENV: kind, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        proc = subprocess.run([sys.executable, "-c", RECONSTRUCT, str(scans), str(tmp_path / kind)], env=env,
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr[-3000:]
        reports[kind] = json.loads(proc.stdout.strip().splitlines()[-1])
    p, t = reports["process"], reports["thread"]
    assert len(p["registration"]["poses"]) == 3 and p["registration"]["merged"][:2] == ["scan_00", "scan_01"]
    assert p == t
    for name in ("mesh.ply", "mesh.obj", "mesh.stl", "cloud.ply", "cloud.pcd", "cloud_pose_01.ply"):
        assert (tmp_path / "process" / name).read_bytes() == (tmp_path / "thread" / name).read_bytes(), name
