"""The hard-light scenes of issue 17 (scripts/make_blend_files.py HARD_LIGHT: a room lit only
through a slit beside a door, a room lit round the corner of an L-shaped passage, a glass ball
and a mirror under a small light), cheaply: scripts/check_hard_light.py measures every method
on them against converged Cycles (minutes a scene); these tests check that the scenes are
what that script assumes, at low settings (small atlases, few samples, no denoiser):

- sealed, the rooms get no light at all, by the path tracer or by light tracing (no leak
  through the quads' seams, the slab's edges or the reveals): exactly 0 in every texel;
- through the 10 cm slit, light tracing and the path tracer agree on the room's total, direct
  light and one bounce (a Z-test at two-sided significance 0.1 %, see
  `test_slit_path_and_light_agree`);
- under the glass ball and beside the mirror, caustic photons add light that the path
  tracer cannot find (a point light seen through glass or in a mirror), beyond 3.3 standard
  errors.
"""

import numpy as np
import pytest

pytest.importorskip("bpy")

import baker  # noqa: E402
from baker.color import LUMA  # noqa: E402

from conftest import load_script  # noqa: E402

pytestmark = [pytest.mark.blender]

Z_CRIT = 3.29  # two-sided 0.1 %
BOUNCES = 1  # the slit test's cap: each photon deposits at most BOUNCES + 1 times (see below)


@pytest.fixture(scope="module")
def mbf():
    return load_script("make_blend_files")


def _bake(blend, out, method, samples, tpu, **kw):
    return baker.bake(blend, out=out, method=method, samples=samples, texels_per_unit=tpu, denoise=False, **kw)


def _room_totals(res, out):
    """(luminance sum, sum of the texel variances of the mean) over the valid texels."""
    from baker.io import read_exr

    tx = res.texels[0]
    pix = tx.pixel[tx.valid]
    x = res.lightmaps[0].reshape(-1, 3)[pix].astype(np.float64) @ LUMA
    v = read_exr(out / "variance_00.exr").reshape(-1, 3)[pix].astype(np.float64) @ (LUMA ** 2)
    return float(x.sum()), float(v.sum())


@pytest.mark.parametrize("name", ["slit_shut", "corner_closed"])
def test_sealed_rooms_get_no_light(name, mbf, tmp_path):
    blend = mbf.HARD_LIGHT_CLOSED[name](tmp_path / f"{name}.blend")
    for method in ("path", "light"):
        res = _bake(blend, tmp_path / method, method, 8, 2.5)
        tx = res.texels[0]
        assert tx.valid.sum() > 300, tx.valid.sum()
        lm = res.lightmaps[0].reshape(-1, 3)[tx.pixel[tx.valid]]
        assert np.all(lm == 0.0), (name, method, float(lm.max()), int((lm > 0).any(axis=1).sum()))


def test_slit_path_and_light_agree(mbf, tmp_path):
    """The 10 cm slit, direct light and one bounce (``bounces=1``): the room's total by light
    tracing against the path tracer's, z = (light - path) / sqrt(var path + (BOUNCES + 1) var
    light). The path tracer's texels are independent estimates, so their variances add up.
    Light tracing's are not: a photon deposits in every texel it scatters from, at most
    BOUNCES + 1 times, so by Cauchy-Schwarz the variance of the room's total is at most
    BOUNCES + 1 times the sum of the texel variances (each texel's from its 16 independent
    photon batches). The 10 cm slit rather than the 2 cm one: through 2 cm both estimates are
    ~5 times noisier for the same cost (13 % and 33 % relative standard error at these
    settings), and the test would see only errors beyond a factor of 2."""
    blend = mbf.HARD_LIGHT["slit_10cm_area"](tmp_path / "slit.blend")
    path = _bake(blend, tmp_path / "path", "path", 64, 2.5, bounces=BOUNCES)
    light = _bake(blend, tmp_path / "light", "light", 512, 2.5, bounces=BOUNCES)
    assert np.array_equal(path.atlas.uvs, light.atlas.uvs)
    sp, vp = _room_totals(path, tmp_path / "path")
    sl, vl = _room_totals(light, tmp_path / "light")
    assert sp > 0 and sl > 0 and vp > 0 and vl > 0
    z = (sl - sp) / np.sqrt(vp + (BOUNCES + 1) * vl)
    print(f"light / path = {sl / sp:.3f}, z = {z:+.2f} (path rel. s.e. {np.sqrt(vp) / sp:.1%}, "
          f"light {np.sqrt((BOUNCES + 1) * vl) / sl:.1%})")
    assert abs(z) < Z_CRIT, (sl / sp, z)


def caustic_method() -> str:
    """The method that adds caustic photons to the path tracer: ``path+caustics`` (``photon``
    before the photon maps took that name)."""
    from baker.integrators import names

    return "path+caustics" if "path+caustics" in names() else "photon"


def test_caustics_found_by_photons_only(mbf, tmp_path):
    """A point light: the path tracer reaches it by next-event estimation only, so light
    through the glass ball or off the mirror onto the floor is missing from its bake; the
    caustic photons add it. The difference of the floor's totals is a one-sided test (the
    variances are added: conservative, the caustic method's path-traced part shares the path
    tracer's seed)."""
    blend = mbf.HARD_LIGHT["caustics_point"](tmp_path / "caustics.blend")
    path = _bake(blend, tmp_path / "path", "path", 16, 6.0)
    photon = _bake(blend, tmp_path / "photon", caustic_method(), 16, 6.0)
    sp, vp = _room_totals(path, tmp_path / "path")
    sc, vc = _room_totals(photon, tmp_path / "photon")
    z = (sc - sp) / np.sqrt(vp + vc)
    print(f"{caustic_method()} / path = {sc / sp:.3f}, z = {z:+.2f}")
    assert z > Z_CRIT, (sc / sp, z)
