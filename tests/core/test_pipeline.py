"""End to end in the core: analytic renderer -> scan directory -> reconstruction -> report."""

import json

import numpy as np
import pytest

from turntable_scanner.core.errors import InputError
from turntable_scanner.core.mesh_io import read_mesh
from turntable_scanner.core.pipeline import reconstruct
from turntable_scanner.core.raycast_render import RaycastRenderer, RaycastSettings
from turntable_scanner.core.scan_format import load_scan
from turntable_scanner.core.simulate import simulate_scan


@pytest.fixture(scope="module")
def sphere_scan(tmp_path_factory):
    """One simulated scan of a sphere shared by the tests of this module (they write elsewhere in it
    or only read it; the tests that damage frames make their own)."""
    import open3d as o3d
    from turntable_scanner.core.mesh_io import TriMesh
    from turntable_scanner.core.presets import load_preset, with_overrides
    d = tmp_path_factory.mktemp("sphere")
    mesh = TriMesh.from_open3d(o3d.geometry.TriangleMesh.create_sphere(radius=0.1, resolution=24))
    preset = with_overrides(load_preset("quick"), **{"capture.frames": 60, "capture.resolution_percent": 20})
    simulate_scan(mesh, d, preset, RaycastSettings(noise=2 / 255), object_name="sphere")
    return d


@pytest.fixture
def own_sphere_scan(tmp_path, icosphere, tiny_preset):
    simulate_scan(icosphere, tmp_path, tiny_preset, RaycastSettings(noise=2 / 255), object_name="sphere")
    return tmp_path


def test_reconstruction_of_a_simulated_scan_is_accurate(sphere_scan, tiny_preset):
    report = reconstruct(sphere_scan, tiny_preset)
    acc = report["accuracy"]
    assert acc["forward_pct"] == 100.0
    assert acc["forward"]["max_pct_L"] < 1.0
    assert acc["backward_pct"] > 70.0  # one pose never sees the underside of a sphere
    for name in ("cloud.ply", "cloud.pcd", "mesh.ply", "mesh.obj", "mesh.stl", "report.json", "report.html"):
        assert (sphere_scan / name).stat().st_size > 0
    on_disk = json.loads((sphere_scan / "report.json").read_text())
    assert on_disk["accuracy"]["forward_pct"] == acc["forward_pct"]
    assert set(on_disk["timings_s"]) >= {"decode", "detect", "triangulate", "filter", "mesh", "evaluate"}
    html = (sphere_scan / "report.html").read_text()
    assert "data:image/png;base64," in html and "forward accuracy" in html
    assert len(read_mesh(sphere_scan / "mesh.stl").faces) == report["mesh"]["faces"]


@pytest.mark.parametrize("mesher", ["grid", "ball_pivoting", "alpha", "delaunay"])
def test_every_mesher_makes_an_accurate_mesh(sphere_scan, tiny_preset, mesher):
    from turntable_scanner.core.presets import with_overrides
    report = reconstruct(sphere_scan, with_overrides(tiny_preset, **{"reconstruct.mesher": mesher}),
                         out_dir=sphere_scan / mesher)
    assert report["mesh"]["faces"] > 100
    assert report["accuracy"]["forward_pct"] > 99.0
    if mesher != "delaunay":  # the convex hull spans what was not measured
        assert report["accuracy"]["forward"]["max_pct_L"] < 2.0


def test_report2020_preset_runs_on_the_same_frames(sphere_scan, tiny_preset):
    from turntable_scanner.core.presets import load_preset
    ref = load_preset("report-2020")
    report = reconstruct(sphere_scan, ref, out_dir=sphere_scan / "ref")
    assert report["preset"]["name"] == "report-2020"
    assert report["accuracy"]["forward_pct"] > 90.0


@pytest.mark.parametrize("peak", [0.8, 3.0], ids=["unsaturated", "saturated"])
def test_default_detector_is_within_005_px_of_the_renderers_true_centres(peak):
    """Frames of the analytic renderer (a sphere, noise 2/255, stripe sigma 1 px) against its true
    sub-pixel stripe centres: docs/accuracy.md's detector accuracy numbers come from here."""
    import open3d as o3d
    from turntable_scanner.core.detect import detect, stripe_intensity
    from turntable_scanner.core.mesh_io import TriMesh
    from turntable_scanner.core.presets import load_preset, with_overrides
    from turntable_scanner.core.rig_geometry import build_rig
    from turntable_scanner.core.scan_format import Frame, Scan
    from turntable_scanner.core.rig_geometry import image_size, place_on_turntable
    mesh, r, h = place_on_turntable(TriMesh.from_open3d(o3d.geometry.TriangleMesh.create_sphere(0.1, 60)))
    preset = with_overrides(load_preset("default"), **{"capture.resolution_percent": 30})
    geo = build_rig(r, h, *image_size(preset), preset["rig"])
    scan = Scan(geo.camera, [geo.laser], geo.turntable, [Frame(0, "unused", 0.0)])
    errors = []
    for k, angle in enumerate(np.linspace(0, 90, 4)):
        settings = RaycastSettings(stripe_sigma_px=1.0, peak=peak, noise=2 / 255, seed=k)
        img, true_u = RaycastRenderer(mesh, scan, settings).render(angle, frame_index=k)
        found = detect(stripe_intensity(img), preset["reconstruct"])
        e = found.u - true_u[found.rows]
        errors.append(e[np.isfinite(e)])
    e = np.concatenate(errors)
    rms = float(np.sqrt(np.mean(e ** 2)))
    print(f"default detector vs true centres, peak {peak}: RMS {rms:.4f} px over {len(e)} rows")
    assert len(e) > 500
    assert np.all(np.abs(e) < 1.0)  # no gross outliers either
    assert rms <= 0.05


def test_missing_frame_is_named(own_sphere_scan, tiny_preset):
    (own_sphere_scan / "scan_00/frames/laser_0003.tif").unlink()
    with pytest.raises(InputError, match="laser_0003.tif"):
        reconstruct(own_sphere_scan, tiny_preset)


def test_corrupt_frame_is_named(own_sphere_scan, tiny_preset):
    p = own_sphere_scan / "scan_00/frames/laser_0002.tif"
    p.write_bytes(p.read_bytes()[:100])
    with pytest.raises(InputError, match="laser_0002.tif.*corrupt"):
        reconstruct(own_sphere_scan, tiny_preset)


def test_frames_without_laser_are_an_error_not_an_empty_mesh(sphere_scan, tiny_preset):
    from turntable_scanner.core.presets import with_overrides
    blind = with_overrides(tiny_preset, **{"reconstruct.threshold": 1.0})
    with pytest.raises(InputError, match="no laser stripe"):
        reconstruct(sphere_scan, blind)


def test_simulation_is_deterministic(icosphere, tiny_preset, tmp_path):
    settings = RaycastSettings(noise=0.01, seed=3)
    small = {**tiny_preset, "capture": {**tiny_preset["capture"], "frames": 3}}
    simulate_scan(icosphere, tmp_path / "a", small, settings)
    simulate_scan(icosphere, tmp_path / "b", small, settings)
    for i in range(3):
        name = f"scan_00/frames/laser_{i:04d}.tif"
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    assert load_scan(tmp_path / "a/scan_00").frames == load_scan(tmp_path / "b/scan_00").frames


def test_laser_off_frames_make_detection_robust_to_a_red_textured_object(tmp_path, icosphere, tiny_preset):
    """Red patches under bright ambient light look like laser to a colour threshold; subtracting the
    laser-off frame of the same step removes them."""
    from turntable_scanner.core.evaluate import point_to_mesh
    from turntable_scanner.core.presets import with_overrides
    rng = np.random.default_rng(0)
    colors = np.where(rng.random((len(icosphere.faces), 1)) < 0.3, [0.9, 0.1, 0.1], [0.6, 0.6, 0.6])
    settings = RaycastSettings(ambient=0.6, face_colors=colors)
    truth = read_mesh(simulate_scan(icosphere, tmp_path / "off", with_overrides(tiny_preset, **{"capture.laser_off": True}),
                                    settings).root.parent / "truth.ply")
    scan = load_scan(tmp_path / "off/scan_00")
    assert len(scan.laser_off) == len(scan.frames)

    def cloud_error(d, preset):
        rep = reconstruct(d, preset, until="cloud")
        import open3d as o3d
        pts = np.asarray(o3d.io.read_point_cloud(str(d / "cloud.ply")).points)
        return np.percentile(point_to_mesh(pts, truth) / truth.longest_axis, 95), rep

    err_off, _ = cloud_error(tmp_path / "off", tiny_preset)
    # the same frames without their laser-off partners
    data = json.loads((tmp_path / "off/scan_00/scan.json").read_text())
    data["laser_off"] = []
    (tmp_path / "off/scan_00/scan.json").write_text(json.dumps(data))
    err_plain, _ = cloud_error(tmp_path / "off", tiny_preset)
    print("95th percentile cloud error, fraction of L: with laser-off", err_off, "without", err_plain)
    assert err_off < 0.002
    assert err_plain > 5 * err_off


def test_cut_flank_drop_applies_to_the_poses_of_a_merge_only():
    """`cut_flank_drop` (default preset) drops the cut runs that rise from low to their peak, but
    only from a pose that joins a multi-pose merge: a single pose keeps them (there they are the
    only measurement of what they see; dropping them cost 0.3-1.1 points of backward accuracy on
    the single-pose comparison)."""
    from turntable_scanner.core.cloud_builder import CloudBuilder
    from turntable_scanner.core.presets import load_preset, with_overrides
    from turntable_scanner.core.rig_geometry import build_rig
    from turntable_scanner.core.scan_format import Frame, Scan
    from turntable_scanner.core.rig_geometry import image_size
    preset = with_overrides(load_preset("default"), **{"capture.resolution_percent": 10})
    assert preset["reconstruct"]["cut_flank_drop"] > 0
    w, h = image_size(preset)
    geo = build_rig(0.1, 0.2, w, h, preset["rig"])
    scan = Scan(geo.camera, [geo.laser], geo.turntable, [Frame(0, "unused", 0.0)])
    img = np.zeros((h, w, 3), np.float32)
    img[20:30, 80:85, 0] = [0.1, 0.2, 0.4, 0.7, 1.0]  # the flank of a stripe cut near its centre
    img[30:40, 80:85, 0] = [0.3, 0.8, 1.0, 0.8, 0.3]  # a whole profile
    for merge, n in ((False, 20), (True, 10)):
        assert CloudBuilder(scan, preset["reconstruct"], merge=merge).add_frame(scan.frames[0], img) == n


def test_consecutive_frames_flag_the_sheets_fringe_as_cut():
    """The builder holds each frame's runs until the next frame of its laser is booked, and the two
    flag each other's fringe runs (detect.fringe_runs) as cut: flagged, not dropped."""
    from turntable_scanner.core.cloud_builder import CloudBuilder
    from turntable_scanner.core.presets import load_preset, with_overrides
    from turntable_scanner.core.rig_geometry import build_rig, image_size
    from turntable_scanner.core.scan_format import Scan, turntable_frames
    preset = with_overrides(load_preset("default"), **{"capture.resolution_percent": 10})
    w, h = image_size(preset)
    geo = build_rig(0.1, 0.2, w, h, preset["rig"])
    every = turntable_frames(400)[0]
    scan = Scan(geo.camera, [geo.laser], geo.turntable, every)
    profile = np.array([0.3, 0.8, 1.0, 0.8, 0.3], np.float32)
    fed = [(every[0], 1.0), (every[1], 0.4), (every[3], 1.0), (every[7], 0.4)]
    b = CloudBuilder(scan, preset["reconstruct"])
    for f, gain in fed:  # frame 1: the sheet's tail where frame 0 had its centre; frame 7: 4 steps on
        img = np.zeros((h, w, 3), np.float32)
        img[20:30, 80:85, 0] = gain * profile
        b.add_frame(f, img)
    c = b.cloud()
    inner = (c.row > 20) & (c.row < 29)  # a stripe's end rows are cut anyway
    assert len(c) == 40 and [bool(c.cut[inner & (c.frame == f.index)].any()) for f, _ in fed] == [False, True, False, False]


def test_few_frames_do_not_bridge_the_gaps_between_stripes(tmp_path):
    """A torus in 36 frames: the gap between stripes is 9 x the spacing along them. Poisson with
    nothing between the stripes sagged off the surface there (3.4 % of L) and the trim, relative
    to the gap, kept it; with the points between the stripes (fill_between) it stays within 1 %."""
    import open3d as o3d
    from turntable_scanner.core.mesh_io import TriMesh
    from turntable_scanner.core.presets import load_preset, with_overrides
    torus = TriMesh.from_open3d(o3d.geometry.TriangleMesh.create_torus(0.1, 0.03, 60, 30))
    preset = with_overrides(load_preset("demo"), **{"capture.frames": 36, "capture.resolution_percent": 25})
    simulate_scan(torus, tmp_path, preset, RaycastSettings(noise=2 / 255), object_name="torus")
    acc = reconstruct(tmp_path / "scan_00", preset, out_dir=tmp_path)["accuracy"]
    assert acc["forward"]["max_pct_L"] < 1.0
    assert acc["forward_pct"] == 100.0 and acc["backward_scannable_pct"] > 95.0
