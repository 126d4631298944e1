"""A fast analytic renderer of laser frames, without Blender.

Given a mesh (in the object frame, resting on the turntable) and a scan's geometry, it casts one
camera ray per pixel (Open3D RaycastingScene), keeps hits the laser reaches (a shadow ray back to
the laser), and paints a Gaussian stripe profile from each hit's distance to the laser plane, with
Lambertian shading, optional saturation and sensor noise. It also returns the true sub-pixel stripe
centre per image row, for testing detectors. `scan --engine raycast` uses it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh_io import TriMesh
from .scan_format import Scan
from .triangulate import pixel_rays, rotation_about_axis


@dataclass(frozen=True)
class RaycastSettings:
    stripe_sigma_px: float = 1.0  # Gaussian sigma of the stripe across the sheet, in image pixels at the object
    peak: float = 1.5  # radiance of a surface facing the laser (> 1 saturates)
    ambient: float = 0.02
    albedo: float = 0.8
    noise: float = 0.0  # standard deviation of additive sensor noise (0..1 scale)
    seed: int = 0
    face_colors: np.ndarray | None = None  # (faces, 3) RGB albedo per face (a texture); None: grey albedo
    # rays per pixel along each axis, averaged (a box over the pixel's area, as a camera pixel
    # integrates light); 1: one ray through the pixel centre (thin stripes alias to 1-px runs)
    supersample: int = 1


class RaycastRenderer:
    def __init__(self, mesh: TriMesh, scan: Scan, settings: RaycastSettings = RaycastSettings()):
        import open3d as o3d
        self.mesh, self.scan, self.s = mesh, scan, settings
        self._o3d = o3d
        cam = scan.camera
        uu, vv = np.meshgrid(np.arange(cam.width) + 0.5, np.arange(cam.height) + 0.5)
        self.dirs = pixel_rays(uu.ravel(), vv.ravel(), cam).astype(np.float32)
        self.shape = (cam.height, cam.width)
        ss = int(settings.supersample)
        self.sub_dirs = []  # one ray per pixel for each sub-pixel offset (pixel centre excluded)
        if ss > 1:
            offsets = (np.arange(ss) + 0.5) / ss - 0.5
            for oy in offsets:
                for ox in offsets:
                    self.sub_dirs.append(pixel_rays(uu.ravel() + ox, vv.ravel() + oy, cam).astype(np.float32))
        # width of one pixel at the object's distance, to express the sheet thickness in pixels
        centre = scan.turntable.center + scan.turntable.axis * scan.turntable.height * 0.4
        self.px_world = np.linalg.norm(centre - cam.center) / cam.fx

    def _scene(self, angle_deg: float, mesh: TriMesh | None = None):
        tt = self.scan.turntable
        mesh = self.mesh if mesh is None else mesh
        rot = rotation_about_axis(angle_deg, tt.axis)
        verts = (mesh.vertices - tt.center) @ rot.T + tt.center
        scene = self._o3d.t.geometry.RaycastingScene()
        scene.add_triangles(self._o3d.core.Tensor(verts.astype(np.float32)),
                            self._o3d.core.Tensor(mesh.faces.astype(np.uint32)))
        return scene

    def render(self, angle_deg: float, laser_id: int = 0, laser_on: bool = True, frame_index: int = 0,
               mesh: TriMesh | None = None, ambient: float | None = None):
        """(image float32 HxWx3 in [0, 1], true stripe centre u per row (NaN where none)). With
        `supersample` > 1 each pixel is the mean of ss x ss rays over its area; the true centres
        come from the pixel-centre rays. `mesh` (the same faces, so the same face colours) and
        `ambient` replace the renderer's for this frame (a calibration board in each of its poses,
        lit or dark)."""
        laser = self.scan.laser(laser_id)
        scene = self._scene(angle_deg, mesh)
        amb = self.s.ambient if ambient is None else float(ambient)
        img, centre_u = self._shade(scene, self.dirs, laser, laser_on, centres=True, ambient=amb)
        if self.sub_dirs:
            img = np.mean([self._shade(scene, d, laser, laser_on, ambient=amb)[0] for d in self.sub_dirs], axis=0)
        img = img.reshape(*self.shape, 3)
        if self.s.noise > 0:
            rng = np.random.default_rng(self.s.seed + 7919 * frame_index + (0 if laser_on else 1))
            img = img + rng.normal(0.0, self.s.noise, img.shape).astype(np.float32)
        return np.clip(img, 0.0, 1.0), centre_u

    def _shade(self, scene, dirs, laser, laser_on: bool, centres: bool = False, ambient: float | None = None):
        """Radiance (n, 3) of one ray per pixel along `dirs`, and the true stripe centres if asked."""
        o3d = self._o3d
        cam = self.scan.camera
        n = dirs.shape[0]
        rays = np.concatenate([np.repeat(cam.center[None].astype(np.float32), n, 0), dirs], axis=1)
        hit = scene.cast_rays(o3d.core.Tensor(rays))
        t = hit["t_hit"].numpy()
        normals = hit["primitive_normals"].numpy()
        ok = np.isfinite(t)
        pts = cam.center + dirs * t[:, None]
        if self.s.face_colors is not None:
            prim = hit["primitive_ids"].numpy()
            albedo = np.zeros((n, 3), np.float32)
            albedo[ok] = np.asarray(self.s.face_colors, np.float32)[prim[ok]]
        else:
            albedo = np.full((n, 3), self.s.albedo, np.float32)
        # Lambertian ambient term seen by the camera
        ndotv = np.abs(np.einsum("ij,ij->i", normals, -dirs))
        img = np.zeros((n, 3), np.float32)
        img[ok] = (self.s.ambient if ambient is None else ambient) * albedo[ok] * ndotv[ok, None]
        centre_u = np.full(self.shape[0], np.nan)
        if laser_on:
            d = np.full(n, np.inf)
            d[ok] = (pts[ok] - laser.point) @ laser.normal
            sigma = self.s.stripe_sigma_px * self.px_world
            lit = ok & (np.abs(d) < 4 * sigma)
            idx = np.nonzero(lit)[0]
            if idx.size:
                to_laser = laser.point - pts[idx]
                ldir = to_laser / np.linalg.norm(to_laser, axis=1)[:, None]
                # shadow rays in units of the distance to the laser: t in (tnear, 1) is in between
                shadow = np.concatenate([pts[idx], to_laser], axis=1).astype(np.float32)
                occluded = scene.test_occlusions(o3d.core.Tensor(shadow), tnear=1e-4, tfar=0.9999).numpy()
                cos_l = np.abs(np.einsum("ij,ij->i", normals[idx], ldir))
                red = albedo[idx, 0] / self.s.albedo  # the laser is red: it reflects by the red albedo
                val = self.s.peak * red * cos_l * np.exp(-0.5 * (d[idx] / sigma) ** 2) * (~occluded)
                img[idx, 0] += val.astype(np.float32)
                if centres:
                    centre_u = self._true_centres(d, ok, occluded, idx)
        return img, centre_u

    def _true_centres(self, d, ok, occluded, idx):
        """Sub-pixel u where the signed plane distance crosses zero along each row (first lit crossing)."""
        h, w = self.shape
        dd = np.where(ok, d, np.nan).reshape(h, w)  # misses are NaN: no sign change
        lit = np.zeros(h * w, bool)
        lit[idx[~occluded]] = True
        lit = lit.reshape(h, w)
        sign = np.sign(dd)
        cross = (sign[:, :-1] * sign[:, 1:] < 0) & lit[:, :-1] & lit[:, 1:]
        out = np.full(h, np.nan)
        rows = np.nonzero(cross.any(axis=1))[0]
        for r in rows:
            c = np.nonzero(cross[r])[0][0]
            d0, d1 = dd[r, c], dd[r, c + 1]
            out[r] = c + 0.5 + d0 / (d0 - d1)
        return out
