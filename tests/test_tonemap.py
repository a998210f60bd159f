"""Tone mapping (baker/tonemap.py): baker's PNG previews against the PNGs Blender itself writes
(image.save_render with the scene's view settings) for every view transform, with looks,
exposure and gamma; the shipped OCIO config against Blender's; the scene's settings are the
default."""

from __future__ import annotations

import numpy as np
import pytest

from baker import tonemap

pytestmark = pytest.mark.blender

CASES = [  # (view, look, exposure, gamma)
    ("Standard", "None", 0.0, 1.0),
    ("AgX", "None", 0.0, 1.0),
    ("Filmic", "None", 0.0, 1.0),
    ("Khronos PBR Neutral", "None", 0.0, 1.0),
    ("AgX", "AgX - Punchy", 0.5, 1.3),
    ("Filmic", "High Contrast", -1.0, 0.8),
    ("Standard", "None", 1.5, 2.2),
]


def _linear(h=24, w=40, seed=0):
    rng = np.random.default_rng(seed)
    img = np.exp(rng.normal(-1.5, 2.0, (h, w, 3))).astype(np.float32)
    img[0] = np.linspace(0.0, 30.0, w)[:, None]  # a grey ramp into the highlights
    return img


def _blender_png(bpy, img, path, view, look, exposure, gamma):
    sc = bpy.context.scene
    h, w = img.shape[:2]
    im = bpy.data.images.new("baker_tonemap_test", w, h, float_buffer=True, alpha=False)
    im.pixels.foreach_set(np.concatenate([img[::-1], np.ones((h, w, 1), np.float32)], -1).ravel())
    r = sc.render
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGB"
    r.image_settings.color_depth = "8"
    r.dither_intensity = 0.0
    sc.display_settings.display_device = "sRGB"
    sc.view_settings.view_transform = view
    sc.view_settings.look = look
    sc.view_settings.exposure = exposure
    sc.view_settings.gamma = gamma
    im.save_render(str(path), scene=sc)
    bpy.data.images.remove(im)
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB"))


def _delta_e(a8, b8):
    import colour

    def lab(x):
        return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(x.astype(np.float64) / 255.0))

    return colour.delta_E(lab(a8), lab(b8), method="CIE 2000")


def test_previews_match_blenders_own_pngs(tmp_path):
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    img = _linear()
    for k, (view, look, exposure, gamma) in enumerate(CASES):
        ours = tonemap.preview(img, dict(view=view, look=look, exposure=exposure, gamma=gamma))
        theirs = _blender_png(bpy, img, tmp_path / f"{k}.png", view, look, exposure, gamma)
        de = _delta_e(ours, theirs)
        assert de.mean() < 1.0, (view, look, de.mean())
        # in fact the same bytes but for rounding: no channel more than one level apart
        assert np.abs(ours.astype(int) - theirs.astype(int)).max() <= 1, (view, look)


def test_the_config_is_blenders_and_the_shipped_copy_gives_the_same_images():
    import bpy

    folder = bpy.utils.system_resource("DATAFILES", path="colormanagement")
    assert tonemap.config_path().resolve() == (tonemap.Path(folder) / "config.ocio").resolve()
    shipped = tonemap.config_path(prefer_blender=False)
    assert shipped != tonemap.config_path()
    img = _linear(8, 16, seed=1)
    cfg = tonemap._config(str(tonemap.config_path()))
    for view in tonemap.VIEWS:
        assert view in list(cfg.getViews("sRGB"))
        family = {"AgX": "AgX - "}.get(view)
        looks = ["None"] + [lk.getName() for lk in cfg.getLooks()
                            if (family and lk.getName().startswith(family))
                            or (view == "Filmic" and " - " not in lk.getName())]
        for look in looks:
            v = dict(view=view, look=look)
            np.testing.assert_allclose(tonemap.display(img, v, shipped), tonemap.display(img, v),
                                       atol=1e-6, err_msg=f"{view} / {look}")


def test_shipped_files_are_small():
    files = list(tonemap.SHIPPED.iterdir())
    assert max(f.stat().st_size for f in files) < 5e6
    assert sum(f.stat().st_size for f in files) < 3e6
    assert {f.name for f in files} == {"config.ocio"} | {f"{n}.gz" for n in tonemap.SHIPPED_LUTS}


def test_views_are_the_settings_views_and_bad_names_are_refused():
    import baker

    with pytest.raises(baker.BakeError, match="unknown view transform"):
        tonemap.display(_linear(2, 2), dict(view="Nope"))
    with pytest.raises(baker.BakeError, match="unknown look"):
        tonemap.display(_linear(2, 2), dict(view="AgX", look="Nope"))


def test_a_blend_bake_previews_through_the_scenes_view_settings(tmp_path):
    import bpy

    from conftest import CORNELL_BLEND
    from PIL import Image

    import baker

    bpy.ops.wm.open_mainfile(filepath=str(CORNELL_BLEND), load_ui=False, use_scripts=False)
    bpy.context.scene.view_settings.view_transform = "Filmic"
    bpy.context.scene.view_settings.exposure = 0.75
    src = tmp_path / "filmic.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src), copy=True)
    res = baker.bake(src, out=tmp_path / "o", samples=1, denoise=False, texels_per_unit=8, seams=False)
    view = res.manifest["view"]
    assert view["view"] == "Filmic" and view["exposure"] == 0.75
    png = np.asarray(Image.open(tmp_path / "o" / res.manifest["atlases"][0]["preview"]))
    np.testing.assert_array_equal(png, tonemap.preview(res.lightmaps[0], view))
    res2 = baker.bake(src, write=False, samples=1, denoise=False, texels_per_unit=8, view_transform="Standard")
    assert res2.manifest["view"]["view"] == "Standard" and res2.manifest["view"]["exposure"] == 0.75
