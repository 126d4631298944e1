"""The scannable surface: ground-truth points that the laser lights and the camera sees.

A point is scannable in a pose when, at the continuous turntable angle where it crosses a laser
plane, the segment to the laser and the segment to the camera are both unoccluded, laser and camera
are in front of the surface (not grazing), the point projects inside the image, and the
camera still sees it at the nearest frame's angle. Normals are made outward by the sign of the
mesh's volume, and both camera and laser must be in front of the surface. Computed in the object's frame (the camera and
laser turn about the axis instead of the object), one Open3D RaycastingScene per pose. Backward
accuracy restricted to these points tells occlusion (nothing could have measured it) from
reconstruction losses.
"""

from __future__ import annotations

import numpy as np

from .mesh_io import TriMesh
from .scan_format import Scan
from .triangulate import project

MIN_COS = 0.05  # grazing limit: |cos| between the surface normal and the ray to camera or laser


def _basis(axis: np.ndarray):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    e1 = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1), a


def crossing_angles(points: np.ndarray, laser, turntable) -> np.ndarray:
    """(N, 2) turntable angles in degrees where each object-frame point lies on the laser plane
    (NaN where it never does: a point the sheet cannot reach)."""
    e1, e2, ax = _basis(turntable.axis)
    q = np.asarray(points, float) - turntable.center
    x, y, z = q @ e1, q @ e2, q @ ax
    n = np.asarray(laser.normal, float)
    n1, n2, n3 = n @ e1, n @ e2, n @ ax
    m, beta = np.hypot(n1, n2), np.arctan2(n2, n1)
    r, phi = np.hypot(x, y), np.arctan2(y, x)
    k = -(n3 * z + n @ (turntable.center - laser.point))
    with np.errstate(divide="ignore", invalid="ignore"):
        c = k / (r * m)
    ok = np.abs(c) <= 1.0
    acos = np.arccos(np.clip(c, -1.0, 1.0))
    out = np.stack([beta - phi + acos, beta - phi - acos], axis=1)
    out = np.degrees(np.mod(out, 2 * np.pi))
    out[~ok] = np.nan
    return out


def _turn(points: np.ndarray, angles_deg: np.ndarray, turntable) -> np.ndarray:
    """Each point turned about the turntable axis by its own angle (vectorised)."""
    e1, e2, ax = _basis(turntable.axis)
    q = np.asarray(points, float) - turntable.center
    x, y, z = q @ e1, q @ e2, q @ ax
    a = np.radians(angles_deg)
    xr, yr = x * np.cos(a) - y * np.sin(a), x * np.sin(a) + y * np.cos(a)
    return turntable.center + xr[:, None] * e1 + yr[:, None] * e2 + z[:, None] * ax


def _seen_from(point: np.ndarray, angles_deg: np.ndarray, turntable) -> np.ndarray:
    """Where the fixed table-frame `point` (camera or laser) is in the object frame with the table at
    each of the angles (the object stands still, the rig turns the other way)."""
    return _turn(np.broadcast_to(point, (len(angles_deg), 3)), -np.asarray(angles_deg), turntable)


def scannable_in_scan(mesh: TriMesh, points: np.ndarray, normals: np.ndarray, scan: Scan,
                      min_cos: float = MIN_COS) -> np.ndarray:
    """Bool per point (mesh, points and outward normals in this scan's object frame): scannable in this
    pose, seen by the camera and the laser at more than `min_cos` from grazing."""
    import open3d as o3d
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    pts = np.asarray(points, float)
    nrm = np.asarray(normals, float)
    tt, cam = scan.turntable, scan.camera
    frame_angles = np.sort(np.mod([f.angle_deg for f in scan.frames], 360.0))
    seen = np.zeros(len(pts), bool)

    def clear(origins, targets):
        rays = np.concatenate([origins, targets - origins], axis=1).astype(np.float32)
        return ~scene.test_occlusions(o3d.core.Tensor(rays), tnear=1e-4, tfar=0.9999).numpy()

    for laser in scan.lasers:
        ang = crossing_angles(pts, laser, tt)
        for j in range(ang.shape[1]):
            idx = np.nonzero(np.isfinite(ang[:, j]) & ~seen)[0]
            if not idx.size:
                continue
            a, p, n = ang[idx, j], pts[idx], nrm[idx]
            eye = _seen_from(cam.center, a, tt)
            src = _seen_from(laser.point, a, tt)
            to_eye, to_src = eye - p, src - p
            ce = np.einsum("ij,ij->i", n, to_eye) / np.linalg.norm(to_eye, axis=1)
            cl = np.einsum("ij,ij->i", n, to_src) / np.linalg.norm(to_src, axis=1)
            facing = (ce > min_cos) & (cl > min_cos)
            table_p = _turn(p, a, tt)  # the point in the table frame at angle a
            uv = project(table_p, cam)
            depth = (table_p - cam.center) @ cam.rotation[:, 2]
            inside = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < cam.width) & (uv[:, 1] >= 0) & (uv[:, 1] < cam.height)
            ok = facing & inside
            ok[ok] = clear(p[ok], src[ok]) & clear(p[ok], eye[ok])
            if ok.any() and len(frame_angles):  # the camera still sees it at the nearest frame
                sel = np.nonzero(ok)[0]
                af = _nearest(frame_angles, a[sel])
                eye_f = _seen_from(cam.center, af, tt)
                ok[sel] = clear(p[sel], eye_f)
            seen[idx[ok]] = True
    return seen


def _nearest(sorted_angles: np.ndarray, a: np.ndarray) -> np.ndarray:
    ext = np.concatenate([sorted_angles, [sorted_angles[0] + 360.0]])
    i = np.clip(np.searchsorted(ext, np.mod(a, 360.0)), 1, len(ext) - 1)
    lo, hi = ext[i - 1], ext[i]
    return np.where(np.mod(a, 360.0) - lo <= hi - np.mod(a, 360.0), lo, hi)


def outward(mesh: TriMesh) -> float:
    """+1 when the faces wind outward (positive signed volume), -1 when inward."""
    tri = mesh.vertices[mesh.faces]
    return 1.0 if np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() >= 0 else -1.0


def vertex_normals(mesh: TriMesh) -> np.ndarray:
    """Area-weighted outward vertex normals."""
    tri = mesh.vertices[mesh.faces]
    fn = outward(mesh) * np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vn = np.zeros_like(mesh.vertices)
    for c in range(3):
        np.add.at(vn, mesh.faces[:, c], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)


def transform(m: np.ndarray, x: np.ndarray) -> np.ndarray:
    return x @ m[:3, :3].T + m[:3, 3]


def scannable(truth: TriMesh, scans: list[Scan], points: np.ndarray | None = None,
              normals: np.ndarray | None = None) -> np.ndarray | None:
    """Bool per truth vertex (or per given truth-frame point with its surface normal): scannable in
    at least one of `scans`, each placed by its scan.json truth.pose (truth frame -> scan frame).
    None when a scan has no pose."""
    poses = [np.asarray((s.truth or {}).get("pose"), float) if (s.truth or {}).get("pose") is not None else None
             for s in scans]
    if not scans or any(p is None or p.shape != (4, 4) for p in poses):
        return None
    if points is None:
        points, normals = truth.vertices, vertex_normals(truth)
    else:
        normals = outward(truth) * np.asarray(normals, float)
    seen = np.zeros(len(points), bool)
    for scan, pose in zip(scans, poses):
        placed = TriMesh(transform(pose, truth.vertices), truth.faces)
        seen |= scannable_in_scan(placed, transform(pose, points), normals @ pose[:3, :3].T, scan)
    return seen


def pose_coverage(preset: dict):
    """coverage(placed_mesh, points, normals, min_cos=MIN_COS) -> bool per point, for pose planning:
    the rig that the capture would build around the placed mesh (core.rig_geometry), the preset's
    frames."""
    from .rig_geometry import build_rig, image_size, place_on_turntable
    from .scan_format import turntable_frames

    def coverage(placed: TriMesh, points, normals, min_cos: float = MIN_COS):
        _, radius, height = place_on_turntable(placed)
        w, h = image_size(preset)
        geo = build_rig(radius, height, w, h, preset["rig"])
        frames, _ = turntable_frames(int(preset["capture"].get("frames", 400)))
        scan = Scan(camera=geo.camera, lasers=[geo.laser], turntable=geo.turntable, frames=frames)
        return scannable_in_scan(placed, points, normals, scan, min_cos)
    return coverage
