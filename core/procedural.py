"""Procedural test objects for multi-pose scanning (bpy-free): the kinds of objects users scan that
stress registration and meshing, generated in code so any session can rebuild them exactly.

- `vase_revolution`: a closed vase, a body of revolution (every turn about its axis is a symmetry);
- `vase_ribbed20`: the same kind of vase with 20 ribs (20-fold rotational symmetry);
- `vase_ribbed10_uneven`: the vase with 10 ribs not all alike (depths and widths differ a little
  from rib to rib, as on a real moulded or hand-made vessel): nearly 10-fold symmetric;
- `vase_revolution_mark`: the vase of revolution with one small mark on its wall (a shallow bump,
  as a chip or a maker's mark on a lathe-turned piece): nearly a body of revolution;
- `column_fluted12_knob`: a 12-fold fluted column with one small knob that breaks the symmetry;
- `bar_lying`: a long thin bar (6:1) with an elliptic section and two bumps, lying down;
- `relief_plaque`: a flat plaque with a relief (bumps, a ridge, a groove) on its top;
- `shell_open`: an open one-sided wavy sheet (a single range scan's surface).

Vertices are spread evenly over the area (about `spacing` apart): evaluation counts ground-truth
vertices, so a mesh dense at its poles would weigh them more. Closed objects are watertight with
outward normals. Units: metres.
"""

from __future__ import annotations

import numpy as np

from .mesh_io import TriMesh

SPACING = 0.0015  # metres between neighbouring vertices (objects are 0.1-0.25 m)


def ring_strip(a: np.ndarray, a_ang: np.ndarray, b: np.ndarray, b_ang: np.ndarray) -> np.ndarray:
    """Triangles joining two closed loops of vertex indices a and b (angles increasing from about 0
    to under 2 pi; a loop of one vertex is a pole), walking both by angle (a merge of the two
    sorted angle lists). Wound so that the normal is (direction of increasing angle) x (b - a)."""
    na, nb = len(a), len(b)
    # event per step: advance along a (to a's next vertex) or along b; ordered by the angle reached
    ea = np.append(a_ang[1:], a_ang[0] + 2 * np.pi) if na > 1 else np.zeros(0)
    eb = np.append(b_ang[1:], b_ang[0] + 2 * np.pi) if nb > 1 else np.zeros(0)
    ang = np.concatenate([ea, eb])
    is_a = np.concatenate([np.ones(len(ea), bool), np.zeros(len(eb), bool)])
    order = np.argsort(ang, kind="stable")
    is_a = is_a[order]
    i = np.concatenate([[0], np.cumsum(is_a)[:-1]])  # position on a before each step
    k = np.concatenate([[0], np.cumsum(~is_a)[:-1]])
    ai, ai1 = a[i % na], a[(i + 1) % na]
    bk, bk1 = b[k % nb], b[(k + 1) % nb]
    return np.where(is_a[:, None], np.stack([ai, ai1, bk], 1), np.stack([ai, bk1, bk], 1))


def lathe(profile_r: np.ndarray, profile_z: np.ndarray, radial=None, spacing: float = SPACING,
          min_ring: int = 3) -> TriMesh:
    """A surface of revolution about +Z from a profile (r, z) sampled every `spacing` along its
    length (r = 0 at an end closes it with a pole). `radial(theta, s)` -> factor on r at angle
    theta and profile position s (0..1): ribs, flutes, knobs. Each ring gets vertices about
    `spacing` apart around it. A profile run bottom to top (counter-clockwise in the r-z plane
    seen with r to the right) gives outward normals."""
    seg = np.hypot(np.diff(profile_r), np.diff(profile_z))
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s_arc = np.linspace(0.0, arc[-1], max(2, int(round(arc[-1] / spacing)) + 1))
    r0, z = np.interp(s_arc, arc, profile_r), np.interp(s_arc, arc, profile_z)
    s = s_arc / arc[-1]
    verts, rings = [], []
    n = 0
    for ri, zi, si in zip(r0, z, s):
        count = 1 if ri < 1e-9 else max(min_ring, int(round(2 * np.pi * ri * _max_factor(radial, si) / spacing)))
        th = np.arange(count) * (2 * np.pi / count)
        r = ri * (radial(th, np.full(count, si)) if radial is not None else 1.0)
        verts.append(np.stack([r * np.cos(th), r * np.sin(th), np.full(count, zi)], 1))
        rings.append((np.arange(n, n + count), th))
        n += count
    faces = [ring_strip(a, ta, b, tb) for (a, ta), (b, tb) in zip(rings, rings[1:])]
    faces = np.concatenate(faces)
    faces = faces[(faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2]) & (faces[:, 0] != faces[:, 2])]
    return TriMesh(np.concatenate(verts), faces)


def _max_factor(radial, s: float) -> float:
    if radial is None:
        return 1.0
    th = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    return float(np.max(radial(th, np.full_like(th, s))))


def _closed_profile(r_side: np.ndarray, z_side: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bottom disc (from the axis out), the side wall (bottom to top), top disc (in to the axis)."""
    return (np.concatenate([[0.0], r_side, [0.0]]), np.concatenate([[z_side[0]], z_side, [z_side[-1]]]))


def _vase_side(height: float = 0.18) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0.0, 1.0, 200)
    r = 0.035 + 0.03 * np.sin(np.pi * np.clip(t / 0.75, 0, 1)) ** 1.5 - 0.012 * np.clip((t - 0.75) / 0.25, 0, 1) ** 2
    r = r + 0.01 * np.clip((t - 0.9) / 0.1, 0, 1) ** 2  # a lip at the top
    return r, height * t


def _wall_weight(s: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """1 on the side wall between profile positions lo and hi, falling smoothly to 0 outside."""
    w = np.clip((s - lo) / 0.05, 0, 1) * np.clip((hi - s) / 0.05, 0, 1)
    return w * w * (3 - 2 * w)


def vase_revolution(spacing: float = SPACING) -> TriMesh:
    return lathe(*_closed_profile(*_vase_side()), spacing=spacing)


def _wall_span(r_side, z_side):
    """Profile positions (0..1) where the closed profile's side wall starts and ends."""
    pr, pz = _closed_profile(r_side, z_side)
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(pr), np.diff(pz)))])
    return arc[1] / arc[-1], arc[-2] / arc[-1]


def vase_ribbed(ribs: int = 20, depth: float = 0.06, spacing: float = SPACING) -> TriMesh:
    """The vase with `ribs` rounded ribs (`depth`: relative radius change): N-fold symmetric."""
    side = _vase_side()
    lo, hi = _wall_span(*side)
    return lathe(*_closed_profile(*side), radial=lambda th, s: 1.0 + depth * _wall_weight(s, lo + 0.03, hi - 0.03)
                 * np.abs(np.cos(0.5 * ribs * th)) ** 0.5, spacing=spacing)


def vase_ribbed_uneven(ribs: int = 10, depth: float = 0.06, spread: float = 0.15, seed: int = 7,
                       spacing: float = SPACING) -> TriMesh:
    """The vase with `ribs` ribs that are not all alike: each rib's depth differs from `depth` by up
    to `spread` of it and the ribs' widths by up to about `spread` (the angle is warped, a smooth
    monotonic map), from a fixed seed. Only the identity places the same surface."""
    rng = np.random.default_rng(seed)
    depths = depth * (1.0 + spread * rng.uniform(-1.0, 1.0, ribs))
    phase = rng.uniform(0.0, 2 * np.pi, 2)
    side = _vase_side()
    lo, hi = _wall_span(*side)

    def radial(th, s):
        # warped angle: d(warp)/d(theta) = 1 + spread (cos + cos 2) / 2 stays positive
        warp = th + 0.5 * spread * (np.sin(th + phase[0]) + 0.5 * np.sin(2 * th + phase[1]))
        k = np.floor((warp % (2 * np.pi)) * ribs / (2 * np.pi)).astype(int) % ribs
        return 1.0 + depths[k] * _wall_weight(s, lo + 0.03, hi - 0.03) * np.abs(np.sin(0.5 * ribs * warp)) ** 0.5
    return lathe(*_closed_profile(*side), radial=radial, spacing=spacing)


def vase_revolution_mark(height_m: float = 0.0015, width_m: float = 0.004, spacing: float = SPACING) -> TriMesh:
    """The vase of revolution with one mark: a Gaussian bump `height_m` high, `width_m` sigma, on
    the wall at 40 % of its height (0.8 % of the vase's height: a chip, a maker's mark)."""
    side = _vase_side()
    lo, hi = _wall_span(*side)
    at = lo + 0.4 * (hi - lo)
    pr, pz = _closed_profile(*side)
    arc_len = float(np.sum(np.hypot(np.diff(pr), np.diff(pz))))
    r_at = float(np.interp(0.4, np.linspace(0, 1, len(side[0])), side[0]))

    def radial(th, s):
        d_th = np.angle(np.exp(1j * th))
        ds = (s - at) * arc_len  # profile position to metres along the wall
        return 1.0 + (height_m / r_at) * np.exp(-((d_th * r_at) ** 2 + ds ** 2) / (2 * width_m ** 2))
    return lathe(pr, pz, radial=radial, spacing=spacing)


def column_fluted_knob(flutes: int = 12, knob: bool = True, spacing: float = SPACING) -> TriMesh:
    """A column with `flutes` flutes (grooves), and one small knob (a bump 4 mm high, 8 mm wide at
    mid height) that breaks its symmetry (knob=False: exactly N-fold symmetric)."""
    height, radius = 0.16, 0.04
    side_r = np.full(100, radius)
    side_z = np.linspace(0.0, height, 100)
    lo, hi = _wall_span(side_r, side_z)
    mid = 0.5 * (lo + hi)

    def radial(th, s):
        f = 1.0 - 0.05 * _wall_weight(s, lo + 0.02, hi - 0.02) * np.maximum(np.cos(flutes * th), 0.0) ** 2
        if knob:  # a Gaussian bump on a ridge (theta = pi / flutes), at mid height
            d_th = np.angle(np.exp(1j * (th - np.pi / flutes)))
            dz = (s - mid) * (height + 2 * radius)  # profile position to metres
            f = f + (0.004 / radius) * np.exp(-((d_th * radius) ** 2 + dz ** 2) / (2 * 0.003 ** 2))
        return f
    return lathe(*_closed_profile(side_r, side_z), radial=radial, spacing=spacing)


def bar_lying(spacing: float = SPACING) -> TriMesh:
    """A bar 0.24 m long, about 0.04 x 0.03 m in section (rounded ends), with two bumps, lying
    along X: long and thin, resting on its side."""
    length, radius = 0.24, 0.02
    t = np.linspace(0.0, 1.0, 400)
    x = length * t
    cap = radius * 1.0
    r = np.where(x < cap, np.sqrt(np.maximum(cap ** 2 - (cap - x) ** 2, 0.0)),
                 np.where(x > length - cap, np.sqrt(np.maximum(cap ** 2 - (x - length + cap) ** 2, 0.0)), radius))
    r = r * (1.0 + 0.15 * np.sin(np.pi * t))  # thicker in the middle
    r[0] = r[-1] = 0.0

    def radial(th, s):
        ell = 1.0 / np.sqrt((np.cos(th) / 1.0) ** 2 + (np.sin(th) / 0.75) ** 2)  # elliptic section
        b1 = 0.25 * np.exp(-(((s - 0.3) / 0.04) ** 2 + (np.angle(np.exp(1j * (th - 0.5))) / 0.35) ** 2))
        b2 = 0.18 * np.exp(-(((s - 0.72) / 0.05) ** 2 + (np.angle(np.exp(1j * (th + 2.0))) / 0.4) ** 2))
        return ell * (1.0 + b1 + b2)
    m = lathe(r, x, radial=radial, spacing=spacing)
    v = m.vertices[:, [2, 0, 1]]  # the lathe axis (Z) becomes X: lying down
    return TriMesh(v.copy(), m.faces.copy())


def relief_height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The relief on the plaque's top (metres above its flat top), over x in [0, 0.15], y in [0, 0.1]."""
    h = 0.006 * np.exp(-((x - 0.04) ** 2 + (y - 0.05) ** 2) / (2 * 0.012 ** 2))
    h += 0.004 * np.exp(-((x - 0.1) ** 2 + (y - 0.065) ** 2) / (2 * 0.008 ** 2))
    h += 0.003 * np.exp(-((y - 0.3 * x - 0.01) ** 2) / (2 * 0.003 ** 2)) * (x > 0.06) * (x < 0.14)  # a ridge
    h -= 0.002 * np.exp(-((x - 0.11) ** 2) / (2 * 0.002 ** 2)) * (y < 0.04) * (y > 0.01)  # a groove
    edge = np.clip(np.minimum.reduce([x, 0.15 - x, y, 0.1 - y]) / 0.008, 0, 1)
    return h * edge


def heightfield_solid(width: float, depth: float, thickness: float, height, spacing: float = SPACING) -> TriMesh:
    """A closed slab over [0, width] x [0, depth]: flat bottom at z = 0, top at thickness + height(x, y)."""
    nx, ny, nz = (max(2, int(round(v / spacing)) + 1) for v in (width, depth, thickness))
    xs, ys, zs = np.linspace(0, width, nx), np.linspace(0, depth, ny), np.linspace(0, 1, nz)
    parts = []
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    top = np.stack([gx, gy, thickness + height(gx, gy)], -1)
    parts.append(top)
    parts.append(np.stack([gx, gy, np.zeros_like(gx)], -1)[:, ::-1])  # bottom, reversed to face down
    # four walls: each a grid (along the edge) x (up), from z = 0 to the top's edge
    for edge in (top[:, 0], top[-1, :], top[::-1, -1], top[0, ::-1]):
        wall = edge[:, None, :] * np.array([1, 1, 0]) + zs[None, :, None] * (edge[:, None, :] * np.array([0, 0, 1]))
        parts.append(wall)
    return _weld(_grids(parts))


def _grid_faces(nu: int, nv: int, start: int) -> np.ndarray:
    i, j = np.meshgrid(np.arange(nu - 1), np.arange(nv - 1), indexing="ij")
    a = (start + i * nv + j).ravel()
    b, c, d = a + nv, a + nv + 1, a + 1
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def _grids(parts) -> TriMesh:
    """Grids of points (nu, nv, 3), each triangulated with normal du x dv."""
    verts, faces, n = [], [], 0
    for p in parts:
        nu, nv, _ = p.shape
        verts.append(p.reshape(-1, 3))
        faces.append(_grid_faces(nu, nv, n))
        n += nu * nv
    return TriMesh(np.concatenate(verts), np.concatenate(faces))


def _weld(m: TriMesh, tol: float = 1e-9) -> TriMesh:
    """Vertices at the same position (within tol) made one; degenerate faces dropped."""
    key = np.round(m.vertices / tol).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    f = inv.ravel()[m.faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    return TriMesh(m.vertices[first], f)


def relief_plaque(spacing: float = SPACING) -> TriMesh:
    """A plaque 0.15 x 0.10 x 0.012 m with a relief up to 6 mm high on its top."""
    return heightfield_solid(0.15, 0.10, 0.012, relief_height, spacing)


def shell_open(spacing: float = SPACING) -> TriMesh:
    """An open one-sided sheet 0.14 x 0.10 m, curved (a cylinder-like bend, 3 cm deep) with
    waves: a single range scan's surface, normals up (convex side down: a bowl-like sheet)."""
    w, d = 0.14, 0.10
    xs, ys = np.linspace(0, w, int(round(w / spacing)) + 1), np.linspace(0, d, int(round(d / spacing)) + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    z = 0.03 * ((gx - w / 2) / (w / 2)) ** 2 + 0.003 * np.sin(2 * np.pi * gx / 0.035) * np.sin(2 * np.pi * gy / 0.05)
    z += 0.01 * (gy / d)
    return _grids([np.stack([gx, gy, z], -1)])


def stepped_blocks() -> TriMesh:
    """Three boxes side by side and stacked (0.2 m long): no rotational symmetry, so registration
    is not ambiguous; each box's faces subdivided three times (vertices to evaluate backward on).
    The test object of registration, the worker processes and the self-calibration table."""
    import open3d as o3d
    parts = [((0.2, 0.12, 0.05), (0, 0, 0)), ((0.08, 0.12, 0.1), (0, 0, 0.05)), ((0.05, 0.04, 0.06), (0.15, 0.08, 0.05))]
    vs, fs, n = [], [], 0
    for size, corner in parts:
        b = o3d.geometry.TriangleMesh.create_box(*size).subdivide_midpoint(3)
        vs.append(np.asarray(b.vertices) + corner)
        fs.append(np.asarray(b.triangles) + n)
        n += len(vs[-1])
    return TriMesh(np.concatenate(vs), np.concatenate(fs))


OBJECTS = {
    "vase_revolution": vase_revolution,
    "vase_ribbed20": vase_ribbed,
    "vase_ribbed10_uneven": vase_ribbed_uneven,
    "vase_revolution_mark": vase_revolution_mark,
    "column_fluted12_knob": column_fluted_knob,
    "bar_lying": bar_lying,
    "relief_plaque": relief_plaque,
    "shell_open": shell_open,
}


def make(name: str) -> TriMesh:
    if name not in OBJECTS:
        from .errors import InputError
        raise InputError(f"unknown procedural object '{name}'; expected one of {', '.join(OBJECTS)}", None, "NAME")
    return OBJECTS[name]()
