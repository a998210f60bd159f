"""Light leaks at interpenetrating boxes: sealed rooms built from overlapping wall, floor and
ceiling boxes in a black world. Their outside faces (and the faces of unlit rooms beside them)
must stay black, and inside the lit room the texels along a junction take the light of their
visible side (no dark line where a wall box runs into the floor box).

Every scene is built in code from oriented boxes; the geometry says where each texel's
footprint lies: inside a lit room's air (lit), buried in a box, or anywhere else (dark).

Run as a script for the numbers: ``python tests/test_leaks.py``.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from _scenes import mat4  # noqa: E402

import baker  # noqa: E402
from baker import raster  # noqa: E402
from baker.scene import Light, Material, from_objects  # noqa: E402

WHITE, RED, GREEN, GLOW = 0, 1, 2, 3
MATERIALS = [Material("white", (0.8, 0.8, 0.8)), Material("red", (0.8, 0.15, 0.1)),
             Material("green", (0.15, 0.7, 0.15)), Material("glow", (0, 0, 0), emission=(8, 8, 8))]


def rotation(axis, degrees) -> np.ndarray:
    """(3,3) float64 rotation about ``axis`` by ``degrees``."""
    a = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    t = np.radians(degrees)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(t) * K + (1 - np.cos(t)) * K @ K


@dataclass
class Box:
    """An oriented box: corners lo..hi in the room's frame, then rotated by R about the origin
    and moved by T (world = R @ local + T)."""

    lo: tuple
    hi: tuple
    material: int = WHITE

    def mesh(self, name, R, T):
        lo, hi = np.asarray(self.lo, np.float64), np.asarray(self.hi, np.float64)
        c = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], np.float64)
        p = (lo + c * (hi - lo)) @ R.T + T
        quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
        t = [[a, b, cc] for a, b, cc, d in quads] + [[a, cc, d] for a, b, cc, d in quads]
        return dict(name=name, positions=p, triangles=t, material=[self.material] * 12)


@dataclass
class Room:
    """A scene: solid boxes, the lit air (boxes of the room's frame where light may be), the
    lights, and the room frame (R, T)."""

    name: str
    solids: list
    lit_air: list
    R: np.ndarray = field(default_factory=lambda: np.eye(3))
    T: np.ndarray = field(default_factory=lambda: np.zeros(3))
    point: tuple | None = None  # a point light here (room frame), else an emissive quad
    glow: tuple | None = None  # (x0, x1, y0, y1, z) of a downward emissive quad (room frame)
    junction: bool = True  # measure the junction rows (rooms whose floor meets walls)

    def scene(self):
        meshes = [b.mesh(f"box{i}", self.R, self.T) for i, b in enumerate(self.solids)]
        lights = ()
        if self.point is not None:
            pw = self.R @ np.asarray(self.point, np.float64) + self.T
            lights = (Light("bulb", "POINT", (1, 1, 1), 60.0, mat4(pw), radius=0.02),)
        if self.glow is not None:
            x0, x1, y0, y1, z = self.glow
            p = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]]) @ self.R.T + self.T
            meshes.append(dict(name="glow", positions=p, triangles=[[0, 2, 1], [0, 3, 2]],
                               material=[GLOW, GLOW], bake=False))
        return from_objects(meshes, MATERIALS, lights=lights)

    def local(self, p):
        return (np.asarray(p, np.float64) - self.T) @ self.R

    def classify(self, p_world, own, tol=1e-3):
        """Per point (M,3) on the surface of box ``own`` (M,) int: 0 lit (in or on the lit air,
        not buried), 1 buried (inside another box grown by ``tol``; by default a millimetre:
        points on the line where two faces meet are buried or visible by rounding), 2 dark."""
        p = self.local(p_world)
        buried = np.zeros(len(p), bool)
        for i, b in enumerate(self.solids):
            inside = ((p > np.asarray(b.lo) - tol) & (p < np.asarray(b.hi) + tol)).all(-1)
            buried |= inside & (own != i)
        lit = np.zeros_like(buried)
        for lo, hi in self.lit_air:
            lit |= ((p >= np.asarray(lo) - 1e-4) & (p <= np.asarray(hi) + 1e-4)).all(-1)
        return np.where(buried, 1, np.where(lit, 0, 2))


def shell(ax, ay, h, t_wall, t_floor, t_ceil, sink=None, end_overlap=None, overhang=0.0,
          x0=0.0, colors=(RED, GREEN)):
    """Six boxes round the air [x0-ax, x0+ax] x [-ay, ay] x [0, h]: floor and ceiling boxes
    (``overhang`` beyond the walls' outer faces), walls ``t_wall`` thick running ``sink`` into
    the floor and ceiling boxes (default: through them), the y walls running
    ``end_overlap`` into the x walls (default: through them)."""
    tw = t_wall
    sink = max(t_floor, t_ceil) if sink is None else sink
    eo = tw if end_overlap is None else end_overlap
    e = tw + overhang
    return [
        Box((x0 - ax - e, -ay - e, -t_floor), (x0 + ax + e, ay + e, 0.0)),
        Box((x0 - ax - e, -ay - e, h), (x0 + ax + e, ay + e, h + t_ceil)),
        Box((x0 - ax - tw, -ay - tw, -sink), (x0 - ax, ay + tw, h + sink), colors[0]),
        Box((x0 + ax, -ay - tw, -sink), (x0 + ax + tw, ay + tw, h + sink), colors[1]),
        Box((x0 - ax - eo, -ay - tw, -sink), (x0 + ax + eo, -ay, h + sink)),
        Box((x0 - ax - eo, ay, -sink), (x0 + ax + eo, ay + tw, h + sink)),
    ]


def family() -> list[Room]:
    """The scenes: varied thicknesses (2-20 cm), overlap depths, orientations and lights."""
    rooms = []
    # thin walls through thin floor and ceiling, point light
    rooms.append(Room("thin_point", shell(0.8, 0.6, 1.0, 0.02, 0.02, 0.02),
                      [((-0.8, -0.6, 0), (0.8, 0.6, 1.0))], point=(0.1, 0.05, 0.6)))
    # rotated, mixed thicknesses, walls half sunk, y walls butting 1 cm into the x walls,
    # floor and ceiling overhanging; emissive quad under the ceiling
    R = rotation((1, 2, 3), 35)
    rooms.append(Room("rotated_glow", shell(0.7, 0.5, 0.9, 0.05, 0.2, 0.1, sink=0.04,
                                            end_overlap=0.01, overhang=0.15),
                      [((-0.7, -0.5, 0), (0.7, 0.5, 0.9))], R=R, T=np.array([0.3, -0.2, 1.0]),
                      glow=(-0.2, 0.2, -0.15, 0.15, 0.88)))
    # an inner partition (2 cm) running into floor and ceiling: only the left half is lit
    part = shell(0.8, 0.5, 1.0, 0.1, 0.05, 0.05, sink=0.03)
    part.append(Box((0.1, -0.5 - 0.05, -0.02), (0.12, 0.5 + 0.05, 1.02)))
    rooms.append(Room("partition", part, [((-0.8, -0.5, 0), (0.1, 0.5, 1.0))],
                      R=rotation((0, 0, 1), 20), point=(-0.4, 0.0, 0.6)))
    # two rooms sharing a 2 cm wall (the left one lit), their floor and ceiling boxes overlapping
    a = shell(0.5, 0.5, 0.9, 0.02, 0.03, 0.03, x0=-0.52)
    b = shell(0.5, 0.5, 0.9, 0.02, 0.03, 0.03, x0=0.5)
    b[2] = Box((-0.015, -0.52, -0.03), (-0.005, 0.52, 0.93))  # b's west wall inside a's east wall
    rooms.append(Room("two_rooms", a + b, [((-1.02, -0.5, 0), (-0.02, 0.5, 0.9))],
                      R=rotation((1, 0, 0.3), 10), point=(-0.5, 0.1, 0.5), junction=False))
    # a table standing on the floor and a block sunk into it, rotated about z; 20 cm walls
    tbl = shell(0.8, 0.7, 1.0, 0.2, 0.08, 0.08, sink=0.05, end_overlap=0.1)
    tbl.append(Box((-0.5, -0.3, 0.0), (-0.1, 0.1, 0.35)))
    tbl.append(Box((0.2, 0.1, -0.05), (0.5, 0.4, 0.2)))
    rooms.append(Room("table", tbl, [((-0.8, -0.7, 0), (0.8, 0.7, 1.0))],
                      R=rotation((0.2, 0.1, 1), 25), T=np.array([0, 0, 0.5]), point=(0, 0, 0.7)))
    return rooms


# ----------------------------------------------------------------------------- measuring

GRID = 5  # footprint points per side for classifying a texel


def texel_classes(room: Room, scene, atlas, tx):
    """Per texel: (black (N,) bool, lit (N,) bool, junction (N,) bool).

    A texel's full square (not only the jittered footprint: the leak guard may move a point
    anywhere in it) is sampled on a GRID x GRID grid, clamped into its triangle. black: no
    point lit and at least one dark (it should receive nothing); lit: every point lit;
    junction: lit points and buried points (it straddles an interpenetration)."""
    n = len(tx)
    g = (np.arange(GRID) + 0.5) / GRID
    gx, gy = np.meshgrid(g, g)
    jit = 0.5 + (np.c_[gx.ravel(), gy.ravel()] - 0.5) / raster.FOOTPRINT  # whole texel
    rows = np.repeat(np.arange(n), len(jit))
    pos, _, _ = raster.sample_points(scene, atlas, tx.take(rows), np.tile(jit, (n, 1)))
    c = room.classify(pos, np.asarray(scene.tri_object)[tx.triangle[rows]]).reshape(n, -1)
    lit_any, bur_any, dark_any = (c == 0).any(1), (c == 1).any(1), (c == 2).any(1)
    return (~lit_any & dark_any), (c == 0).all(1), lit_any & bur_any & ~dark_any


def measure(room: Room, **settings):
    """Bake ``room`` and return a dict: black texels, the share of them above 1 % of the lit
    mean, their mean over the lit mean, and the junction / next-row ratio per channel."""
    scene = room.scene()
    res = baker.bake(scene, write=False, **settings)
    out = dict(black=0, frac=0.0, mean=0.0, ratio=np.ones(3), n_junction=0)
    vals, cls = [], []
    for a, tx in enumerate(res.texels):
        img = res.lightmaps[a].reshape(-1, 3)
        vals.append(img[tx.pixel].astype(np.float64))
        cls.append(texel_classes(room, res.scene, res.atlas, tx) + (tx,))
    v = np.concatenate(vals)
    black = np.concatenate([c[0] for c in cls])
    lit = np.concatenate([c[1] for c in cls])
    junction = np.concatenate([c[2] for c in cls])
    lit_mean = v[lit].max(1).mean()
    bv = v[black].max(1)
    out.update(black=int(black.sum()), lit_mean=float(lit_mean),
               frac=float((bv > 0.01 * lit_mean).mean()), mean=float(bv.mean() / lit_mean),
               worst=float(bv.max() / lit_mean))
    if room.junction:
        # each junction texel against its row, extrapolated linearly from the next two rows in
        # (the light's own gradient towards a wall is not a leak)
        num, den = np.zeros(3), np.zeros(3)
        off = 0
        for tx, (_, lit_a, junc_a) in zip(res.texels, [c[:3] for c in cls]):
            W, H = tx.width, tx.height
            at = np.full(W * H, -1)
            at[tx.pixel] = np.arange(len(tx))
            for j in np.flatnonzero(junc_a):
                x, y = tx.pixel[j] % W, tx.pixel[j] // W
                for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                    if not (0 <= x + 2 * dx < W and 0 <= y + 2 * dy < H):
                        continue
                    r1, r2 = at[(y + dy) * W + x + dx], at[(y + 2 * dy) * W + x + 2 * dx]
                    if r1 < 0 or r2 < 0 or not (lit_a[r1] and lit_a[r2]):
                        continue
                    if (tx.geo_normal[[r1, r2]] @ tx.geo_normal[j] < 0.999).any():
                        continue
                    num += v[off + j]
                    den += 2 * v[off + r1] - v[off + r2]
            off += len(tx)
        out.update(ratio=num / np.maximum(den, 1e-30), n_junction=int(junction.sum()))
    return out, res


SETTINGS = dict(texels_per_unit=12, samples=32)  # 7-8 cm texels: wider than most walls
ROOMS = {r.name: r for r in family()}


@pytest.fixture(scope="module", params=[False, True], ids=["raw", "denoised"])
def denoise(request):
    return request.param


@pytest.mark.parametrize("name", list(ROOMS))
def test_no_light_beyond_the_walls(name, denoise):
    """Outside faces, unlit rooms and buried-and-outside texels stay black: at most 1 % of
    them above 1 % of the lit mean, their mean below 0.1 % of it; junction texels in the lit
    room within 8 % of their rows extrapolated from the next two rows, in every channel
    (measured: 0.96-1.04)."""
    m, _ = measure(ROOMS[name], denoise=denoise, **SETTINGS)
    assert m["black"] > 1000
    assert m["frac"] <= 0.01 and m["mean"] < 1e-3, m
    if ROOMS[name].junction:
        assert m["n_junction"] > 100
        assert np.all(np.abs(m["ratio"] - 1) < 0.08), m["ratio"]


def test_guard_moves_stay_on_the_texels_own_surface():
    """A floor texel whose footprint lies under a shared wall (centre clamped onto the floor
    box's edge) is not moved off its face onto the lit room's coplanar floor beyond it."""
    from baker.accel import Accel
    from baker.charts import build_atlas

    room = ROOMS["two_rooms"]
    scene = room.scene()
    atlas = build_atlas(scene, texels_per_unit=12, cache_dir=None)
    scene = scene.with_lightmap_uvs(atlas.uvs, atlas.object_atlas)
    tx = raster.rasterize(scene, atlas, 0)
    accel = Accel(scene.positions, scene.triangles)
    g = raster.leak_guard(scene, accel, tx)
    accel.close()
    black, _, _ = texel_classes(room, scene, atlas, tx)
    (lo, hi), = room.lit_air
    p = room.local(g.position)
    in_lit_room = ((p > np.asarray(lo) - 1e-4) & (p < np.asarray(hi) + 1e-4)).all(1)
    assert black.sum() > 1000
    assert not (black & g.valid & in_lit_room).any()  # no black texel's point in the lit room


def test_jitter_covers_only_the_visible_footprint():
    """Floor texels whose centre is in sight but whose footprint runs under a box standing on
    the floor get their jittered points from the visible part only (uniformly over it)."""
    from _meshes import box, quad, scene_from_parts
    from baker.accel import Accel
    from baker.charts import build_atlas

    floor = quad("floor", [[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]])
    scene = scene_from_parts([floor, box("box", [-0.25, -0.25, -0.1], [0.25, 0.25, 0.5])],
                             bake=[True, False])
    atlas = build_atlas(scene, texels_per_unit=13, cache_dir=None)
    scene = scene.with_lightmap_uvs(atlas.uvs, atlas.object_atlas)
    tx = raster.rasterize(scene, atlas, 0)
    accel = Accel(scene.positions, scene.triangles)
    g = raster.leak_guard(scene, accel, tx)
    rng = np.random.default_rng(5)
    r = np.repeat(np.flatnonzero(g.valid & ~g.moved), 64)
    jit = rng.random((len(r), 2))
    def under(p):
        return (np.abs(p[:, :2]) < 0.25 - 1e-3).all(1)

    plain = under(raster.sample_points(scene, atlas, g.take(r), jit)[0])
    pos, _, _ = raster.TexelJitter(scene, atlas, accel.geo_normals, accel.extent).points(g, r, jit)
    accel.close()
    straddle = np.isin(r, r[plain])  # centre in sight, part of the footprint under the box
    assert straddle.sum() > 20 * 64 and plain[straddle].mean() > 0.1
    assert under(pos[straddle]).mean() < 0.002
    # the remap is uniform over the visible cells
    rng = np.random.default_rng(5)
    jit = rng.random((20000, 2))
    full = raster.visible_jitter(jit, np.full(len(jit), raster.FULL_FOOTPRINT, np.uint16))
    assert np.allclose(full.mean(0), 0.5, atol=0.01) and ((full >= 0) & (full < 1)).all()
    mask = np.full(len(jit), 0b0000000000110011, np.uint16)  # cells (0,0),(1,0),(0,1),(1,1)
    q = raster.visible_jitter(jit, mask)
    assert (q < 0.5).all() and abs(q.mean() - 0.25) < 0.01


def test_denoiser_keeps_unlit_texels_black():
    """The filter may not carry a room's light into the part of its floor and ceiling boxes
    that sticks out beyond the walls (one chart, lit inside, unlit outside)."""
    m, res = measure(ROOMS["rotated_glow"], denoise=True, **SETTINGS)
    assert m["frac"] == 0.0 and m["mean"] == 0.0


if __name__ == "__main__":
    import time

    for room in family():
        for dn in (False, True):
            t0 = time.perf_counter()
            m, _ = measure(room, denoise=dn, **SETTINGS)
            print(f"{room.name:14s} denoise={dn!s:5s} black={m['black']:5d} "
                  f">1%={100 * m['frac']:6.2f}% mean={100 * m['mean']:7.3f}% worst={m['worst']:6.3f} "
                  f"junction={m['n_junction']:4d} ratio={np.round(m['ratio'], 3)} "
                  f"({time.perf_counter() - t0:.1f}s)", flush=True)
