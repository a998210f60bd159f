"""Materials as Cycles sees them: Principled and the other shaders read into `Material`
exactly, alpha cut-outs, the Cycles fallback (`baker.blender.material_bake`) for node trees
baker cannot read, and the Cycles reference keeping the real materials."""

import math

import numpy as np
import pytest

pytest.importorskip("bpy")

from baker.blender.extract import load_blend  # noqa: E402
from baker.scene import Material, from_objects, load, save, validate  # noqa: E402
from baker.errors import InputError  # noqa: E402

from conftest import load_script  # noqa: E402

pytestmark = pytest.mark.blender
MB = load_script("make_blend_files")


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    d = tmp_path_factory.mktemp("materials")
    return {name: (d / f"{name}.blend", load_blend(f(d / f"{name}.blend")))
            for name, f in MB.MATERIAL_SCENES.items()}


def _mat(scene, name):
    return next(m for m in scene.materials if m.name == name)


def _close(a, b):
    return np.allclose(np.asarray(a, np.float64), np.asarray(b, np.float64), atol=1e-6)


def test_glass_gloss_metal_read_exactly(scenes):
    _, s = scenes["glass_room"]
    validate(s)
    glass, metal, floor, wall = (_mat(s, n) for n in ("glass", "metal", "glossy_floor", "wall"))
    assert glass.transmission == 1.0 and glass.roughness == 0.0 and math.isclose(glass.ior, 1.5)
    assert glass.metallic == 0.0 and glass.specular == 0.5 and glass.alpha == 1.0
    assert metal.metallic == 1.0 and _close(metal.base_color, (0.9, 0.6, 0.3))
    assert _close(metal.roughness, 0.3) and metal.transmission == 0.0
    assert _close(floor.roughness, 0.2) and floor.specular == 0.5 and floor.metallic == 0.0
    assert _close(floor.base_color, (0.5, 0.4, 0.3))
    assert wall.specular == 0.0 and wall.roughness == 1.0  # the Lambertian Principled
    assert all(m.fallback == () for m in s.materials)
    # the diffuse weight: a metal and a glass have none
    assert glass.diffuse_weight == (0.0, 0.0, 0.0) and metal.diffuse_weight == (0.0, 0.0, 0.0)


def _shader_file(path):
    """One quad per shader kind, each its own material."""
    import bpy

    MB._empty_scene(bpy)

    def node_mat(name, kind, **values):
        m = bpy.data.materials.new(name)
        m.use_nodes = True
        nt = m.node_tree
        nt.nodes.remove(nt.nodes["Principled BSDF"])
        n = nt.nodes.new(kind)
        for k, v in values.items():
            sock = n.inputs[k]
            sock.default_value = (*v, 1.0) if sock.type == "RGBA" else v
        nt.links.new(n.outputs[0], nt.nodes["Material Output"].inputs["Surface"])
        return m, nt, n

    mats = []
    mats.append(MB.principled(bpy, "everything", Base_Color=(0.2, 0.3, 0.4), Metallic=0.25, Roughness=0.35,
                              IOR=1.33, Alpha=0.75, Specular_IOR_Level=0.6, Specular_Tint=(0.9, 0.8, 0.7),
                              Transmission_Weight=0.125, Emission_Color=(1.0, 0.5, 0.25),
                              Emission_Strength=4.0, Coat_Weight=0.5, Sheen_Weight=0.25,
                              Subsurface_Weight=0.1))
    mats.append(node_mat("diffuse", "ShaderNodeBsdfDiffuse", Color=(0.3, 0.6, 0.9), Roughness=0.0)[0])
    mats.append(node_mat("glossy", "ShaderNodeBsdfAnisotropic", Color=(0.9, 0.9, 0.5), Roughness=0.4)[0])
    mats.append(node_mat("glassy", "ShaderNodeBsdfGlass", Color=(0.8, 1.0, 0.9), Roughness=0.05, IOR=1.45)[0])
    mats.append(node_mat("emitter", "ShaderNodeEmission", Color=(1.0, 0.8, 0.6), Strength=10.0)[0])
    m, nt, mix = node_mat("half_clear", "ShaderNodeMixShader")
    mix.inputs[0].default_value = 0.3
    tr = nt.nodes.new("ShaderNodeBsdfTransparent")
    df = nt.nodes.new("ShaderNodeBsdfDiffuse")
    df.inputs["Color"].default_value = (0.5, 0.5, 0.5, 1.0)
    nt.links.new(df.outputs[0], mix.inputs[1])
    nt.links.new(tr.outputs[0], mix.inputs[2])
    mats.append(m)
    m, nt, add = node_mat("lit_diffuse", "ShaderNodeAddShader")
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Strength"].default_value = 2.0
    df = nt.nodes.new("ShaderNodeBsdfDiffuse")
    df.inputs["Color"].default_value = (0.25, 0.5, 0.75, 1.0)
    nt.links.new(df.outputs[0], add.inputs[0])
    nt.links.new(em.outputs[0], add.inputs[1])
    mats.append(m)
    mats.append(node_mat("toon", "ShaderNodeBsdfToon", Color=(0.6, 0.3, 0.1))[0])
    m = MB.principled(bpy, "no_uvs", Base_Color=(0.1, 0.2, 0.3))
    ch = m.node_tree.nodes.new("ShaderNodeTexChecker")
    m.node_tree.links.new(ch.outputs["Color"], m.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    MB._quads(bpy, "no_uvs", [MB._rect("z", 0.0, -2, -1, 0, 1, 1)], m)  # no UV map to bake on
    m = MB.principled(bpy, "twice")  # a procedural colour in two slots of one object
    mix = m.node_tree.nodes.new("ShaderNodeMix")
    mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
    mix.inputs["Factor"].default_value = 1.0
    mix.inputs["A"].default_value = (0.5, 0.25, 1.0, 1.0)
    mix.inputs["B"].default_value = (0.5, 0.5, 0.5, 1.0)
    m.node_tree.links.new(mix.outputs["Result"], m.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    ob = MB._quads(bpy, "twice", [MB._rect("z", 0.0, -4, -3.5, 0, 1, 1), MB._rect("z", 0.0, -3.5, -3, 0, 1, 1)], m)
    ob.data.materials.append(m)
    ob.data.polygons[1].material_index = 1
    uv = ob.data.uv_layers.new(name="UVMap")
    for loop in ob.data.loops:
        co = ob.data.vertices[loop.vertex_index].co
        uv.data[loop.index].uv = (co.x + 4, co.y)
    for k, m in enumerate(mats):
        ob = MB._quads(bpy, m.name, [MB._rect("z", 0.0, 2 * k, 2 * k + 1, 0, 1, 1)], m)
        uv = ob.data.uv_layers.new(name="UVMap")
        for loop in ob.data.loops:
            co = ob.data.vertices[loop.vertex_index].co
            uv.data[loop.index].uv = (co.x - 2 * k, co.y)
    return MB._save(bpy, path)


def test_every_shader_kind(tmp_path):
    s = load_blend(_shader_file(tmp_path / "shaders.blend"))
    validate(s)
    e = _mat(s, "everything")
    assert _close(e.base_color, (0.2, 0.3, 0.4)) and _close(e.metallic, 0.25) and _close(e.roughness, 0.35)
    assert _close(e.ior, 1.33) and _close(e.alpha, 0.75) and _close(e.specular, 0.6)
    assert _close(e.specular_tint, (0.9, 0.8, 0.7)) and _close(e.transmission, 0.125)
    assert _close(e.emission, (4.0, 2.0, 1.0)) and e.emission_texture == -1
    notes = " ".join(e.approximations)
    assert "coat" in notes and "sheen" in notes and "subsurface" in notes
    d = _mat(s, "diffuse")
    assert _close(d.base_color, (0.3, 0.6, 0.9)) and d.specular == 0.0 and d.metallic == 0.0
    assert d.approximations == ()
    g = _mat(s, "glossy")
    assert g.metallic == 1.0 and _close(g.base_color, (0.9, 0.9, 0.5)) and _close(g.roughness, 0.4)
    gl = _mat(s, "glassy")
    assert gl.transmission == 1.0 and _close(gl.ior, 1.45) and _close(gl.roughness, 0.05)
    assert _close(gl.base_color, (0.8, 1.0, 0.9)) and _close(gl.specular_tint, (0.8, 1.0, 0.9))
    em = _mat(s, "emitter")
    assert _close(em.emission, (10.0, 8.0, 6.0)) and em.base_color == (0.0, 0.0, 0.0)
    hc = _mat(s, "half_clear")  # (1 - 0.3) diffuse + 0.3 transparent
    assert _close(hc.alpha, 0.7) and _close(hc.base_color, (0.5, 0.5, 0.5)) and hc.specular == 0.0
    ld = _mat(s, "lit_diffuse")
    assert _close(ld.base_color, (0.25, 0.5, 0.75)) and _close(ld.emission, (2.0, 2.0, 2.0))
    toon = next(m for m in s.materials if m.name.startswith("toon"))  # Cycles' Diffuse Color bake
    assert toon.fallback == ("Diffuse Color", "Emission") and toon.base_color_texture >= 0
    assert toon.specular == 0.0 and "Toon" in " ".join(toon.approximations)
    np.testing.assert_allclose(s.textures[toon.base_color_texture].reshape(-1, 3).mean(0), (0.6, 0.3, 0.1), atol=1e-3)
    twice = _mat(s, "twice@twice")  # both slots' faces baked into the one image
    np.testing.assert_allclose(s.textures[twice.base_color_texture], np.broadcast_to((0.25, 0.125, 0.5), (128, 128, 3)),
                               atol=1e-6)
    nouv = _mat(s, "no_uvs@no_uvs")  # Cycles cannot bake without UVs: the input's constant
    assert nouv.base_color_texture == -1 and _close(nouv.base_color, (0.1, 0.2, 0.3)) and nouv.fallback == ()
    assert "not baked" in " ".join(nouv.approximations)
    from baker.scene import scene_notes

    notes = "\n".join(scene_notes(s))
    assert 'material "toon' in notes and "no_uvs" in notes and "coat" in notes


def test_cutout_alpha_textures(scenes):
    _, s = scenes["cutout_fence"]
    validate(s)
    fence, leaves = _mat(s, "fence"), _mat(s, "leaves")
    from baker.blender.extract import CLOSEST_REPEAT
    from baker.shading import bilinear

    a = MB.cutout_alpha()
    assert fence.alpha_texture >= 0 and fence.alpha == 1.0
    # "Closest" images: each pixel repeated, so that bilinear lookups stay Cycles' crisp pixels
    k = CLOSEST_REPEAT
    big = np.repeat(np.repeat(a, k, axis=0), k, axis=1)
    np.testing.assert_array_equal(s.textures[fence.alpha_texture], np.repeat(big[..., None], 3, axis=2))
    np.testing.assert_allclose(s.textures[fence.base_color_texture], np.broadcast_to((0.6, 0.5, 0.3), big.shape + (3,)),
                               atol=1e-6)
    # away from pixel edges (1/8 of a pixel), a lookup gives the pixel's own alpha, as Cycles' Closest
    n = a.shape[0]
    rng = np.random.default_rng(0)
    uv = rng.random((4000, 2))
    frac = (uv * n) % 1.0
    keep = ((frac > 1 / 8) & (frac < 7 / 8)).all(axis=1)
    col, row = (uv[keep, 0] * n).astype(int), ((1 - uv[keep, 1]) * n).astype(int)
    np.testing.assert_allclose(bilinear(s.textures[fence.alpha_texture], uv[keep])[:, 0], a[row, col], atol=1e-6)
    # the Mix Shader's factor picks the Principled where the image's alpha is 1: the same texture
    assert leaves.alpha_texture == fence.alpha_texture and leaves.alpha == 1.0
    assert _close(leaves.base_color, (0.1, 0.5, 0.1)) and leaves.fallback == ()


def test_fallback_bakes_match_cycles_shading(scenes):
    _, s = scenes["procedural"]
    validate(s)
    P = MB.PROCEDURAL
    ch = _mat(s, "checker@checker")
    assert ch.fallback == ("Base Color", "Roughness") and ch.base_color == (1.0, 1.0, 1.0)
    t = s.textures[ch.base_color_texture]
    n = t.shape[0]
    r, c = np.mgrid[0:n, 0:n]
    k = P["checker_scale"]
    u, v = (c + 0.5) / n * k, (1 - (r + 0.5) / n) * k
    # Cycles' svm_checker: colour 2 where the cell parities agree; the texels tile the cells
    same = (np.floor(u).astype(int) % 2) == (np.floor(v).astype(int) % 2)
    want = np.where(same[..., None], P["colors"][1], P["colors"][0])
    np.testing.assert_allclose(t, want, atol=1e-5)
    assert 0.2 < ch.roughness < 0.8 and any("Roughness" in a for a in ch.approximations)
    tint = _mat(s, "tinted@tinted")
    np.testing.assert_allclose(s.textures[tint.base_color_texture],
                               np.broadcast_to(np.multiply(P["tint"], P["tint_factor"]), (n, n, 3)), atol=1e-6)
    painted = _mat(s, "painted@painted")
    img = s.textures[painted.base_color_texture]
    vc = np.asarray(P["vertex_colors"], np.float64)  # vertices (0,0), (1,0), (1,1), (0,1) in UV
    for (row, col), want in zip(((-1, 0), (-1, -1), (0, -1), (0, 0)), vc):
        np.testing.assert_allclose(img[row, col], want, atol=0.02)
    glow = _mat(s, "glow@glow")
    assert glow.fallback == ("Emission",) and glow.emission == (1.0, 1.0, 1.0)
    np.testing.assert_allclose(s.textures[glow.emission_texture], np.broadcast_to((2.0, 1.0, 0.5), (n, n, 3)),
                               atol=1e-5)


def test_bundle_round_trip_and_old_bundles(tmp_path, scenes):
    _, s = scenes["procedural"]
    save(s, tmp_path / "s.npz")
    back = load(tmp_path / "s.npz")
    assert back.materials == s.materials and back.objects == s.objects
    # a bundle written before the new fields: Material had name, base colour, texture, emission
    import json

    with np.load(tmp_path / "s.npz") as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays.pop("meta")))
    meta["materials"] = [{k: m[k] for k in ("name", "base_color", "base_color_texture", "emission")}
                         for m in meta["materials"]]
    meta["objects"] = [{k: o[k] for k in ("name", "tri_start", "tri_count", "vert_start", "vert_count", "bake")}
                       for o in meta["objects"]]
    np.savez(tmp_path / "old.npz", meta=np.array(json.dumps(meta)), **arrays)
    old = load(tmp_path / "old.npz")
    assert all(m.specular == 0.0 and m.metallic == 0.0 and m.alpha == 1.0 for m in old.materials)
    assert all(o.mesh_key == "" for o in old.objects)


def test_validate_refuses_bad_materials():
    quad = {"name": "q", "positions": [[0, 0, 0], [1, 0, 0], [1, 1, 0]], "triangles": [[0, 1, 2]], "material": [0]}
    validate(from_objects([quad], [Material("ok", metallic=1.0, transmission=1.0, alpha=0.0)]))
    for bad in (Material("m", metallic=1.5), Material("m", alpha=-0.1), Material("m", ior=0.0),
                Material("m", alpha_texture=0), Material("m", roughness=float("nan")),
                Material("m", specular_tint=(1.0, -1.0, 1.0))):
        with pytest.raises(InputError) as e:
            validate(from_objects([quad], [bad]))
        assert e.value.code == "E-BAD-MATERIAL"


@pytest.mark.cycles
def test_reference_keeps_glass(tmp_path, scenes):
    """Cycles' Diffuse bake of the floor with the real materials: sky light comes through the
    glazed window (the floor's mean irradiance is several times that of the same room with the
    pane reduced to a white diffuse wall), and its texels are lit."""
    from baker.blender.cycles import bake_diffuse

    path, _ = scenes["glass_room"]
    kw = dict(atlas_of_object={"floor": 0}, samples=16, seed=1, max_bounces=16)
    real = bake_diffuse(path, [(24, 24)], **kw)[0].mean(axis=2)
    reduced = bake_diffuse(path, [(24, 24)], materials="diffuse", **kw)[0].mean(axis=2)
    assert real.mean() > 3.0 * reduced.mean(), (real.mean(), reduced.mean())
    # the south half of the floor (v < 0.5, image rows below the middle) sees the window
    south = real[12:].mean()
    assert south > 0.05 * MB.GLASS_ROOM["sky"], south


def test_diffuse_texels_skip_metal_glass_and_clear_cutouts():
    """The validator compares only texels with a diffuse lobe: base x (1 - metallic) x
    (1 - transmission) x alpha (its texture included) above DIFFUSE_MIN."""
    from types import SimpleNamespace as NS

    from baker.validate.bake import DIFFUSE_MIN, diffuse_texels, diffuse_weight

    tri = {"positions": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "triangles": [[0, 1, 2]]}
    mats = [Material("paint", (0.5, 0.5, 0.5)), Material("metal", metallic=1.0), Material("glass", transmission=1.0),
            Material("fence", (0.5, 0.5, 0.5), alpha_texture=0), Material("half", (0.5, 0.5, 0.5), metallic=0.5)]
    meshes = [dict(tri, name=m.name, material=[k], corner_uvs=np.tile([[0.1, 0.5], [0.9, 0.5], [0.1, 0.5]], (1, 1, 1)))
              for k, m in enumerate(mats)]
    for k, m in enumerate(meshes):
        m["positions"] = np.asarray(m["positions"], float) + [0, 0, k]
    alpha = np.zeros((1, 8, 3), np.float32)
    alpha[0, 4:] = 1.0  # the right half opaque
    s = validate(from_objects(meshes, mats, textures=(alpha,)))
    # texel k on triangle k; two on the fence, at u = 0.1 (clear) and u = 0.9 (opaque)
    tris = np.array([0, 1, 2, 3, 3, 4])
    bary = np.array([[0.0, 0.0]] * 4 + [[1.0, 0.0], [0.0, 0.0]], np.float32)
    tx = NS(pixel=np.arange(6), triangle=tris, bary=bary)
    w = diffuse_weight(s, tx)
    np.testing.assert_allclose(w[:, 0], [0.5, 0.0, 0.0, 0.0, 0.5, 0.25], atol=1e-6)
    assert diffuse_texels(s, tx).tolist() == [True, False, False, False, True, True]
    assert DIFFUSE_MIN < 0.01


def _pixel(cam, p, w, h):
    """(row, column) of world point ``p`` in camera ``cam``'s image of w x h pixels."""
    M = np.asarray(cam.matrix, np.float64)
    q = M[:3, :3].T @ (np.asarray(p, np.float64) - M[:3, 3])
    t = math.tan(cam.fov / 2)
    x, y = q[0] / (-q[2] * t), q[1] / (-q[2] * t) * w / h
    return int((1 - y) / 2 * h), int((x + 1) / 2 * w)


@pytest.mark.cycles
def test_camera_reference_is_the_diffuse_part(scenes, tmp_path):
    """The camera reference with real materials is DiffCol x (DiffDir + DiffInd) + Emit: the
    window (glass) and the metal sphere show no diffuse light, the floor does; the
    lightmapped render with a lightmap of 1 everywhere is the floor's DiffCol (at most its
    base colour: Cycles' Principled takes the specular layer's share off)."""
    from baker.blender.render import render_cameras
    from baker.io import write_exr

    path, s = scenes["glass_room"]
    cam = s.cameras[0]
    W, H = cam.resolution
    ref = render_cameras(path, "diffuse", resolution=W, samples=16, bounces=16)[cam.name]
    assert ref.shape == (H, W, 3)
    window = _pixel(cam, (0.0, -1.0, 1.0), W, H)
    c = np.array([0.4, 0.3, 0.3])
    toward = np.asarray(cam.matrix)[:3, 3] - c
    sphere = _pixel(cam, c + 0.3 * toward / np.linalg.norm(toward), W, H)
    floor = _pixel(cam, (0.0, -0.5, 0.0), W, H)
    assert ref[window].max() == 0.0 and ref[sphere].max() == 0.0
    assert ref[floor].min() > 0.0
    reduced = render_cameras(path, "diffuse", resolution=W, samples=4, bounces=4, materials="diffuse")[cam.name]
    assert reduced.max() == 0.0  # reduced, the pane is an opaque wall: the closed room is dark
    one = tmp_path / "one.exr"
    write_exr(one, np.ones((4, 4, 3), np.float32))
    lit = render_cameras(path, "lightmapped", lightmaps=[one], resolution=W, samples=4)[cam.name]
    base = np.array([0.5, 0.4, 0.3])
    assert np.all(lit[floor] <= base + 1e-4) and np.all(lit[floor] >= 0.85 * base), lit[floor]
    assert lit[window].max() == 0.0


def test_fallback_puts_the_users_render_settings_back(scenes):
    """The fallback bakes in the user's open scene (the add-on): every Cycles setting it
    changes (`cycles_setup.SETTINGS`) is as the user had it afterwards."""
    from baker.blender.cycles_setup import SETTINGS, saved_settings
    from baker.blender.extract import open_blend, scene_from_current

    bpy = open_blend(scenes["procedural"][0])
    sc = bpy.context.scene
    sc.render.engine = "BLENDER_EEVEE_NEXT"
    sc.cycles.samples, sc.cycles.seed, sc.cycles.use_animated_seed = 7, 11, True
    sc.cycles.sample_clamp_indirect, sc.cycles.caustics_refractive, sc.cycles.blur_glossy = 3.0, False, 0.5
    sc.render.threads_mode, sc.render.threads = "FIXED", 1
    sc.render.bake.margin, sc.render.bake.use_pass_color = 9, True
    before = saved_settings(sc)
    assert len(before) == len(SETTINGS)
    s = scene_from_current()
    assert any(m.fallback for m in s.materials)  # the fallback ran
    assert saved_settings(sc) == before
