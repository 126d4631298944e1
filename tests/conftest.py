"""Shared fixtures. Tests never read ../shared: the data they need lives in tests/data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data"


def synthetic_stripe_image(centres, width=200, sigma=2.0, peak=0.8, noise=2 / 255, seed=0):
    """Rows of a red Gaussian stripe at the given sub-pixel centres (continuous u), as linear RGB."""
    rng = np.random.default_rng(seed)
    u = np.arange(width) + 0.5
    rows = peak * np.exp(-0.5 * ((u[None, :] - np.asarray(centres)[:, None]) / sigma) ** 2)
    img = np.zeros((len(centres), width, 3), np.float32)
    img[..., 0] = rows
    img += rng.normal(0, noise, img.shape).astype(np.float32)
    return np.clip(img, 0, 1)


@pytest.fixture
def icosphere():
    """A unit-radius icosphere (subdivided), as core TriMesh, from Open3D (no Blender)."""
    import open3d as o3d
    from turntable_scanner.core.mesh_io import TriMesh
    return TriMesh.from_open3d(o3d.geometry.TriangleMesh.create_sphere(radius=0.1, resolution=24))


@pytest.fixture
def tiny_preset():
    """The quick preset at a tiny image size and frame count, for fast end-to-end tests."""
    from turntable_scanner.core.presets import load_preset, with_overrides
    return with_overrides(load_preset("quick"), **{"capture.frames": 60, "capture.resolution_percent": 20})
