"""One-light scenes against Cycles' Diffuse Direct bake of the same UVs (issue 3, slow: marked
cycles).

Each scene: a 2 x 2 m floor and a 0.5 m cube floating above it (so normals point along +-X,
+-Y, +-Z and the cube shadows the floor), one emitter, black world unless the world is the
emitter. baker bakes direct light only (bounces 0) at 16 texels per metre; Cycles bakes the
Diffuse pass (direct only, Color off) into the written LightmapUV layer. Checked over the
texels both treat the same way (`_cycles_ref.compared_texels`):

- bias: ratio of the sums - 1, within 2 %;
- spatial distribution: the floor in four rings of equal texel count around the light's foot
  (near -> far: the spot's centre, its blend band and outside, grazing angles of the low point
  light) and each cube face on its own, each within 3 % wherever it holds at least 2 % of the
  light (fainter regions are noise-dominated and say nothing about bias);
- the median per-texel relative difference, within 5 %.

Sample counts (256 / 256 per texel, HDRIs 128 / 128) put the noise of each check well below its
tolerance: measured biases are at most a few tenths of a percent (CYCLES_NOTES.md).
"""

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import baker  # noqa: E402
from baker.blender.cycles import bake_diffuse  # noqa: E402
from baker.errors import InputError  # noqa: E402

import _cycles_ref as C  # noqa: E402

pytestmark = [pytest.mark.blender, pytest.mark.cycles]

BIAS_TOL, REGION_TOL, MEDIAN_TOL, REGION_SHARE = 0.02, 0.03, 0.05, 0.02


def _point(**kw):
    return lambda: C.add_light(bpy, "POINT", kw.pop("loc", (0, 0, 1)), energy=100, **kw)


def _emitter(rotation):
    def build():
        bpy.ops.mesh.primitive_plane_add(size=0.4, location=(-0.3, 0.3, 0.6), rotation=rotation)
        bpy.context.object.name = "Lamp"
        bpy.context.object.data.materials.append(
            C.principled(bpy, "glow", (0, 0, 0), (1, 0.8, 0.6), 20.0))
    return build


def _world_colour():
    bpy.context.scene.world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.3, 0.5, 0.8, 1)


# name: (build, floor-ring centre (x, y), extra bake settings)
CASES = {
    "point_r0": (_point(shadow_soft_size=0.0), (0, 0), {}),
    "point_soft": (_point(loc=(0, 0, 0.6), shadow_soft_size=0.4), (0, 0), {}),
    "point_sphere": (_point(loc=(0, 0, 0.6), shadow_soft_size=0.4, use_soft_falloff=False), (0, 0), {}),
    # close and low: the floor's edge sees the light 10 degrees above its horizon
    "point_soft_grazing": (_point(loc=(0, 0, 0.25), shadow_soft_size=0.2), (0, 0), {}),
    "point_sphere_grazing": (_point(loc=(0, 0, 0.25), shadow_soft_size=0.2, use_soft_falloff=False),
                             (0, 0), {}),
    "spot_r0": (lambda: C.add_light(bpy, "SPOT", (0, 0, 1), energy=100, shadow_soft_size=0.0,
                                    spot_size=math.radians(70), spot_blend=0.5), (0, 0), {}),
    "spot_soft_radius": (lambda: C.add_light(bpy, "SPOT", (0, 0, 1), energy=100, shadow_soft_size=0.3,
                                             spot_size=math.radians(80), spot_blend=0.4), (0, 0), {}),
    "spot_tilted_sphere": (lambda: C.add_light(bpy, "SPOT", (0.2, 0, 1), rotation=(0, 0.3, 0),
                                               energy=100, shadow_soft_size=0.3, use_soft_falloff=False,
                                               spot_size=math.radians(80), spot_blend=0.4),
                           (0.5, 0), {}),
    "sun_angle0": (lambda: C.add_light(bpy, "SUN", (0, 0, 3), rotation=(0.5, 0, 0.3), energy=2,
                                       angle=0.0), (0, 0), {}),
    "sun_wide": (lambda: C.add_light(bpy, "SUN", (0, 0, 3), rotation=(0.5, 0, 0.3), energy=2,
                                     angle=math.radians(40)), (0, 0), {}),
    "area_square": (lambda: C.add_light(bpy, "AREA", (0, 0, 1), energy=100, shape="SQUARE", size=0.5),
                    (0, 0), {}),
    "area_rectangle_tilted": (lambda: C.add_light(bpy, "AREA", (0, 0, 0.8), rotation=(0.4, 0, 0.5),
                                                  energy=100, shape="RECTANGLE", size=0.8, size_y=0.3),
                              (0, 0), {}),
    "area_disk_tilted": (lambda: C.add_light(bpy, "AREA", (0, 0, 0.8), rotation=(0, 0.5, 0),
                                             energy=100, shape="DISK", size=0.7), (0, 0), {}),
    "area_ellipse_rotated": (lambda: C.add_light(bpy, "AREA", (-0.2, 0.1, 0.7), rotation=(0.3, -0.4, 1.0),
                                                 energy=100, shape="ELLIPSE", size=0.9, size_y=0.4),
                             (-0.2, 0.1), {}),
    # the floor sees the emissive quad's back (normal up) / front (normal down)
    "emissive_back": (_emitter((0.7, 0.3, 0.0)), (-0.3, 0.3), {}),
    "emissive_front": (_emitter((math.pi - 0.7, 0.3, 0.0)), (-0.3, 0.3), {}),
    "world_colour": (_world_colour, (0, 0), {}),
    "hdri": (lambda: C.hdri_world(bpy, "city.exr"), (0, 0), {"spp": 128}),
    "hdri_mapping_z": (lambda: C.hdri_world(bpy, "city.exr", rotation=(0.0, 0.0, 1.2)), (0, 0),
                       {"spp": 128}),
    "hdri_mapping_xyz": (lambda: C.hdri_world(bpy, "city.exr", rotation=(0.4, -0.3, 1.2)), (0, 0),
                         {"spp": 128}),
}


def bake_case(tmp_path, name):
    build, centre, opt = CASES[name]
    C.receiver(bpy)
    build()
    src = C.save(bpy, tmp_path / f"{name}.blend")
    spp = opt.get("spp", 256)
    res = baker.bake(src, out=tmp_path / "out", samples=spp, bounces=0, texels_per_unit=16, seed=0)
    ref = bake_diffuse(tmp_path / "out" / "lightmapped.blend", res.atlas.sizes, direct=True,
                       indirect=False, samples=spp, seed=1)
    return res, ref, centre


@pytest.mark.parametrize("name", list(CASES))
def test_one_light_matches_cycles(tmp_path, name):
    res, ref, centre = bake_case(tmp_path, name)
    ok = C.compared_texels(res)
    assert ok.sum() > 1500, ok.sum()
    b, c = C.texel_values(res, ref)
    assert c[ok].sum() > 0, "Cycles baked nothing"
    bias = b[ok].sum() / c[ok].sum() - 1
    regions = C.region_stats(res, ref, C.regions(res, centre))
    total = c[ok].sum()
    lit = ok & (c > 1e-3 * c[ok].max())
    median = float(np.median(np.abs(b[lit] / c[lit] - 1)))
    summary = " ".join(f"{k} {r:+.4f}" for k, (r, mb, mc, n) in regions.items()
                       if mc * n >= REGION_SHARE * total)
    print(f"\n{name}: bias {bias:+.4f} median |rel| {median:.4f} | {summary}")
    assert abs(bias) < BIAS_TOL, f"{name}: bias {bias:+.4f}"
    for k, (r, mb, mc, n) in regions.items():
        if mc * n >= REGION_SHARE * total:
            assert abs(r) < REGION_TOL, f"{name}: region {k} {r:+.4f} (baker {mb:.4g}, Cycles {mc:.4g}, {n} texels)"
        else:  # faint or dark: the same darkness in both, not light where Cycles has none
            assert mb * n < 2 * REGION_SHARE * total, f"{name}: region {k} lit in baker only"
    assert median < MEDIAN_TOL, f"{name}: median per-texel relative difference {median:.4f}"


def test_emitter_orientation_cases_face_as_described():
    """The emissive cases test both sides: the quad's normal points up in one, down in the other."""
    from mathutils import Euler, Vector

    up = (Euler((0.7, 0.3, 0.0), "XYZ").to_matrix() @ Vector((0, 0, 1))).z
    down = (Euler((math.pi - 0.7, 0.3, 0.0), "XYZ").to_matrix() @ Vector((0, 0, 1))).z
    assert up > 0.5 and down < -0.5


def test_area_spread_is_refused(tmp_path):
    """Spread < 180 degrees is not modelled: refused with a clear error, never baked wrong."""
    C.receiver(bpy, cube=False)
    C.add_light(bpy, "AREA", (0, 0, 0.8), energy=100, shape="SQUARE", size=0.5,
                spread=math.radians(60))
    src = C.save(bpy, tmp_path / "spread.blend")
    with pytest.raises(InputError) as e:
        baker.bake(src, out=tmp_path / "out", samples=4, bounces=0, texels_per_unit=8)
    assert e.value.code == "E-AREA-SPREAD" and "L_area" in str(e.value)


def test_texel_footprint_matches_cycles_at_a_hard_shadow_edge(tmp_path):
    """A texel averages what Cycles' bake averages (the central half of the texel square,
    `baker.raster.FOOTPRINT`): along the floating cube's hard sun shadow (angle 0, 48 texels
    per metre), the texels the edge crosses agree with Cycles to a few per cent of the lit
    level (measured 1.3 % RMS; a full-texel footprint gives 14 %)."""
    C.receiver(bpy)
    C.add_light(bpy, "SUN", (0, 0, 3), rotation=(0.5, 0, 0.3), energy=2, angle=0.0)
    src = C.save(bpy, tmp_path / "sun_edge.blend")
    res = baker.bake(src, out=tmp_path / "out", samples=256, bounces=0, texels_per_unit=48,
                     seed=0, denoise=False)
    ref = bake_diffuse(tmp_path / "out" / "lightmapped.blend", res.atlas.sizes, direct=True,
                       indirect=False, samples=512, seed=1)
    tx = res.texels[0]
    names = [o.name for o in res.scene.objects]
    floor = C.compared_texels(res) & (res.scene.tri_object[tx.triangle] == names.index("Floor"))
    b, c = C.texel_values(res, ref)
    lit = np.percentile(c[floor], 90)
    edge = floor & (((c > 0.02 * lit) & (c < 0.98 * lit)) | ((b > 0.02 * lit) & (b < 0.98 * lit)))
    assert edge.sum() > 40, edge.sum()
    rms = float(np.sqrt(np.mean((b[edge] - c[edge]) ** 2)) / lit)
    assert rms < 0.05, f"edge texels {rms:.3f} of the lit level off Cycles ({edge.sum()} texels)"
