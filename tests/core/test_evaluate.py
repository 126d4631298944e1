import numpy as np
import pytest

from turntable_scanner.core.evaluate import evaluate, point_to_mesh
from turntable_scanner.core.mesh_io import TriMesh


def _brute_point_triangle(p, a, b, c):
    """Independent reference: minimise over a dense barycentric grid plus the edges."""
    s = np.linspace(0, 1, 401)
    u, v = np.meshgrid(s, s)
    m = u + v <= 1
    q = a + u[m, None] * (b - a) + v[m, None] * (c - a)
    return np.linalg.norm(q - p, axis=1).min()


def test_point_to_mesh_is_exact_point_to_triangle_not_point_to_vertex():
    tri = TriMesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float), np.array([[0, 1, 2]]))
    pts = np.array([[0.25, 0.25, 0.3], [2.0, 0.0, 0.0], [0.5, 0.5, 0.0], [-1, -1, 1]])
    d = point_to_mesh(pts, tri)
    ref = [_brute_point_triangle(p, *tri.vertices) for p in pts]
    assert np.allclose(d, ref, atol=2e-3)
    assert d[0] == pytest.approx(0.3, abs=1e-6)  # above the face: the vertex distance would be 0.46


def test_identical_meshes_score_100_and_shifted_meshes_fail(icosphere):
    same = evaluate(icosphere, icosphere)
    assert same["forward_pct"] == 100.0 and same["backward_pct"] == 100.0
    assert same["passes_report_rule"]
    assert same["fscore_0_5pct"] == 100.0
    L = icosphere.longest_axis
    moved = TriMesh(icosphere.vertices + [0, 0, 0.06 * L], icosphere.faces)
    res = evaluate(icosphere, moved)
    assert res["forward_pct"] < 50
    assert not res["passes_report_rule"]  # forward distances above 5 % of L
    assert res["forward"]["max_pct_L"] == pytest.approx(6.0, abs=0.3)


def test_partial_reconstruction_is_accurate_forward_but_incomplete_backward(icosphere):
    v, f = icosphere.vertices, icosphere.faces
    keep = (v[f][:, :, 2] > 0).all(axis=1)  # upper half only
    half = TriMesh(v, f[keep])
    res = evaluate(icosphere, half)
    assert res["forward_pct"] == 100.0
    assert 40 < res["backward_pct"] < 70
    assert res["recall_0_5pct"] < res["precision_0_5pct"]


def test_face_samples_catch_faces_that_cut_across_a_concavity():
    """A convex hull has every vertex on the truth (forward 100 % on vertices) but its faces span
    the hollow: forward measured on face samples says so."""
    import open3d as o3d
    bowl = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=30)
    v = np.asarray(bowl.vertices)
    keep = (v[np.asarray(bowl.triangles)][:, :, 2] < 0.2).all(axis=1)  # open hemisphere-ish cup
    truth = TriMesh(v, np.asarray(bowl.triangles)[keep])
    hull = TriMesh.from_open3d(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(
        truth.vertices[np.unique(truth.faces)])).compute_convex_hull()[0])
    res = evaluate(truth, hull)
    assert res["forward_pct"] == 100.0
    assert res["forward_faces_pct"] < 90.0



def _with_fragments(body: TriMesh, centres, size: float) -> TriMesh:
    """body and, at each centre, a floating fragment: one small triangle (scan debris)."""
    v, f = [body.vertices], [body.faces]
    n = len(body.vertices)
    for c in centres:
        v.append(np.asarray(c, float) + size * np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float))
        f.append(np.array([[n, n + 1, n + 2]]))
        n += 3
    return TriMesh(np.concatenate(v), np.concatenate(f))


def test_completeness_on_the_scannable_surface_counts_the_object_not_its_floating_fragments(icosphere):
    """Scan debris in a ground truth (tiny triangles floating beside the object) is not the object: a
    reconstruction of the object alone is complete on its scannable surface, and the fragments are
    reported apart with the figure that counts them; the plain backward still counts every vertex."""
    from turntable_scanner.core.evaluate import object_parts
    L = icosphere.longest_axis
    centres = [[0.2, 0.0, 0.0], [0.0, 0.2, 0.05], [-0.18, 0.0, 0.1]]  # 0.08-0.1 off the sphere (r 0.1)
    truth = _with_fragments(icosphere, centres, 0.01 * L)
    part, info = object_parts(truth)
    assert part.sum() == len(icosphere.vertices) and not part[len(icosphere.vertices):].any()
    assert info["fragments"] == 3 and info["vertices"] == 9 and info["area_pct"] < 0.01
    assert info["farthest_pct_L"] > 20  # of the truth's L, fragments included
    res = evaluate(truth, icosphere, scannable=np.ones(len(truth.vertices), bool))
    assert res["backward_scannable_pct"] == 100.0
    assert res["backward_pct"] < 100.0  # every vertex still counts here
    from turntable_scanner.core.evaluate import mesh_components
    unused = TriMesh(np.concatenate([truth.vertices, [[1.0, 1.0, 1.0]]]), truth.faces)  # a vertex of no face
    assert mesh_components(truth)[0] == mesh_components(unused)[0] == 4  # the sphere and three fragments
    frag = res["truth_fragments"]
    assert frag["scannable_vertices"] == 9 and frag["backward_scannable_pct"] == 0.0
    assert frag["backward_scannable_with_fragments_pct"] == pytest.approx(100.0 * len(icosphere.vertices) / len(truth.vertices))
    # a reconstruction that misses part of the object is still incomplete there
    v, f = icosphere.vertices, icosphere.faces
    half = TriMesh(v, f[(v[f][:, :, 2] > 0).all(axis=1)])
    assert evaluate(truth, half, scannable=np.ones(len(truth.vertices), bool))["backward_scannable_pct"] < 70


def test_two_large_parts_are_both_the_object(icosphere):
    """An object made of separate parts (a body and a lid, each a sizeable share of the area) has no
    fragments: both parts count."""
    from turntable_scanner.core.evaluate import object_parts
    n = len(icosphere.vertices)
    lid = TriMesh(0.5 * icosphere.vertices + [0.0, 0.0, 0.2], icosphere.faces + n)
    truth = TriMesh(np.concatenate([icosphere.vertices, lid.vertices]), np.concatenate([icosphere.faces, lid.faces]))
    part, info = object_parts(truth)
    assert part.all() and info is None
    res = evaluate(truth, icosphere, scannable=np.ones(len(truth.vertices), bool))
    assert "truth_fragments" not in res and res["backward_scannable_pct"] == pytest.approx(50.0, abs=1)


def test_many_small_parts_are_the_object_beyond_a_percent_of_the_area(icosphere):
    """Fragments are the smallest parts that together hold under 1 % of the area: twenty small
    spheres, each 2.2 % of the whole area (44 % together), are parts of the object."""
    from turntable_scanner.core.evaluate import object_parts
    v, f = [icosphere.vertices], [icosphere.faces]
    n = len(icosphere.vertices)
    for k in range(20):
        v.append(0.2 * icosphere.vertices + [0.3 + 0.05 * k, 0.0, 0.0])
        f.append(icosphere.faces + n)
        n += len(icosphere.vertices)
    part, info = object_parts(TriMesh(np.concatenate(v), np.concatenate(f)))
    assert part.all() and info is None
