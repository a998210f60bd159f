"""Every HDRI that Blender ships bakes at default settings: a .blend whose world is that image
through an Environment Texture node, small and quick (a 1 m plane, coarse texels, few samples).
Most of them have a few slightly negative pixels from their encoding, which the bake sets to 0
by default and reports."""

from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

import baker  # noqa: E402
from baker.blender.extract import image_pixels  # noqa: E402
from baker.envmap import NEGLIGIBLE_NEGATIVE, negative_fraction  # noqa: E402

from test_blender_scenes import build_env_scene  # noqa: E402

pytestmark = pytest.mark.blender

FOLDER = Path(bpy.utils.system_resource("DATAFILES", path="studiolights/world"))
HDRIS = sorted(p.name for p in FOLDER.glob("*.exr"))


def test_blender_ships_hdris():
    assert len(HDRIS) >= 8, HDRIS


@pytest.mark.parametrize("hdri", HDRIS)
def test_bundled_hdri_bakes_by_default(tmp_path, hdri):
    build_env_scene(tmp_path / "env.blend", hdri)
    img = image_pixels(bpy.data.images[hdri])  # (H, W, 3) float32, as the extractor reads it
    frac = negative_fraction(img)
    assert frac < NEGLIGIBLE_NEGATIVE / 10, f"{hdri}: {frac:.3g} leaves the threshold little margin"
    r = baker.bake(tmp_path / "env.blend", out=tmp_path / "out", samples=4, texels_per_unit=8)
    lm = np.concatenate([x.reshape(-1, 3) for x in r.lightmaps])  # (H, W, 3) float32 each
    assert np.isfinite(lm).all() and lm.min() >= 0 and lm.mean() > 0
    repaired = [w for w in r.manifest["warnings"] if "negative pixel" in w]
    if (img < 0).any():
        n = int((img < 0).any(axis=2).sum())
        assert len(repaired) == 1 and f"{n} negative pixel(s)" in repaired[0], r.manifest["warnings"]
    else:
        assert not repaired
