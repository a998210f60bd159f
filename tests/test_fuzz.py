"""Property-based tests (hypothesis) of the two readers that take untrusted files: the OBJ
reader and the manifest loader. Any input gives a result or a BakeError -- never another
exception, never a hang. Budgets are bounded so CI time stays fixed."""

import json
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from baker.errors import BakeError
from baker.manifest import load_manifest, resolve_inside
from baker.obj import load_obj
from baker.scene import Scene

FUZZ = settings(max_examples=150, deadline=2000, suppress_health_check=[HealthCheck.too_slow],
                derandomize=True)

number = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32).map(repr),
                   st.integers(-5, 5).map(str), st.sampled_from(["1e309", "-0", "nan", "inf", "x", ""]))
index = st.one_of(st.integers(-6, 8).map(str), st.sampled_from(["", "a", "1//", "0", "99999999999"]))
corner = st.one_of(index, st.tuples(index, index).map("/".join), st.tuples(index, index, index).map("/".join))
line = st.one_of(
    st.tuples(st.just("v"), st.lists(number, min_size=0, max_size=4)).map(lambda t: " ".join([t[0], *t[1]])),
    st.tuples(st.just("vt"), st.lists(number, max_size=3)).map(lambda t: " ".join([t[0], *t[1]])),
    st.tuples(st.just("vn"), st.lists(number, max_size=3)).map(lambda t: " ".join([t[0], *t[1]])),
    st.tuples(st.just("f"), st.lists(corner, max_size=6)).map(lambda t: " ".join([t[0], *t[1]])),
    st.sampled_from(["g a", "o b", "usemtl m", "usemtl", "mtllib missing.mtl", "mtllib ../../x.mtl",
                     "s off", "# comment", "", "f", "g"]),
    st.text(max_size=30),
)


def read_one(name: str, data: bytes, reader):
    """Write ``data`` as ``name`` in a fresh folder and read it with ``reader(path, folder)``:
    the result, or None where the reader raised a BakeError (any other exception fails)."""
    with tempfile.TemporaryDirectory(prefix="baker-fuzz-") as tmp:
        d = Path(tmp)
        (d / name).write_bytes(data)
        try:
            return reader(d / name, d)
        except BakeError:
            return None


@FUZZ
@given(st.lists(line, max_size=40))
def test_obj_reader_text(lines):
    s = read_one("x.obj", "\n".join(lines).encode("utf-8"),  # st.text never draws surrogates
                 lambda p, d: load_obj(p))
    assert s is None or (isinstance(s, Scene) and s.num_triangles > 0)


@FUZZ
@given(st.binary(max_size=400))
def test_obj_reader_bytes(data):
    read_one("x.obj", data, lambda p, d: load_obj(p))


GOOD = {
    "format": "baker-lightmaps", "version": 1, "quantity": "q", "uv_layer": "LightmapUV",
    "blend": "lightmapped.blend", "scene": "scene.npz",
    "atlases": [{"index": 0, "file": "lightmap_00.exr", "preview": "lightmap_00.png", "width": 8, "height": 8,
                 "variance": "variance_00.exr"}],
    "objects": [{"name": "floor", "atlas": 0}], "emitters": [{"name": "light", "kind": "material"}],
    "settings": {"samples": 4}, "stats": {"seconds": 1.0},
}

json_value = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-10 ** 6, 10 ** 6), st.floats(allow_nan=False),
              st.text(max_size=12), st.sampled_from(["../x", "/etc/passwd", "a/../../b", "~/x", "a\\b", "ok.exr"])),
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=8), inner, max_size=4)),
    max_leaves=12)


@st.composite
def mutated_manifest(draw):
    m = json.loads(json.dumps(GOOD))
    for _ in range(draw(st.integers(1, 4))):
        where = draw(st.sampled_from(["top", "atlas", "object", "emitter"]))
        target = {"top": m, "atlas": m["atlases"][0] if m.get("atlases") and isinstance(m["atlases"], list)
                  and m["atlases"] and isinstance(m["atlases"][0], dict) else m,
                  "object": m, "emitter": m}[where]
        key = draw(st.sampled_from(sorted(target.keys()) + ["extra"]))
        if draw(st.booleans()):
            target.pop(key, None)
        else:
            target[key] = draw(json_value)
    return m


@FUZZ
@given(st.one_of(mutated_manifest(), json_value))
def test_manifest_loader(m):
    def check(p, d):
        out = load_manifest(d)
        assert out["format"] == "baker-lightmaps"
        for a in out["atlases"]:
            assert resolve_inside(d, a["file"]).resolve().is_relative_to(d.resolve())

    read_one("manifest.json", json.dumps(m).encode(), check)


@FUZZ
@given(st.binary(max_size=300))
def test_manifest_loader_bytes(data):
    read_one("manifest.json", data, lambda p, d: load_manifest(d))


@pytest.mark.parametrize("name", ["../escape.exr", "/etc/passwd", "a/../../b.exr", "~/x", "sub\\..\\x", "", 5, None])
def test_unsafe_names_refused(tmp_path, name):
    with pytest.raises(BakeError) as e:
        resolve_inside(tmp_path, name)
    assert e.value.code == "E-UNSAFE-PATH"


def test_symlink_out_of_the_folder_refused(tmp_path):
    (tmp_path / "bake").mkdir()
    (tmp_path / "secret.exr").write_text("x")
    (tmp_path / "bake" / "lightmap_00.exr").symlink_to(tmp_path / "secret.exr")
    with pytest.raises(BakeError) as e:
        resolve_inside(tmp_path / "bake", "lightmap_00.exr")
    assert e.value.code == "E-UNSAFE-PATH"
    assert resolve_inside(tmp_path, "secret.exr") == tmp_path / "secret.exr"


def test_good_manifest_loads(tmp_path):
    (tmp_path / "manifest.json").write_text(json.dumps(GOOD))
    assert load_manifest(tmp_path)["atlases"][0]["width"] == 8


def test_relight_refuses_a_manifest_that_writes_outside(tmp_path):
    """A tampered manifest must not make `baker relight` write files outside its folder."""
    from baker.relight import relight

    bad = json.loads(json.dumps(GOOD))
    bad["atlases"][0]["file"] = "../../escaped.exr"
    bad["transport"] = "transport.npz"
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "manifest.json").write_text(json.dumps(bad))
    with pytest.raises(BakeError) as e:
        relight(tmp_path / "b", {"light": 2.0})
    assert e.value.code == "E-UNSAFE-PATH"
    assert not (tmp_path.parent / "escaped.exr").exists()
