"""Directional lightmaps against Cycles on a normal-mapped surface (docs/directional.md).

A 2 x 2 m plane whose material has a bumpy tangent-space normal map (an analytic height field,
written into a packed image), under a sun 35 degrees above the horizon and a uniform sky. Cycles
bakes its Diffuse pass (Direct + Indirect, Color off, the normal map applied) into baker's
LightmapUV, and its NORMAL pass (object = world space here) for the perturbed normal of every
texel. baker bakes the same file with ``directional=True`` (baker reads no normal maps: its
plain lightmap is the flat surface's E/pi). Per compared texel, E/pi is then shaded three ways:

- plain:       the plain lightmap (blind to the normal map)
- sh:          the L1 SH at Cycles' perturbed normal, Ramamoorthi-Hanrahan (`baker.sh.irradiance_l1`)
- rebalanced:  plain x E_L1(n') / E_L1(n) (luminance): the SH's change with the normal applied to
               the plain lightmap, exact where the normal map is flat (Unity's directional mode)

and each one's RMSE against Cycles, relative to Cycles' mean, is reported (Cycles' own noise,
estimated from two seeds, is subtracted in quadrature), with the closed form at Cycles' normals
(sun E max(n.s, 0)/pi + sky L (1 + n_z)/2) as the check that normals and reference agree.

    python scripts/check_directional.py [--samples N] [--cycles-samples N] [--texels-per-unit F]
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

import numpy as np

SUN_ELEVATION = math.radians(35.0)
SUN_AZIMUTH = math.radians(30.0)
SUN_STRENGTH = 3.0  # W/m^2
SKY = (0.25, 0.3, 0.4)
BUMPS = 3  # bumps across the plane
BUMP_SLOPE = 0.6  # largest slope of the height field (about 31 degrees of tilt)
IMAGE = 256  # normal map side


def sun_direction() -> np.ndarray:
    """Unit direction towards the sun (world, Z up)."""
    ce = math.cos(SUN_ELEVATION)
    return np.array([ce * math.cos(SUN_AZIMUTH), ce * math.sin(SUN_AZIMUTH), math.sin(SUN_ELEVATION)])


def normal_map(size: int = IMAGE) -> np.ndarray:
    """(size, size, 4) float32 RGBA tangent-space normal map (0.5 + 0.5 n) of the height field
    h(u, v) = a sin(2 pi k u) sin(2 pi k v), rows bottom-up as Blender stores pixels."""
    u = (np.arange(size) + 0.5) / size
    uu, vv = np.meshgrid(u, u)  # vv: the row (v), uu: the column (u)
    k = 2 * math.pi * BUMPS
    a = BUMP_SLOPE / k
    hu = a * k * np.cos(k * uu) * np.sin(k * vv)
    hv = a * k * np.sin(k * uu) * np.cos(k * vv)
    n = np.stack([-hu, -hv, np.ones_like(hu)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    rgba = np.concatenate([0.5 + 0.5 * n, np.ones(n.shape[:2] + (1,))], axis=-1)
    return rgba.astype(np.float32)


def make_blend(path: Path) -> Path:
    """The scene as a .blend (bpy): plane, normal-mapped grey Principled material, sun, sky."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.mesh.primitive_plane_add(size=2.0)
    plane = bpy.context.object
    plane.name = "Plane"
    img = bpy.data.images.new("bumps", IMAGE, IMAGE, alpha=True, float_buffer=True, is_data=True)
    img.colorspace_settings.name = "Non-Color"
    img.pixels.foreach_set(normal_map().ravel())
    img.pack()
    m = bpy.data.materials.new("bumpy")
    m.use_nodes = True
    nt = m.node_tree
    bsdf = nt.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (0.8, 0.8, 0.8, 1.0)
    bsdf.inputs["Roughness"].default_value = 1.0
    bsdf.inputs["Specular IOR Level"].default_value = 0.0
    uv = nt.nodes.new("ShaderNodeUVMap")
    uv.uv_map = "UVMap"
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    tex.interpolation = "Linear"
    nmap = nt.nodes.new("ShaderNodeNormalMap")
    nmap.space = "TANGENT"
    nmap.uv_map = "UVMap"
    nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
    nt.links.new(tex.outputs["Color"], nmap.inputs["Color"])
    nt.links.new(nmap.outputs["Normal"], bsdf.inputs["Normal"])
    plane.data.materials.append(m)
    sun = bpy.data.lights.new("Sun", "SUN")
    sun.energy = SUN_STRENGTH
    sun.angle = 0.0
    ob = bpy.data.objects.new("Sun", sun)
    s = sun_direction()
    # a sun shines along its local -Z: rotate +Z onto the direction towards it
    ob.rotation_mode = "QUATERNION"
    from mathutils import Vector

    ob.rotation_quaternion = Vector((0.0, 0.0, 1.0)).rotation_difference(Vector(tuple(s)))
    ob.location = (0.0, 0.0, 5.0)
    bpy.context.scene.collection.objects.link(ob)
    world = bpy.data.worlds.new("World")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (*SKY, 1.0)
    bpy.context.scene.world = world
    bpy.ops.wm.save_as_mainfile(filepath=str(path), compress=False)
    return path


def cycles_normals(blend: Path, size: tuple[int, int], samples: int = 16) -> np.ndarray:
    """(H, W, 3) float32 unit world normals of the plane, normal map applied: Cycles' NORMAL bake
    (object space = world space for the plane's identity transform) into LightmapUV."""
    from baker.blender.extract import open_blend, quiet_stdout
    from baker.blender.material_bake import _target

    bpy = open_blend(blend)
    w, h = size
    img = bpy.data.images.new("normals", w, h, alpha=False, float_buffer=True, is_data=True)
    img.colorspace_settings.name = "Non-Color"
    ob = bpy.data.objects["Plane"]
    _target(ob.material_slots[0].material, img)  # the bake writes into img
    sc = bpy.context.scene
    sc.render.engine = "CYCLES"
    sc.cycles.device = "CPU"
    sc.cycles.samples = samples
    sc.render.bake.margin = 0
    for o in bpy.context.view_layer.objects:
        o.select_set(False)
    ob.select_set(True)
    bpy.context.view_layer.objects.active = ob
    with quiet_stdout():
        bpy.ops.object.bake(type="NORMAL", normal_space="OBJECT", uv_layer="LightmapUV", margin=0,
                            use_clear=True, target="IMAGE_TEXTURES", use_selected_to_active=False)
    px = np.empty(w * h * 4, np.float32)
    img.pixels.foreach_get(px)
    n = px.reshape(h, w, 4)[::-1, :, :3] * 2.0 - 1.0
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)


def measure(work: Path, samples: int = 128, cycles_samples: int = 128, texels_per_unit: float = 16.0,
            seed: int = 0) -> dict:
    """Bake, render the references, compare (see the module docstring); the numbers as a dict."""
    import baker
    from baker import sh as SH
    from baker.blender.cycles import bake_diffuse
    from baker.color import LUMA
    from baker.integrators.path_bake import directional_sh
    from baker.validate import compared_texels

    work = Path(work)
    blend = make_blend(work / "bumpy.blend")
    res = baker.bake(blend, out=work / "bake", samples=samples, texels_per_unit=texels_per_unit,
                     directional=True, denoise=False, seams=False, seed=seed)
    tx = res.texels[0]
    size = (tx.width, tx.height)
    lightmapped = work / "bake" / "lightmapped.blend"
    seeds = [bake_diffuse(lightmapped, [size], samples=cycles_samples, seed=s)[0] for s in (seed, seed + 1)]
    normals = cycles_normals(lightmapped, size)
    ok = compared_texels(res.scene, tx, 0)[tx.valid]
    px = tx.pixel[tx.valid][ok]
    cyc = [c.reshape(-1, 3)[px].astype(np.float64) @ LUMA for c in seeds]
    ref = 0.5 * (cyc[0] + cyc[1])
    noise2 = np.mean((cyc[0] - cyc[1]) ** 2) / 4.0  # the variance of the two seeds' mean
    sh = directional_sh(res.films[0])[ok]
    plain = res.films[0].mean()[ok]
    n_flat = tx.normal[tx.valid][ok].astype(np.float64)
    n_map = normals.reshape(-1, 3)[px].astype(np.float64)
    shaded = SH.irradiance_l1(sh, n_map)
    flat = SH.irradiance_l1(sh, n_flat)
    ratio = np.where(flat @ LUMA > 0, (shaded @ LUMA) / np.where(flat @ LUMA > 0, flat @ LUMA, 1.0), 1.0)
    # the closed form at Cycles' normals (a check of the normals' axes and of the reference):
    # sun E max(n.s, 0) / pi, sky L (1 + n_z) / 2 (the part of n's hemisphere above the plane)
    sky = float(np.asarray(SKY) @ LUMA)
    closed = SUN_STRENGTH * np.maximum(n_map @ sun_direction(), 0.0) / math.pi + sky * (1.0 + n_map[:, 2]) / 2.0
    ways = {"plain": plain @ LUMA, "sh": shaded @ LUMA, "rebalanced": (plain @ LUMA) * ratio,
            "closed_form": closed}
    # what the L1 SH of these lights give at Cycles' normals, in closed form: baker's SH must
    # shade to it up to their noise (a check of the SH's axes, order and normalisation)
    l1_closed = SUN_STRENGTH * (0.25 + 0.5 * (n_map @ sun_direction())) / math.pi + sky * (1.0 + n_map[:, 2]) / 2.0
    mean = float(ref.mean())
    out = {"texels": int(ok.sum()), "cycles_mean": mean, "cycles_noise": math.sqrt(noise2) / mean,
           "tilt_deg": float(np.degrees(np.arccos(np.clip(n_map[:, 2], -1, 1))).mean())}
    for name, v in ways.items():
        mse = max(float(np.mean((v - ref) ** 2)) - noise2, 0.0)
        out[f"rmse_{name}"] = math.sqrt(mse) / mean
        out[f"bias_{name}"] = float(v.mean() / mean - 1.0)
    out["sh_vs_l1_closed_form"] = float(np.sqrt(np.mean((ways["sh"] - l1_closed) ** 2))) / mean
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--cycles-samples", type=int, default=256)
    ap.add_argument("--texels-per-unit", type=float, default=24.0)
    ap.add_argument("--work", type=Path, default=None, help="folder for the files (default: a temporary one)")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        r = measure(args.work or Path(tmp), args.samples, args.cycles_samples, args.texels_per_unit)
    print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in r.items()}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
