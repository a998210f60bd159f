"""Issue 3's acceptance on the bundled Cornell box: the default bake against a converged Cycles
Diffuse bake of the same UVs (tests/fixtures/cornell_reference.npz: 4 seeds x 2048 spp at
Cycles' 1024 bounces, as for every unbounded bake; built by scripts/make_cornell_reference.py),
over the texels the validator compares: |bias| < 1 % and a relative RMSE (corrected for the
reference's own noise) < 3 %.

Measured: path tracer RMSE 2.42 %, bias -0.08 %; radiosity 2.58 %, +0.08 %; the raw bake beside
the denoised one: RMSE 29 %, and its per-texel Z-test passes. (Cycles at 8 bounces, the old
default cap, is 2.8 % darker than this reference.)
"""

import hashlib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("bpy")

import baker  # noqa: E402
from baker import validate as V  # noqa: E402
from baker.settings import MAX_BOUNCES  # noqa: E402

from conftest import CORNELL_BLEND  # noqa: E402

pytestmark = pytest.mark.blender

FIXTURE = Path(__file__).parent / "fixtures" / "cornell_reference.npz"


def _compare(out, **settings):
    """Bake the Cornell box into ``out`` with ``settings`` (else defaults) and compare it with
    the fixture: (Bake, texel_metrics)."""
    with np.load(FIXTURE) as z:
        fx = {k: z[k] for k in z.files}
    sha = hashlib.sha256(Path(CORNELL_BLEND).read_bytes()).hexdigest()
    assert str(fx["blend_sha256"]) == sha, \
        "blend_files/cornell_box.blend changed: rebuild the fixture (scripts/make_cornell_reference.py)"
    # the fixture's Cycles bounce limit: MAX_BOUNCES stands for an unbounded (default) bake
    cap = None if int(fx["bounces"]) >= MAX_BOUNCES else int(fx["bounces"])
    baker.bake(CORNELL_BLEND, out=out, **{"bounces": cap, **settings})
    bake = V.load_bake(out)
    assert np.allclose(bake.atlas.uvs, fx["uvs"], atol=1e-6), \
        "the default bake's UVs changed: rebuild the fixture (scripts/make_cornell_reference.py)"
    assert bake.manifest["settings"]["bounces"] == cap
    seeds = np.repeat(fx["lum"][..., None], 3, axis=-1)  # grey: its luminance is the value
    ref = V.Reference([seeds], {}, {"spp_per_seed": int(fx["spp_per_seed"])})
    return bake, V.texel_metrics(bake, ref)


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    return _compare(tmp_path_factory.mktemp("cornell_default") / "bake")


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


@pytest.mark.cycles  # slow: a radiosity bake at default settings takes about 40 s on 2 cores
def test_default_cornell_radiosity_matches_converged_cycles_and_the_path_tracer(compared, tmp_path):
    """Issue 5's acceptance: radiosity (64 rays per texel, denoised) within 1 % bias and 3 %
    RMSE of the converged Cycles bake (measured +0.06 %, 2.4 %; per object -0.1..+0.2 %), and
    within 1 % of the path tracer over the atlas (per object 1.5 %); relighting it."""
    rad, m = _compare(tmp_path / "rad", method="radiosity")
    a = m["atlases"][0]
    print({k: a[k] for k in ("texels", "bias", "rmse", "raw")})
    assert rad.manifest["settings"]["samples"] == 64 and a["denoised"]
    assert abs(a["bias"]) < 0.01, a["bias"]
    assert a["rmse"] < 0.03, a["rmse"]
    p = compared[1]["atlases"][0]
    assert abs(a["baker_mean"] / p["baker_mean"] - 1) < 0.01
    for name, st in a["objects"].items():
        if st["judged"]:
            assert abs(st["bias"]) < 0.015, (name, st["bias"], st["rmse"])
            ratio = st["baker_mean"] / p["objects"][name]["baker_mean"] - 1
            assert abs(ratio) < 0.015, (name, ratio)
    # relighting: the light doubled doubles every texel (the denoiser is scale-equivariant);
    # its share of the bake's time (issue 5: under 5 %) is measured by scripts/bench.py --checks
    from test_radiosity import assert_light_doubled

    assert_light_doubled(tmp_path / "rad", tmp_path / "rad2")
