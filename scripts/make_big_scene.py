"""Large reproducible scenes for baker: a single-object building, an interior, a city block.

    python scripts/make_big_scene.py building [--triangles N] [--materials M] [--seed S]
                                     [--out FILE.npz] [--obj FILE.obj]
    python scripts/make_big_scene.py city     [--triangles N] [--seed S] [--out FILE.npz]
                                     [--obj FILE.obj]

``building``: one mesh object (like an architectural model exported as one piece): a
120 m x 40 m block of storeys, each with a floor slab, facade panels with window frames and
mullions (long thin faces), railings of thin cylinders, stairs, bolts a few millimetres across
(tiny faces beside 120 m slabs), ``M`` materials, and a few zero-area faces (collinear and
repeated corners, which Blender accepts). ``city``: hundreds of objects on a city block:
buildings, street furniture and an interior of furniture, most of them *instances*: objects
that share one mesh (``ObjectInfo.mesh_key``) placed by a rotation, a uniform scale and a
translation; with a sun, a sky colour and a few point lights. Either scene's size follows
``--triangles`` (100k to 1M; the default bake packs the city into several 2048^2 atlases at
``--texels-per-unit``).

Everything is numpy and reproducible from ``--seed`` (same seed, same bytes). ``--out`` writes a
``.npz`` scene bundle (`baker.scene.save`, bakeable with ``baker bake FILE.npz``); ``--obj``
also writes the geometry as a Wavefront OBJ (one ``o`` per object, ``usemtl`` per material,
two-vertex ``f`` lines where ``--obj-lines`` asks for them, as some exporters write loose edges).
The functions (`building`, `city`, `boxes`, `cylinders`) are importable: tests build their
meshes with them.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from baker.scene import Camera, Light, Material, Scene, World, from_objects, save  # noqa: E402

# ----------------------------------------------------------------------------- primitives

_BOX_TRIS = np.array([[0, 2, 1], [0, 3, 2], [4, 5, 6], [4, 6, 7], [0, 1, 5], [0, 5, 4],
                      [1, 2, 6], [1, 6, 5], [2, 3, 7], [2, 7, 6], [3, 0, 4], [3, 4, 7]], np.int64)
_BOX_CORNERS = np.array([[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
                         [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]], np.float64) * 0.5


def boxes(centres, sizes, yaw=None) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned (or turned by ``yaw`` radians about +Z) boxes, 8 vertices and 12
    outward triangles each. centres, sizes: (N,3) -> positions (8N,3) float64, triangles
    (12N,3) int64."""
    c = np.asarray(centres, np.float64).reshape(-1, 3)
    s = np.asarray(sizes, np.float64).reshape(-1, 3)
    local = _BOX_CORNERS[None] * s[:, None]
    if yaw is not None:
        cy, sy = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        x, y = local[..., 0] * cy - local[..., 1] * sy, local[..., 0] * sy + local[..., 1] * cy
        local = np.stack([x, y, local[..., 2]], -1)
    p = (local + c[:, None]).reshape(-1, 3)
    t = (_BOX_TRIS[None] + 8 * np.arange(len(c))[:, None, None]).reshape(-1, 3)
    return p, t


def cylinders(p0, p1, radius, sides: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Closed cylinders from p0 to p1 (N,3) of ``radius`` (N,): 2*sides vertices and
    4*sides - 4 triangles each (long thin side faces when the cylinder is long and thin)."""
    p0 = np.asarray(p0, np.float64).reshape(-1, 3)
    p1 = np.asarray(p1, np.float64).reshape(-1, 3)
    r = np.broadcast_to(np.asarray(radius, np.float64), (len(p0),))
    d = p1 - p0
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    a = np.where(np.abs(d[:, 2:3]) < 0.9, [[0, 0, 1.0]], [[1.0, 0, 0]])
    u = np.cross(d, a)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(d, u)
    ang = 2 * np.pi * np.arange(sides) / sides
    ring = np.cos(ang)[None, :, None] * u[:, None] + np.sin(ang)[None, :, None] * v[:, None]
    ring = ring * r[:, None, None]
    p = np.concatenate([p0[:, None] + ring, p1[:, None] + ring], 1).reshape(-1, 3)
    k = np.arange(sides)
    k1 = (k + 1) % sides
    side = np.concatenate([np.stack([k, k1, sides + k1], 1), np.stack([k, sides + k1, sides + k], 1)])
    fan = np.arange(1, sides - 1)
    caps = np.concatenate([np.stack([np.zeros_like(fan), fan + 1, fan], 1),
                           np.stack([np.full_like(fan, sides), sides + fan, sides + fan + 1], 1)])
    one = np.concatenate([side, caps])
    t = (one[None] + 2 * sides * np.arange(len(p0))[:, None, None]).reshape(-1, 3)
    return p, t


class _Mesh:
    """Accumulates parts: positions, triangles, material ids."""

    def __init__(self):
        self.p, self.t, self.m, self.n = [], [], [], 0

    def add(self, pt, mats):
        p, t = pt
        self.p.append(p)
        self.t.append(t + self.n)
        self.m.append(np.broadcast_to(np.asarray(mats, np.int32).repeat(len(t) // max(np.size(mats), 1))
                                      if np.size(mats) > 1 else np.asarray(mats, np.int32), (len(t),)))
        self.n += len(p)

    def arrays(self):
        if not self.p:
            return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int32)
        return np.concatenate(self.p), np.concatenate(self.t), np.concatenate(self.m).astype(np.int32)


# ----------------------------------------------------------------------------- building

def building(triangles: int = 125_000, materials: int = 80, seed: int = 0, extent: float = 120.0,
             degenerate: int = 40):
    """One mesh of about ``triangles`` triangles: a building ``extent`` m long.

    Returns (positions (V,3) float64, triangles (T,3) int64, material (T,) int32 in
    [0, materials)). Storeys are added until the count is reached; each storey is a slab,
    facade panels with windows (frames and mullions 5 cm thick, up to 2.4 m long), a railing
    of 2 cm cylinders, stairs and bolts 3-6 mm across. ``degenerate`` zero-area faces
    (collinear corners, a repeated corner) are appended."""
    rng = np.random.default_rng(seed)
    W, D, Hs = float(extent), float(extent) / 3.0, 3.5
    mesh = _Mesh()
    mat = lambda n: rng.integers(0, materials, n)  # noqa: E731
    per_storey_est = None
    z = 0.0
    storey = 0
    while True:
        n0 = sum(len(t) for t in mesh.t)
        if per_storey_est is not None and n0 + per_storey_est > triangles:
            break
        # slab
        mesh.add(boxes([[W / 2, D / 2, z]], [[W, D, 0.3]]), mat(1))
        # facade panels along both long sides, windows on a 2.5 m grid
        nx = int(W / 2.5)
        xs = (np.arange(nx) + 0.5) * 2.5
        for yf, sgn in ((0.0, 1), (D, -1)):
            # panel piers between windows
            mesh.add(boxes(np.c_[xs - 1.2, np.full(nx, yf), np.full(nx, z + Hs / 2)],
                           np.tile([0.1, 0.25, Hs - 0.3], (nx, 1))), mat(1))
            # sill and head (long thin boxes)
            for zz in (z + 0.9, z + Hs - 0.4):
                mesh.add(boxes(np.c_[xs, np.full(nx, yf), np.full(nx, zz)],
                               np.tile([2.3, 0.25, 0.05], (nx, 1))), mat(1))
            # frames: 4 members 5 cm x 5 cm per window, a mullion, a glass pane 1 cm thick
            fx = np.repeat(xs, 2) + np.tile([-1.1, 1.1], nx)
            mesh.add(boxes(np.c_[fx, np.full(2 * nx, yf + sgn * 0.05), np.full(2 * nx, z + 0.95 + 1.05)],
                           np.tile([0.05, 0.05, 2.1], (2 * nx, 1))), mat(1))
            mesh.add(boxes(np.c_[xs, np.full(nx, yf + sgn * 0.05), np.full(nx, z + 2.0)],
                           np.tile([0.03, 0.04, 2.1], (nx, 1))), mat(1))
            mesh.add(boxes(np.c_[xs, np.full(nx, yf + sgn * 0.06), np.full(nx, z + 2.0)],
                           np.tile([2.2, 0.01, 2.1], (nx, 1))), mat(1))
        # railing: posts and a rail of thin cylinders along the front, every 1.2 m
        npost = int(W / 1.2)
        px = (np.arange(npost) + 0.5) * 1.2
        base = np.c_[px, np.full(npost, -0.4), np.full(npost, z + 0.15)]
        mesh.add(cylinders(base, base + [0, 0, 1.0], 0.02, 6), mat(1))
        mesh.add(cylinders([[0.3, -0.4, z + 1.15]], [[W - 0.3, -0.4, z + 1.15]], 0.025, 8), mat(1))
        mesh.add(cylinders(np.c_[px[:-1], np.full(npost - 1, -0.4), np.full(npost - 1, z + 0.6)],
                           np.c_[px[1:], np.full(npost - 1, -0.4), np.full(npost - 1, z + 0.6)], 0.008, 6), mat(1))
        # stairs: 20 steps
        k = np.arange(20)
        mesh.add(boxes(np.c_[np.full(20, W * 0.8), D * 0.3 + k * 0.28, z + 0.15 + (k + 0.5) * 0.175],
                       np.tile([1.2, 0.28, 0.175], (20, 1))), mat(1))
        # bolts: tiny boxes on the railing posts and frames
        nb = 3 * npost
        bp = np.repeat(base, 3, 0) + np.c_[rng.uniform(-0.03, 0.03, nb), np.full(nb, -0.025),
                                           rng.uniform(0.1, 0.9, nb)]
        mesh.add(boxes(bp, rng.uniform(0.003, 0.006, (nb, 3))), mat(1))
        # engraved marks and screw slots: boxes 0.4-1.5 mm across (faces of ~1e-7 m^2: the
        # size of float32's epsilon, beside 120 m slabs)
        nm = npost
        mp = np.repeat(base, 1, 0) + np.c_[np.zeros(nm), np.full(nm, -0.021), rng.uniform(0.2, 0.8, nm)]
        mesh.add(boxes(mp, rng.uniform(0.0004, 0.0015, (nm, 3))), mat(1))
        # slivers: a wall strip triangulated through a vertex 1 um off its long edge
        ns = nx
        a0 = np.c_[xs - 1.0, np.full(ns, D + 0.2), np.full(ns, z + 0.3)]
        a1 = a0 + [2.0, 0, 0]
        a2 = a0 + [1.0, 0, 1e-6]
        a3 = a0 + [1.0, 0, 0.5]
        sp = np.stack([a0, a1, a2, a3], 1).reshape(-1, 3)
        st = (np.array([[0, 2, 1], [0, 3, 2], [2, 3, 1]]) + 4 * np.arange(ns)[:, None, None]).reshape(-1, 3)
        mesh.add((sp, st), mat(1))
        # columns inside
        cx, cy = np.meshgrid(np.arange(6, W, 8.0), np.arange(6, D, 8.0))
        cc = np.c_[cx.ravel(), cy.ravel()]
        mesh.add(cylinders(np.c_[cc, np.full(len(cc), z + 0.15)], np.c_[cc, np.full(len(cc), z + Hs - 0.15)],
                           0.25, 16), mat(1))
        n1 = sum(len(t) for t in mesh.t)
        per_storey_est = n1 - n0
        z += Hs
        storey += 1
    # roof
    mesh.add(boxes([[W / 2, D / 2, z]], [[W, D, 0.3]]), mat(1))
    p, t, m = mesh.arrays()
    # pad with small furniture-like boxes up to the count
    left = triangles - len(t) - degenerate
    if left >= 12:
        n = left // 12
        c = np.c_[rng.uniform(2, W - 2, n), rng.uniform(2, D - 2, n),
                  rng.integers(0, storey, n) * Hs + 0.15 + 0.4]
        bp, bt = boxes(c, rng.uniform(0.05, 0.8, (n, 3)), rng.uniform(0, np.pi, n))
        t = np.concatenate([t, bt + len(p)])
        p = np.concatenate([p, bp])
        m = np.concatenate([m, rng.integers(0, materials, len(bt)).astype(np.int32)])
    if degenerate > 0:  # zero-area faces: a repeated corner, collinear corners
        a = rng.integers(0, len(p), degenerate)
        b = (a + 1) % len(p)
        mid = 0.5 * (p[a] + p[b])
        t = np.concatenate([t, np.c_[a[: degenerate // 2], a[: degenerate // 2], b[: degenerate // 2]]])
        k = degenerate - degenerate // 2
        t = np.concatenate([t, np.c_[a[-k:], b[-k:], len(p) + np.arange(k)]])
        p = np.concatenate([p, mid[-k:]])
        m = np.concatenate([m, rng.integers(0, materials, degenerate).astype(np.int32)])
    return p, t, m


def _materials(n: int, seed: int) -> list[Material]:
    rng = np.random.default_rng(seed + 1000)
    return [Material(f"mat{k:02d}", tuple(float(x) for x in rng.uniform(0.2, 0.85, 3))) for k in range(n)]


def _sun_and_sky(extent: float) -> tuple[tuple[Light, ...], World]:
    el, az = np.radians(40.0), np.radians(30.0)
    d = -np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])  # light travels along d
    z = -d
    x = np.cross([0, 0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = x, y, z
    m[:3, 3] = z * extent
    sun = Light("Sun", "SUN", (1.0, 0.95, 0.9), 3.0, tuple(map(tuple, m)), angle=np.radians(0.5))
    return (sun,), World((0.4, 0.5, 0.7), 0.5)


def _camera(target, eye, res=(640, 360)) -> Camera:
    f = np.asarray(target, float) - np.asarray(eye, float)
    f /= np.linalg.norm(f)
    x = np.cross(f, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, -f, eye
    return Camera("Camera", tuple(map(tuple, m)), np.radians(60), res)


def building_scene(triangles: int = 125_000, materials: int = 80, seed: int = 0) -> Scene:
    """`building` as a Scene of one object, with a ground slab (not baked), a sun and a sky."""
    p, t, m = building(triangles, materials, seed)
    mats = _materials(materials, seed)
    gp, gt = boxes([[60, 20, -0.2]], [[300, 200, 0.1]])
    meshes = [{"name": "Building", "positions": p, "triangles": t, "material": m},
              {"name": "Ground", "positions": gp, "triangles": gt, "material": np.zeros(len(gt), np.int32),
               "bake": False}]
    lights, world = _sun_and_sky(150.0)
    return from_objects(meshes, mats, lights=lights, world=world,
                        cameras=(_camera([60, 20, 10], [-40, -80, 40]),), source="make_big_scene:building")


# ----------------------------------------------------------------------------- city block

def _prototypes(rng) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Local meshes (origin at the base centre) of the furniture and street props."""
    protos = {}
    # chair: seat, back, 4 legs
    protos["chair"] = _merge([boxes([[0, 0, 0.45], [0, 0.22, 0.75]], [[0.45, 0.45, 0.04], [0.45, 0.03, 0.55]]),
                              cylinders([[x, y, 0] for x in (-0.2, 0.2) for y in (-0.2, 0.2)],
                                        [[x, y, 0.43] for x in (-0.2, 0.2) for y in (-0.2, 0.2)], 0.015, 6)])
    protos["table"] = _merge([boxes([[0, 0, 0.74]], [[1.6, 0.9, 0.04]]),
                              cylinders([[x, y, 0] for x in (-0.75, 0.75) for y in (-0.4, 0.4)],
                                        [[x, y, 0.72] for x in (-0.75, 0.75) for y in (-0.4, 0.4)], 0.03, 8)])
    protos["shelf"] = boxes([[0, 0, 0.01 + 0.4 * k] for k in range(5)] + [[-0.49, 0, 0.9], [0.49, 0, 0.9]],
                            [[1.0, 0.35, 0.02]] * 5 + [[0.02, 0.35, 1.8]] * 2)
    protos["lamp"] = _merge([cylinders([[0, 0, 0]], [[0, 0, 4.0]], 0.06, 12),
                             boxes([[0.3, 0, 4.0]], [[0.7, 0.15, 0.08]])])
    protos["bench"] = boxes([[0, 0, 0.45], [0, 0.25, 0.7], [-0.8, 0, 0.22], [0.8, 0, 0.22]],
                            [[1.8, 0.45, 0.05], [1.8, 0.04, 0.4], [0.06, 0.45, 0.44], [0.06, 0.45, 0.44]])
    protos["tree"] = _merge([cylinders([[0, 0, 0]], [[0, 0, 2.5]], 0.15, 12),
                             _sphere([0, 0, 3.5], 1.3, 16, 24)])
    protos["car"] = boxes([[0, 0, 0.6], [0, 0, 1.2]], [[4.2, 1.8, 0.8], [2.2, 1.6, 0.6]])
    return protos


def _sphere(c, r, nlat, nlon):
    th = np.linspace(0, np.pi, nlat + 1)[1:-1]
    ph = 2 * np.pi * np.arange(nlon) / nlon
    v = np.stack(np.meshgrid(th, ph, indexing="ij"), -1).reshape(-1, 2)
    p = np.c_[np.sin(v[:, 0]) * np.cos(v[:, 1]), np.sin(v[:, 0]) * np.sin(v[:, 1]), np.cos(v[:, 0])]
    p = np.concatenate([p, [[0, 0, 1.0], [0, 0, -1.0]]]) * r + c
    top, bot = len(p) - 2, len(p) - 1
    tris = []
    for i in range(nlat - 2):
        for j in range(nlon):
            a, b = i * nlon + j, i * nlon + (j + 1) % nlon
            c_, d = a + nlon, b + nlon
            tris += [[a, c_, b], [b, c_, d]]
    for j in range(nlon):
        tris.append([top, j, (j + 1) % nlon])
        k = (nlat - 2) * nlon
        tris.append([bot, k + (j + 1) % nlon, k + j])
    return p, np.array(tris, np.int64)


def _merge(parts):
    ps, ts, n = [], [], 0
    for p, t in parts:
        ps.append(p)
        ts.append(t + n)
        n += len(p)
    return np.concatenate(ps), np.concatenate(ts)


def _place(p, yaw, scale, offset):
    c, s = np.cos(yaw), np.sin(yaw)
    r = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    return (p @ r.T) * scale + offset


def city(triangles: int = 300_000, seed: int = 0, materials: int = 24) -> Scene:
    """A city block of about ``triangles`` triangles: buildings (each its own mesh, windows as
    boxes), a road grid, hundreds of instanced props (benches, lamps, trees, cars) outside and
    an interior of instanced furniture in the ground floor of every building. Instances share
    ``mesh_key`` and differ by a yaw, a uniform scale (0.8-1.25) and a translation."""
    rng = np.random.default_rng(seed)
    protos = _prototypes(rng)
    mats = _materials(materials, seed)
    meshes = []
    # ground and roads (baked)
    gp, gt = boxes([[0, 0, -0.1]], [[220, 220, 0.2]])
    meshes.append({"name": "Ground", "positions": gp, "triangles": gt, "material": np.zeros(12, np.int32)})
    # how many buildings: each ~ 2k-6k triangles of windows
    n_side = 4
    lot = 50.0
    props_budget = triangles * 0.45
    bidx = 0
    for i in range(n_side):
        for j in range(n_side):
            x0, y0 = -100 + i * lot + 5, -100 + j * lot + 5
            w, d = rng.uniform(20, 35), rng.uniform(20, 35)
            floors = int(rng.integers(3, 12))
            parts = [boxes([[x0 + w / 2, y0 + d / 2, floors * 1.75]], [[w, d, floors * 3.5]])]
            # windows: thin boxes on the facades
            # windows: thin boxes on the two long facades, half the triangles over 16 buildings
            nx = max(1, int(triangles * 0.5 / (n_side * n_side) / 12 / 2 / floors))
            xs = x0 + (np.arange(nx) + 0.5) * w / nx
            zs = (np.arange(floors) + 0.5) * 3.5
            X, Z = np.meshgrid(xs, zs)
            n = X.size
            for yf in (y0 - 0.05, y0 + d + 0.05):
                parts.append(boxes(np.c_[X.ravel(), np.full(n, yf), Z.ravel()],
                                   np.tile([w / nx * 0.6, 0.1, 1.6], (n, 1))))
            p, t = _merge(parts)
            meshes.append({"name": f"Building.{bidx:03d}", "positions": p, "triangles": t,
                           "material": rng.integers(0, materials, len(t)).astype(np.int32)})
            bidx += 1
    # instanced props
    kinds = ["chair", "table", "shelf", "lamp", "bench", "tree", "car"]
    ntri = {k: len(protos[k][1]) for k in kinds}
    weights = np.array([6, 2, 1, 1, 1, 1, 1], float)
    mean_tri = float((weights / weights.sum()) @ np.array([ntri[k] for k in kinds]))
    n_props = max(200, int(props_budget / mean_tri))
    choice = rng.choice(len(kinds), n_props, p=weights / weights.sum())
    counts = {}
    for k in choice:
        kind = kinds[k]
        p0, t0 = protos[kind]
        counts[kind] = counts.get(kind, 0) + 1
        yaw = float(rng.uniform(0, 2 * np.pi))
        scale = float(rng.uniform(0.8, 1.25))
        off = np.array([rng.uniform(-105, 105), rng.uniform(-105, 105), 0.0])
        meshes.append({"name": f"{kind}.{counts[kind]:04d}", "positions": _place(p0, yaw, scale, off),
                       "triangles": t0, "material": np.full(len(t0), kinds.index(kind) % materials, np.int32),
                       "mesh_key": kind})
    lights, world = _sun_and_sky(250.0)
    sc = from_objects(meshes, mats, lights=lights, world=world,
                      cameras=(_camera([0, 0, 5], [-120, -140, 60]),), source="make_big_scene:city")
    return with_mesh_keys(sc, [m.get("mesh_key", "") for m in meshes])


def with_mesh_keys(scene: Scene, keys) -> Scene:
    """The scene with ``ObjectInfo.mesh_key`` set per object (``keys``: one str per object)."""
    from dataclasses import replace

    return replace(scene, objects=tuple(replace(o, mesh_key=k) for o, k in zip(scene.objects, keys)))


# ----------------------------------------------------------------------------- writing

def write_obj(scene: Scene, path: Path, lines: int = 0, seed: int = 0) -> None:
    """The scene's geometry as OBJ (one ``o`` per object, ``usemtl`` runs), plus ``lines``
    two-vertex ``f`` lines (loose edges, as some exporters write them)."""
    rng = np.random.default_rng(seed)
    path = Path(path)
    mtl = path.with_suffix(".mtl")
    with open(mtl, "w") as f:
        for m in scene.materials:
            f.write(f"newmtl {m.name}\nKd {m.base_color[0]:.4f} {m.base_color[1]:.4f} {m.base_color[2]:.4f}\n")
    with open(path, "w") as f:
        f.write(f"mtllib {mtl.name}\n")
        np.savetxt(f, scene.positions, fmt="v %.6f %.6f %.6f")
        for i, o in enumerate(scene.objects):
            f.write(f"o {o.name}\n")
            sl = scene.object_triangles(i)
            tm = scene.tri_material[sl]
            tris = scene.triangles[sl] + 1
            cuts = np.flatnonzero(np.diff(tm)) + 1
            for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(tm)]):
                f.write(f"usemtl {scene.materials[tm[a]].name}\n")
                np.savetxt(f, tris[a:b], fmt="f %d %d %d")
        if lines:
            e = rng.integers(1, len(scene.positions) + 1, (lines, 2))
            np.savetxt(f, e, fmt="f %d %d")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("kind", choices=("building", "city"))
    ap.add_argument("--triangles", type=int, default=None, help="about this many (building 125k, city 300k)")
    ap.add_argument("--materials", type=int, default=80, help="building: material count (80)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="write a .npz scene bundle")
    ap.add_argument("--obj", type=Path, default=None, help="write a Wavefront OBJ (+ .mtl)")
    ap.add_argument("--obj-lines", type=int, default=0, help="two-vertex faces to add to the OBJ")
    a = ap.parse_args(argv)
    if a.kind == "building":
        sc = building_scene(a.triangles or 125_000, a.materials, a.seed)
    else:
        sc = city(a.triangles or 300_000, a.seed)
    print(f"{a.kind}: {sc.num_triangles} triangles, {len(sc.objects)} objects, "
          f"{len({o.mesh_key for o in sc.objects if getattr(o, 'mesh_key', '')})} shared meshes, "
          f"{len(sc.materials)} materials")
    if a.out:
        save(sc, a.out)
        print(f"wrote {a.out}")
    if a.obj:
        write_obj(sc, a.obj, a.obj_lines, a.seed)
        print(f"wrote {a.obj}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
