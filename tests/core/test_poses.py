"""Pose planning: placements, the --poses syntax, seeded turns, and 'auto' choosing what was missed."""

import numpy as np
import pytest

from turntable_scanner.core import poses as P
from turntable_scanner.core.errors import InputError
from turntable_scanner.core.evaluate import sample_faces_with_normals
from turntable_scanner.core.mesh_io import TriMesh


def box(x=0.2, y=0.12, z=0.08):
    import open3d as o3d
    return TriMesh.from_open3d(o3d.geometry.TriangleMesh.create_box(x, y, z))


@pytest.mark.parametrize("spec,labels", [("1", []), ("2", ["x180"]), ("3", ["x180", "x90"]),
                                         ("x90, y90z30", ["x90", "y90z30"]), ("auto", "auto")])
def test_spec_syntax(spec, labels):
    assert P.parse_spec(spec) == labels


@pytest.mark.parametrize("spec", ["4", "q90", "x90,x180,y90", "x90y", "0x"])
def test_bad_specs_are_input_errors_naming_the_flag(spec):
    with pytest.raises(InputError, match="--poses"):
        P.parse_spec(spec)


def test_rotation_labels_compose_left_to_right():
    r = P.rotation_from_label("x90z90")
    assert np.allclose(r, P.rotation_from_label("z90") @ P.rotation_from_label("x90"))
    assert np.allclose(P.rotation_from_label("x180") @ [0, 0, 1], [0, 0, -1])


def test_each_pose_rests_on_the_plate_centred_with_a_seeded_random_turn():
    mesh = box()
    plan = P.plan_poses(mesh, "3", seed=5)
    assert [p.label for p in plan] == ["identity", "x180", "x90"]
    assert plan[0].turn_deg == 0.0
    turns = [p.turn_deg for p in plan[1:]]
    assert all(0 < abs(t) <= P.IN_PLANE_TURN_DEG for t in turns) and turns[0] != turns[1]
    for p in plan:
        v = mesh.vertices @ p.placement[:3, :3].T + p.placement[:3, 3]
        assert abs(v[:, 2].min()) < 1e-12
        assert np.allclose((v[:, :2].min(0) + v[:, :2].max(0)) / 2, 0, atol=1e-12)
        assert np.allclose(p.placement[:3, :3], P.rz(p.turn_deg) @ p.nominal)
    assert [p.turn_deg for p in P.plan_poses(mesh, "3", seed=5)] == [p.turn_deg for p in plan]
    assert [p.turn_deg for p in P.plan_poses(mesh, "3", seed=6)] != [p.turn_deg for p in plan]


def test_truth_pose_maps_the_first_pose_onto_each_later_one():
    mesh = box()
    plan = P.plan_poses(mesh, "x90,y-45", seed=1)
    v0 = mesh.vertices @ plan[0].placement[:3, :3].T + plan[0].placement[:3, 3]
    for k, p in enumerate(plan):
        q = P.truth_pose(plan, k)
        vk = mesh.vertices @ p.placement[:3, :3].T + p.placement[:3, 3]
        assert np.allclose(v0 @ q[:3, :3].T + q[:3, 3], vk)


def test_auto_turns_the_box_over_to_show_its_bottom(tiny_preset):
    from turntable_scanner.core.scannable import pose_coverage
    mesh = box()
    cov = pose_coverage(tiny_preset)
    plan = P.plan_poses(mesh, "auto", seed=0, coverage=cov)
    assert 2 <= len(plan) <= P.MAX_POSES
    pts, nrm = sample_faces_with_normals(mesh, 4000, 0)
    seen = [cov(*P._placed(mesh, pts, nrm, p.placement)) for p in plan]
    bottom = pts[:, 2] < 1e-9
    assert not seen[0][bottom].any()  # the first pose never sees what rests on the plate
    union = np.any(seen, axis=0)
    assert union[bottom].mean() > 0.95 and union.mean() > 0.99
    assert seen[1][bottom].mean() > 0.9  # the second pose is the one that shows the bottom


def test_an_output_with_more_pose_folders_than_planned_is_refused(tmp_path):
    (tmp_path / "scan_02").mkdir()
    P.check_pose_dirs(tmp_path, 3)
    with pytest.raises(InputError, match="scan_02"):
        P.check_pose_dirs(tmp_path, 2)


def test_auto_skips_a_pose_whose_overlap_with_the_first_leaves_a_motion_free(tiny_preset):
    """A 12 mm plaque upside down shares only its walls with the first pose: they leave the slide
    along them free (share 0), so registration cannot fix it; auto, which picked it at pose seeds
    3 and 5 (its gain ties with the 135-degree tilts), takes a tilt instead. A body of revolution's
    turn about its axis, free in every overlap, is a symmetry and does not count."""
    from turntable_scanner.core import procedural as PR
    from turntable_scanner.core.scannable import outward, pose_coverage
    cov = pose_coverage(tiny_preset)
    for make, low, high in ((PR.relief_plaque, ("x180",), ("y-135", "y135")), (PR.vase_revolution, (), ("x180", "x90"))):
        mesh = make(spacing=0.004)
        pts, nrm = sample_faces_with_normals(mesh, 5000, 0)
        nrm = outward(mesh) * nrm
        first = cov(*P._placed(mesh, pts, nrm, P.placement(mesh.vertices, np.eye(3))))
        whole = P.constraint(pts, nrm, np.ones(len(pts), bool))
        share = {lab: P.overlap_share(P.constraint(pts, nrm, first & cov(*P._placed(
            mesh, pts, nrm, P.placement(mesh.vertices, P.rotation_from_label(lab))))), whole) for lab in low + high}
        assert all(share[lab] < P.AUTO_MIN_OVERLAP_SHARE for lab in low), share
        assert all(share[lab] > 100 * P.AUTO_MIN_OVERLAP_SHARE for lab in high), share
    plan = P.plan_poses(PR.relief_plaque(spacing=0.004), "auto", seed=3, coverage=cov)
    assert plan[1].label == "y135"


def test_auto_adds_a_pose_that_sees_well_what_was_seen_only_at_a_grazing_angle():
    """The plaque turned y-135 makes all but 0.1 % of it scannable, but part of its bottom only at a
    grazing angle (the detector loses those stripes: 98.1 % of its scannable surface measured with
    two poses); auto adds the pose that sees that part well (x135: 100.0 %). Mirror images tie
    (y135 and y-135 show the same), so either of each pair."""
    from turntable_scanner.core import procedural as PR
    from turntable_scanner.core.presets import load_preset
    from turntable_scanner.core.scannable import pose_coverage
    plan = P.plan_poses(PR.relief_plaque(spacing=0.004), "auto", seed=0, coverage=pose_coverage(load_preset("default")))
    assert len(plan) == 3 and plan[1].label in ("y-135", "y135") and plan[2].label in ("x135", "x-135")
