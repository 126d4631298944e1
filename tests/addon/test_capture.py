"""Rendering with Blender (bpy from PyPI): tiny scans only, they are slow on a CPU."""

import json

import pytest

from turntable_scanner.addon import cli

pytestmark = pytest.mark.render


def _scan(out, engine, frames=4, extra=()):
    return cli.run(["scan", "suzanne", "--out", str(out), "--preset", "quick", "--frames", str(frames),
                    "--resolution", "12", "--engine", engine, *extra])


FINISHED = (cli.EXIT_OK, cli.EXIT_FLAGGED)  # 6 frames are too few for a good mesh: flagged is honest


def test_eevee_scan_end_to_end_and_resume(tmp_path, capsys):
    out = tmp_path / "eevee"
    assert _scan(out, "eevee", frames=6) in FINISHED
    err = capsys.readouterr().err
    assert "frame 6/6" in err and "ETA" in err
    first = json.loads((out / "report.json").read_text())
    first_mesh = (out / "mesh.ply").read_bytes()
    assert first["capture"]["frames_rendered"] == 6
    assert first["capture"]["device"] and not first["capture"]["device"].startswith("unknown")  # what Eevee drew on
    _assert_cloud_on_truth(out)
    scan = json.loads((out / "scan_00/scan.json").read_text())
    assert scan["render"]["engine"].startswith("BLENDER_EEVEE")
    assert scan["render"]["view_transform"] == "Raw"
    for name in ("truth.ply", "mesh.ply", "mesh.obj", "mesh.stl", "cloud.ply", "report.html"):
        assert (out / name).exists()

    # an interrupted scan: two frames lost (one deleted, one truncated); --resume renders just those
    import numpy as np
    from turntable_scanner.core.images import read_frame
    lost = out / "scan_00/frames/laser_0004.tif"
    before = read_frame(lost)
    lost.unlink()
    p = out / "scan_00/frames/laser_0002.tif"
    p.write_bytes(p.read_bytes()[:50])
    assert _scan(out, "eevee", frames=6, extra=["--resume"]) in FINISHED
    resumed = json.loads((out / "report.json").read_text())
    assert resumed["capture"]["frames_rendered"] == 2 and resumed["capture"]["frames_reused"] == 4
    assert np.array_equal(read_frame(lost), before)  # Blender renders the same frame again
    assert resumed["points"] == first["points"]
    assert resumed["accuracy"] == first["accuracy"]  # same frames, same mesh, same numbers
    assert (out / "mesh.ply").read_bytes() == first_mesh


def _assert_cloud_on_truth(out):
    """The measured points of the Blender render lie on the ground truth (rig and contract agree)."""
    import numpy as np
    import open3d as o3d
    from turntable_scanner.core.evaluate import point_to_mesh
    from turntable_scanner.core.mesh_io import read_mesh
    truth = read_mesh(out / "truth.ply")
    pts = np.asarray(o3d.io.read_point_cloud(str(out / "cloud.ply")).points)
    assert len(pts) > 100
    d = point_to_mesh(pts, truth) / truth.longest_axis
    print("cloud error percentiles 50/95/99/max, fraction of L:", np.percentile(d, [50, 95, 99, 100]))
    assert np.percentile(d, 95) < 0.01 and np.median(d) < 0.003  # ~230 px wide frames: 1 px ~ 0.6 % of L


def test_resume_refuses_a_different_scan(tmp_path, capsys):
    out = tmp_path / "c"
    assert _scan(out, "cycles", frames=3) in FINISHED
    _assert_cloud_on_truth(out)
    assert _scan(out, "cycles", frames=5, extra=["--resume"]) == cli.EXIT_INPUT
    assert "different scan" in capsys.readouterr().err


def test_laser_off_frames_are_rendered_without_the_laser(tmp_path):
    from turntable_scanner.core.detect import stripe_intensity
    from turntable_scanner.core.images import read_frame
    out = tmp_path / "off"
    assert _scan(out, "cycles", frames=3, extra=["--laser-off"]) in FINISHED
    scan = json.loads((out / "scan_00/scan.json").read_text())
    assert [f["file"] for f in scan["laser_off"]] == [f"frames/off_{i:04d}.tif" for i in range(3)]
    on = read_frame(out / "scan_00/frames/laser_0001.tif")
    off = read_frame(out / "scan_00/frames/off_0001.tif")
    assert stripe_intensity(on).max() > 0.5 and stripe_intensity(off).max() < 0.05
    _assert_cloud_on_truth(out)


def test_eevee_poses_place_the_object_and_record_its_true_pose(tmp_path, monkeypatch):
    """Blender multi-pose: each pose's frames, mapped back by scan.json truth.pose, lie on truth.ply
    (so the object was turned and placed as recorded); the later pose is upside down. The merge of
    the clouds detected while rendering is the merge of the frames read back from disk."""
    import numpy as np

    from turntable_scanner.addon.capture import scan_file
    from turntable_scanner.core.evaluate import point_to_mesh
    from turntable_scanner.core.mesh_io import read_mesh
    from turntable_scanner.core.cloud_builder import CloudBuilder
    from turntable_scanner.core.presets import load_preset, with_overrides
    from turntable_scanner.core.scan_format import load_scan
    preset = with_overrides(load_preset("quick"), **{"capture.frames": 12, "capture.resolution_percent": 15})
    from turntable_scanner.core import pipeline
    reads = []  # frames read back from disk by the reconstruction, per call
    read_all = CloudBuilder.read_and_add_all
    monkeypatch.setattr(CloudBuilder, "read_and_add_all", lambda self, frames, *a, **k: (
        reads.append(len(frames)), read_all(self, frames, *a, **k))[1])
    report = scan_file("suzanne", tmp_path, preset, poses="x180", pose_seed=1)
    assert reads == []  # the merge took the clouds detected while rendering
    again = pipeline.reconstruct(tmp_path, preset, out_dir=tmp_path / "from_disk")
    assert reads == [12, 12]
    assert (tmp_path / "mesh.ply").read_bytes() == (tmp_path / "from_disk" / "mesh.ply").read_bytes()
    assert report["accuracy"] == again["accuracy"] and report["points"] == again["points"]
    truth = read_mesh(tmp_path / "truth.ply")
    for name in ("scan_00", "scan_01"):
        scan = load_scan(tmp_path / name)
        b = CloudBuilder(scan, preset["reconstruct"])
        b.read_and_add_all(scan.frames)
        pose = np.asarray(scan.truth["pose"])
        pts = (b.cloud().points - pose[:3, 3]) @ pose[:3, :3]  # scan frame -> truth frame
        assert len(pts) > 100
        assert np.percentile(point_to_mesh(pts, truth), 95) < 0.01 * truth.longest_axis
    s1 = load_scan(tmp_path / "scan_01")
    assert s1.source["pose"]["label"] == "x180" and np.asarray(s1.truth["pose"])[2, 2] < -0.99
