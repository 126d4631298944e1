"""core.evaluate against an independent computation of the same definitions: Blender's own
mathutils.bvhtree (exact nearest points on the triangles)."""

import numpy as np
import pytest

import bpy  # noqa: F401  (makes mathutils importable)
from turntable_scanner.core.evaluate import evaluate
from turntable_scanner.core.mesh_io import TriMesh


def test_evaluate_agrees_with_blenders_bvh_tree(icosphere):
    """An independent computation of the same definitions (Blender's mathutils.bvhtree exact
    nearest points) agrees within 0.1 percentage points."""
    from mathutils import Vector
    from mathutils.bvhtree import BVHTree
    rng = np.random.default_rng(2)
    noisy = TriMesh(icosphere.vertices + rng.normal(0, 0.004, icosphere.vertices.shape), icosphere.faces)
    res = evaluate(icosphere, noisy)
    L = icosphere.longest_axis

    def dist(points, mesh):
        tree = BVHTree.FromPolygons([tuple(p) for p in mesh.vertices], [tuple(f) for f in mesh.faces])
        return np.array([(tree.find_nearest(Vector(p))[0] - Vector(p)).length for p in points])

    fwd, bwd = dist(noisy.vertices, icosphere), dist(icosphere.vertices, noisy)
    for key, d in (("forward_pct", fwd), ("backward_pct", bwd)):
        assert abs(res[key] - 100 * np.mean(d <= 0.02 * L)) <= 0.1
    for key, d, f in (("precision_0_5pct", fwd, 0.005), ("recall_0_5pct", bwd, 0.005)):
        assert abs(res[key] - 100 * np.mean(d <= f * L)) <= 0.1
    assert res["forward"]["max"] == pytest.approx(fwd.max(), rel=1e-4)
