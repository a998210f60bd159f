"""The settings table (baker/settings.py) is the one place a setting is defined: BakeSettings,
the ``baker bake`` options, the README's table and RadiositySettings all read it; and a new
integrator is one class and one registry entry."""

import dataclasses

import numpy as np
import pytest

import baker
from baker import integrators, settings
from baker.cli import _parser
from baker.settings import SETTINGS, BakeSettings
from baker.stages import AtlasResult, Integrated, Integrator, atlas_image

from conftest import CORNELL_OBJ


def test_readme_table_is_the_generated_one():
    text = settings.README.read_text(encoding="utf-8")
    assert settings.readme_with_table(text) == text, \
        "README.md's settings table is stale: run python -m baker.settings --readme"


def test_every_setting_is_a_bake_settings_field_in_table_order():
    fields = dataclasses.fields(BakeSettings)
    assert [f.name for f in fields] == [s.name for s in SETTINGS]
    assert [f.default for f in fields] == [s.default for s in SETTINGS]


def test_every_setting_is_a_bake_option_with_the_table_default():
    args = _parser().parse_args(["bake"])
    assert settings.from_args(args) == {s.name: s.default for s in SETTINGS}
    options = {a.dest: a for a in _parser()._subparsers._group_actions[0].choices["bake"]._actions}
    for s in SETTINGS:
        assert s.flag in options[s.name].option_strings
        if s.allowed() is not None:
            assert tuple(options[s.name].choices) == s.allowed()


def test_options_convert_units_and_flip_the_no_flags():
    args = _parser().parse_args(["bake", "--memory-limit", "0.5", "--max-memory", "3",
                                 "--no-denoise", "--no-leak-guard", "--keep-uvs"])
    got = settings.from_args(args)
    assert got["memory_limit"] == 0.5e9 and got["max_memory"] == 3e9
    assert got["denoise"] is False and got["leak_guard"] is False and got["keep_uvs"] is True


def test_radiosity_defaults_are_the_table_s():
    from baker.integrators.radiosity import SOLVERS, RadiositySettings

    r = RadiositySettings()
    for name in ("seed", "solver", "tolerance", "memory_limit", "patch_size"):
        assert getattr(r, name) == settings.default(name), name
    assert r.samples == settings.DEFAULT_SAMPLES["radiosity"]
    assert SOLVERS == settings.FIELDS["solver"].allowed()
    assert RadiositySettings.from_bake(BakeSettings(method="radiosity").resolved()) == r


def test_light_selection_choices_are_the_light_samplers():
    from baker.lights import STRATEGIES

    assert settings.FIELDS["light_selection"].allowed() == tuple(STRATEGIES)


def test_methods_are_the_registered_integrators():
    assert settings.FIELDS["method"].allowed() == integrators.names()
    assert {"path", "radiosity"} <= set(integrators.names())
    for s in SETTINGS:
        assert set(s.methods or ()) <= set(integrators.names()), s.name
    for name in integrators.names():
        assert issubclass(integrators.get(name), Integrator)


class ConstantBake(Integrator):
    """A test integrator: every valid texel gets 0.25, no rays traced."""

    def integrate(self, ctx):
        out = []
        for tx in ctx.texel_sets:
            values = np.full((int(tx.valid.sum()), 3), 0.25, np.float32)
            image = atlas_image(tx, values, ctx.cfg.dilate)
            out.append(AtlasResult(image=image, variance=None, film=None,
                                   denoise=lambda image=image: image))
        return Integrated(out, rays=0, stats={"constant": 0.25}, warnings=["constant light"])


def test_a_registered_integrator_runs_end_to_end(tmp_path, monkeypatch):
    monkeypatch.setitem(integrators.REGISTRY, "constant", ConstantBake)
    res = baker.bake(CORNELL_OBJ, out=tmp_path / "o", method="constant", samples=1)
    tx = res.texels[0]
    assert np.all(res.lightmaps[0].reshape(-1, 3)[tx.pixel[tx.valid]] == 0.25)
    st = res.manifest["stats"]
    assert st["rays"] == 0 and st["constant"] == 0.25 and res.manifest["settings"]["method"] == "constant"
    assert res.manifest["warnings"][-1] == "constant light"
    assert list(st["stage_seconds"]) == ["load", "charts", "texels", "bake", "denoise", "post", "write"]
    assert (tmp_path / "o" / "lightmap_00.exr").is_file() and "variance" not in res.manifest["atlases"][0]
    assert _parser().parse_args(["bake", "--method", "constant"]).method == "constant"


def test_an_unregistered_method_is_refused():
    with pytest.raises(baker.BakeError, match="unknown method"):
        BakeSettings(method="nope").resolved().check()
