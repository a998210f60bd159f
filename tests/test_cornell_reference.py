"""Issue 3's acceptance on the bundled Cornell box: the default bake against a converged Cycles
Diffuse bake of the same UVs (tests/fixtures/cornell_reference.npz: 4 seeds x 2048 spp, built by
scripts/make_cornell_reference.py), over the texels the validator compares: |bias| < 1 % and a
relative RMSE (corrected for the reference's own noise) < 3 %.

Measured (four bake seeds): RMSE 2.4-2.6 %, bias -0.1..-0.2 %; the raw bake beside the
denoised one: RMSE 20 %, and its per-texel Z-test passes.
"""

import hashlib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy")

import baker  # noqa: E402
from baker import validate as V  # noqa: E402

from conftest import CORNELL_BLEND  # noqa: E402

pytestmark = pytest.mark.blender

FIXTURE = Path(__file__).parent / "fixtures" / "cornell_reference.npz"


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    with np.load(FIXTURE) as z:
        fx = {k: z[k] for k in z.files}
    sha = hashlib.sha256(Path(CORNELL_BLEND).read_bytes()).hexdigest()
    assert str(fx["blend_sha256"]) == sha, \
        "blend_files/cornell_box.blend changed: rebuild the fixture (scripts/make_cornell_reference.py)"
    out = tmp_path_factory.mktemp("cornell_default") / "bake"
    baker.bake(CORNELL_BLEND, out=out)
    bake = V.load_bake(out)
    assert np.allclose(bake.atlas.uvs, fx["uvs"], atol=1e-6), \
        "the default bake's UVs changed: rebuild the fixture (scripts/make_cornell_reference.py)"
    assert bake.manifest["settings"]["bounces"] == int(fx["bounces"])
    seeds = np.repeat(fx["lum"][..., None], 3, axis=-1)  # grey: its luminance is the value
    ref = V.Reference([seeds], {}, {"spp_per_seed": int(fx["spp_per_seed"])})
    return bake, V.texel_metrics(bake, ref)


def test_default_cornell_bake_matches_converged_cycles(compared):
    bake, m = compared
    a = m["atlases"][0]
    print({k: a[k] for k in ("texels", "bias", "rmse", "z_pass", "raw")})
    assert bake.manifest["settings"]["denoise"] and a["denoised"]
    assert a["texels"] > 50_000
    assert abs(a["bias"]) < 0.01, a["bias"]
    assert a["rmse"] < 0.03, a["rmse"]
    for name, st in a["objects"].items():
        if st["judged"]:
            assert abs(st["bias"]) < 0.015, (name, st["bias"], st["rmse"])


def test_raw_bake_is_unbiased_texel_by_texel(compared):
    """The raw estimate (what the denoiser started from) passes the validator's Z-test and its
    bias is within 1 %."""
    _, m = compared
    a = m["atlases"][0]
    assert abs(a["raw"]["bias"]) < 0.01
    assert 1 - a["z_pass"] < V.FAIL_Z, a["z_pass"]
    assert a["raw"]["rmse"] > 4 * a["rmse"]
