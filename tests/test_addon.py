"""The Blender add-on (addon/, scripts/build_extension.py, baker/rebake.py).

`test_extension_end_to_end` builds the extension zip, installs it offline into a clean user
folder and drives it through a session of bpy in a subprocess (this file run as a script:
BLENDER_USER_RESOURCES must be set before bpy starts): unwrap -> bake -> validate -> apply on
the bundled Cornell box, settings surviving save and reload, every panel drawn, a background
bake cancelled mid-way, a one-object rebake. The other tests need no install.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
CORNELL_BLEND = REPO / "blend_files" / "cornell_box.blend"
FAST = dict(samples=8, texels_per_unit=12.0, max_size=256)  # a few seconds a bake on 2 cores

bpy = pytest.importorskip("bpy")
pytestmark = pytest.mark.blender


def _load_addon_module(name):
    """addon/<name>.py imported as part of a package ``baker_addon_src`` (no install)."""
    import importlib
    import importlib.util

    if "baker_addon_src" not in sys.modules:
        spec = importlib.util.spec_from_file_location("baker_addon_src", REPO / "addon" / "__init__.py",
                                                      submodule_search_locations=[str(REPO / "addon")])
        mod = importlib.util.module_from_spec(spec)
        sys.modules["baker_addon_src"] = mod
        spec.loader.exec_module(mod)
    return importlib.import_module(f"baker_addon_src.{name}")


# ----------------------------------------------------------------------------- no install needed

def test_properties_have_the_cli_defaults():
    """Every setting of the table is a property whose untouched value is the CLI's default
    (mutation: a changed default in properties.setting_properties, or a dropped setting, fails)."""
    from baker import settings as table

    props = _load_addon_module("properties")
    group = type("G", (), {})()
    for name, prop in props.setting_properties().items():
        setattr(group, name, prop.keywords["default"])
    assert props.bake_settings(group) == {s.name: s.default for s in table.SETTINGS}
    cli = table.from_args(_cli_args([]))
    assert props.bake_settings(group) == cli


def _cli_args(argv):
    import argparse

    from baker import settings as table

    p = argparse.ArgumentParser()
    table.add_arguments(p)
    return p.parse_args(argv)


def test_progress_lines_round_trip():
    import io

    from baker.progress import JsonLines, parse_line

    buf = io.StringIO()
    lines = JsonLines(buf, step=0.1)
    for f in (0.0, 0.01, 0.2, 0.25, 1.0):
        lines("bake", f)
    lines.event({"done": True})
    recs = [parse_line(x) for x in buf.getvalue().splitlines()]
    assert [r.get("fraction") for r in recs] == [0.0, 0.2, 1.0, None]
    assert parse_line("Read blend: x") is None and parse_line("{bad") is None


def test_without_objects_and_density_scale():
    from baker.obj import load_obj
    from baker.rebake import scaled_for_density, without_objects

    sc = load_obj(REPO / "baker" / "data" / "CornellBox-Original.obj")
    name = sc.objects[1].name
    sub = without_objects(sc, [name])
    assert [o.name for o in sub.objects] == [o.name for o in sc.objects if o.name != name]
    assert sub.num_triangles == sc.num_triangles - sc.objects[1].tri_count
    keep = sc.tri_object != 1
    np.testing.assert_array_equal(sub.positions[sub.triangles], sc.positions[sc.triangles[keep]])
    big = scaled_for_density(sc, {name: 2.0})
    o = sc.objects[1]
    v = slice(o.vert_start, o.vert_start + o.vert_count)
    ext = np.ptp(sc.positions[v], axis=0)
    np.testing.assert_allclose(np.ptp(big.positions[v], axis=0), 2 * ext, rtol=1e-5)


def test_rebake_keeps_the_other_texels(tmp_path):
    """baker.rebake on the Cornell box OBJ: a one-object rebake leaves every other valid texel
    of the lightmap, the raw lightmap and the variance bit for bit, and lights the rebaked
    object with the light of the others (the emitter is one of them). Mutation: writing the
    subset's own images (no merge) zeroes the others' texels and fails."""
    from baker.accel import Accel
    from baker.errors import InputError
    from baker.io import read_exr
    from baker.obj import load_obj
    from baker.raster import leak_guard, rasterize
    from baker.rebake import bake, layout_atlas, unwrap
    from baker.scene import save

    sc = load_obj(REPO / "baker" / "data" / "CornellBox-Original.obj")
    atlas, layout = unwrap(sc, **FAST)
    npz = tmp_path / "scene.npz"
    save(sc.with_lightmap_uvs(atlas.uvs, atlas.object_atlas), npz)
    out = tmp_path / "lm"
    bake(npz, layout=layout, out=out, **FAST)
    files = ("lightmap_00.exr", "lightmap_00_raw.exr", "variance_00.exr")
    before = [read_exr(out / f).reshape(-1, 3) for f in files]
    box = next(o.name for o in sc.objects if "tall" in o.name.lower())
    r = bake(npz, layout=layout, out=out, selected=[box], seed=7, **FAST)
    after = [read_exr(out / f).reshape(-1, 3) for f in files]
    scene = r.scene
    accel = Accel(scene.positions, scene.triangles)
    tx = leak_guard(scene, accel, rasterize(scene, layout_atlas(scene, layout), 0))
    accel.close()
    mine = np.array([o.name == box for o in scene.objects])[scene.tri_object][tx.triangle]
    others, own = tx.pixel[tx.valid & ~mine], tx.pixel[tx.valid & mine]
    assert len(others) > 1000 and len(own) > 50
    for b, a in zip(before, after):
        np.testing.assert_array_equal(a[others], b[others])
    assert np.mean(np.any(after[0][own] != before[0][own], axis=1)) > 0.9  # rebaked: new noise
    assert 0.8 < after[0][own].mean() / before[0][own].mean() < 1.25  # lit by the others' light
    with pytest.raises(InputError, match="E-REBAKE-LAYOUT"):
        bake(npz, layout=dict(layout, sizes=[[w + 4, h] for w, h in layout["sizes"]]), out=out,
             selected=[box], **FAST)


def test_build_extension_layout(tmp_path):
    """The zip has Blender's builder's layout: manifest and modules at the root, every wheel
    in wheels/ and listed; numpy (Blender's) not bundled."""
    import tomllib

    build = _build_script()
    zp = build.build(tmp_path)
    with zipfile.ZipFile(zp) as z:
        names = set(z.namelist())
        manifest = tomllib.loads(z.read("blender_manifest.toml").decode())
    assert {"blender_manifest.toml", "__init__.py", "runner.py"} <= names
    wheels = [w.removeprefix("./") for w in manifest["wheels"]]
    assert set(wheels) == {n for n in names if n.startswith("wheels/")}
    dists = {build.normalize(Path(w).name.split("-")[0]) for w in wheels}
    assert {"baker", "embreex", "xatlas", "numba", "pyoidn", "openexr", "colour-science", "scipy"} <= dists
    assert "numpy" not in dists and manifest["id"] == "baker" and "linux-x64" in manifest["platforms"]


def _build_script():
    import importlib.util

    spec = importlib.util.spec_from_file_location("build_extension", REPO / "scripts" / "build_extension.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# ----------------------------------------------------------------------------- the installed extension

def test_extension_end_to_end(tmp_path):
    zp = _build_script().build(tmp_path / "dist")
    user = tmp_path / "user"
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(user))
    run = subprocess.run([sys.executable, __file__, str(zp), str(tmp_path / "work")], env=env, cwd=REPO,
                         capture_output=True, text=True, timeout=600)
    results = [json.loads(x[7:]) for x in run.stdout.splitlines() if x.startswith("RESULT ")]
    assert run.returncode == 0 and results, run.stdout[-4000:] + run.stderr[-4000:]
    r = results[-1]
    print("seconds per step:", r["seconds"])
    # installed from the zip into the clean user folder, with every bundled wheel
    assert r["installed"] == ["FINISHED"] and r["enabled"]
    from baker import settings as table

    assert r["fresh_settings"] == {s.name: s.default for s in table.SETTINGS}
    assert r["bundled_import"].startswith(str(user)), r["bundled_import"]
    for step in ("unwrap", "bake", "validate", "apply", "texel_preview", "preview_off", "rebake"):
        assert r[step] == ["FINISHED"], (step, r)
    assert r["meshes_without_uv"] == [] and r["mesh_count"] >= 8
    assert min(r["image_means"]) > 0.01 and r["verdict"]
    assert r["settings_after_reload"] == r["settings_set"]
    assert r["stale_layout"] and r["layout_current"]
    assert r["preview_trace"] == r["nodes_before"]  # preview off leaves the materials as they were
    assert set(r["panels_drawn"]) == {"RENDER_PT_baker", "RENDER_PT_baker_advanced", "RENDER_PT_baker_object",
                                      "VIEW3D_PT_baker", "VIEW3D_PT_baker_advanced", "VIEW3D_PT_baker_object"}
    assert r["settings_not_shown"] == []
    # cancelled mid-way: the process ended cancelled, the earlier lightmaps are byte for byte there
    assert r["cancel"]["stage_when_cancelled"] == "bake" and r["cancel"]["cancelled"]
    assert r["cancel"]["files_unchanged"] and r["cancel"]["image_unchanged"]
    assert any(kind == "WARNING" and "unchanged" in msg for kind, msg in r["cancel"]["reports"]), r["cancel"]
    assert "error[E-CAST-RECEIVE]" in r["error"] and 'object "shortBox"' in r["error"], r["error"]
    # the texel preview has one checker cell per texel of each atlas; the lightmap preview reads them
    assert [list(c) for c in r["checker_scales"]] == r["layout_sizes"]
    assert r["preview_images"] == ["baker_lightmap_00"]
    # one object rebaked: the others' texels unchanged, bit for bit; its own rebaked with the light
    # the others send (the emitter is among the unselected objects: without them it would be black)
    rb = r["rebake_check"]
    assert rb["others_identical"] and rb["sizes_kept"] and rb["uvs_kept"]
    assert rb["selected_changed"] > 0.9
    assert 0.7 < rb["selected_mean_ratio"] < 1.3, rb


# ----------------------------------------------------------------------------- the bpy session (subprocess)

def _session(zip_path: str, work: str) -> dict:  # pragma: no cover - runs in the subprocess
    import hashlib
    import time

    import bpy

    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    out = {"seconds": {}}
    clock = [time.time()]

    def lap(name):  # wall time of each step, printed by the test on failure and for the record
        now = time.time()
        out["seconds"][name] = round(now - clock[0], 2)
        clock[0] = now
    out["installed"] = sorted(bpy.ops.extensions.package_install_files(
        filepath=zip_path, repo="user_default", enable_on_install=True))
    out["enabled"] = "bl_ext.user_default.baker" in bpy.context.preferences.addons
    lap("install")
    site = Path(bpy.utils.user_resource("EXTENSIONS")) / ".local" / "lib" / "python3.11" / "site-packages"
    check = subprocess.run([sys.executable, "-c", "import sys; sys.path.insert(0, sys.argv[1]); "
                            "import baker, baker.pipeline, embreex, xatlas, numba, pyoidn, OpenEXR, colour; "
                            "print(baker.__file__)", str(site)], capture_output=True, text=True)
    out["bundled_import"] = check.stdout.strip() or check.stderr[-500:]
    ext = sys.modules["bl_ext.user_default.baker"]

    blend = work / "cornell.blend"
    bpy.ops.wm.open_mainfile(filepath=str(CORNELL_BLEND), load_ui=False)
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    sc = bpy.context.scene
    b = sc.baker
    out["fresh_settings"] = ext.properties.bake_settings(b)  # a new scene: the CLI's defaults
    b.samples_set, b.samples = True, FAST["samples"]
    b.texels_per_unit_set, b.texels_per_unit = True, FAST["texels_per_unit"]
    b.max_size = FAST["max_size"]
    b.output_dir = str(work / "lightmaps")
    b.validate_spp = 4
    meshes = [ob for ob in sc.objects if ob.type == "MESH"]
    out["mesh_count"] = len(meshes)
    nodes_before = {m.name: sorted(n.name for n in m.node_tree.nodes) + sorted(
        f"{lk.from_node.name}:{lk.from_socket.identifier}>{lk.to_node.name}:{lk.to_socket.identifier}"
        for lk in m.node_tree.links) for m in bpy.data.materials if m.use_nodes}
    out["nodes_before"] = nodes_before

    out["unwrap"] = sorted(bpy.ops.baker.unwrap())
    lap("unwrap")
    out["bake"] = sorted(bpy.ops.baker.bake())
    lap("bake")
    out["meshes_without_uv"] = [ob.name for ob in meshes if "LightmapUV" not in ob.data.uv_layers]
    imgs = [i for i in bpy.data.images if i.name.startswith("baker_lightmap_")]
    out["image_means"] = [float(np.mean(np.array(i.pixels[:]).reshape(-1, 4)[:, :3])) for i in imgs]
    out["validate"] = sorted(bpy.ops.baker.validate())
    lap("validate")
    out["verdict"] = b.verdict
    out["texel_preview"] = sorted(bpy.ops.baker.texel_preview())
    checker = [tuple(n.inputs[1].default_value)[:2] for m in bpy.data.materials if m.use_nodes
               for n in m.node_tree.nodes if n.name.startswith("baker_preview.ShaderNodeVectorMath")]
    out["checker_scales"] = sorted(set(checker))
    out["layout_sizes"] = json.loads(b.layout)["sizes"]
    out["apply"] = sorted(bpy.ops.baker.apply())
    out["preview_images"] = sorted({n.image.name for m in bpy.data.materials if m.use_nodes
                                    for n in m.node_tree.nodes if n.type == "TEX_IMAGE" and n.image
                                    and n.name.startswith("baker_preview.")})
    out["preview_off"] = sorted(bpy.ops.baker.preview_off())
    out["preview_trace"] = {m.name: sorted(n.name for n in m.node_tree.nodes) + sorted(
        f"{lk.from_node.name}:{lk.from_socket.identifier}>{lk.to_node.name}:{lk.to_socket.identifier}"
        for lk in m.node_tree.links) for m in bpy.data.materials if m.use_nodes and m.name in nodes_before}
    bpy.ops.baker.apply()

    # settings survive save and reload
    b.bounces_set, b.bounces, b.denoise, b.method = True, 3, False, "radiosity"
    ob0 = bpy.data.objects["tallBox"]
    ob0.baker.texel_scale = 1.5
    out["settings_set"] = [b.bounces_set, b.bounces, b.denoise, b.method, b.output_dir, 1.5]
    bpy.ops.wm.save_mainfile()
    bpy.ops.wm.open_mainfile(filepath=str(blend), load_ui=False)
    sc, b = bpy.context.scene, bpy.context.scene.baker
    out["settings_after_reload"] = [b.bounces_set, b.bounces, b.denoise, b.method, b.output_dir,
                                    round(bpy.data.objects["tallBox"].baker.texel_scale, 6)]
    b.bounces_set, b.denoise, b.method = False, True, "path"
    # a layout remembers what it was made with: another texel density scale asks for a new unwrap
    out["stale_layout"] = ext.bridge.needs_unwrap(bpy.context)
    bpy.data.objects["tallBox"].baker.texel_scale = 1.0
    out["layout_current"] = not ext.bridge.needs_unwrap(bpy.context)

    # every panel's draw() headless, every setting shown
    out["panels_drawn"], shown = [], set()

    class Layout:
        active = enabled = True

        def __getattr__(self, name):  # row, column, box, split, ...: containers are layouts too
            return lambda *a, **k: self

        def prop(self, data, name, **k):
            shown.add(name)

        def operator(self, *a, **k):
            return type("Op", (), {})()

    for cls in ext.panels.CLASSES:
        cls.draw(type("P", (), {"layout": Layout()})(), bpy.context)
        out["panels_drawn"].append(cls.__name__)
    from baker import settings as table

    out["settings_not_shown"] = [s.name for s in table.SETTINGS if s.name not in shown] + [
        n for n in ("output_dir", "validate_after", "receive", "cast", "texel_scale") if n not in shown]

    # a background bake cancelled mid-way: the earlier lightmaps stay, on disk and in the file
    lm = Path(b.output_dir)

    def digest():
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(lm.iterdir()) if p.is_file()}

    before = digest()
    img = bpy.data.images["baker_lightmap_00"]
    pix_before = np.array(img.pixels[:])
    b.samples = 1 << 12  # minutes at this size: long enough to be stopped in the middle
    # the modal operator's own code, driven by hand: bpy as a module has no event loop, so the
    # timer and the Esc key arrive as events passed to modal()
    ops = ext.operators

    class Operator:
        start, finish = ops.BAKER_OT_bake.start, ops.BAKER_OT_bake.finish
        modal, _end = ops._JobOperator.modal, ops._JobOperator._end
        selected_only, _timer, reports = False, None, []

        def report(self, kind, message):
            self.reports.append((sorted(kind)[0], message))

    class Context:  # what modal() reads of a UI context
        scene, workspace, screen = bpy.context.scene, None, None
        window_manager = type("WM", (), {"event_timer_remove": lambda self, t: None})()

    def event(kind):
        return type("Event", (), {"type": kind, "value": "PRESS"})()

    op = Operator()
    op.job = op.start(bpy.context)
    t0, ret, stage = time.time(), {"RUNNING_MODAL"}, None
    while ret == {"RUNNING_MODAL"} and time.time() - t0 < 120:
        ret = op.modal(Context, event("TIMER"))
        if op.job.stage == "bake" and op.job.fraction > 0 and stage is None:
            stage = op.job.stage
            ret = op.modal(Context, event("ESC"))
        time.sleep(0.05)
    out["cancel"] = {"stage_when_cancelled": stage, "cancelled": op.job.cancelled and ret == {"CANCELLED"},
                     "reports": op.reports, "files_unchanged": digest() == before,
                     "image_unchanged": bool(np.array_equal(np.array(img.pixels[:]), pix_before))}
    lap("cancel")
    b.samples = FAST["samples"]

    # an error reaches the user as the one-line coded message (bpy.ops raises it)
    bpy.data.objects["shortBox"].baker.cast = False
    try:
        out["error"] = sorted(bpy.ops.baker.bake())
    except RuntimeError as e:
        out["error"] = str(e)
    bpy.data.objects["shortBox"].baker.cast = True

    # rebake one selected object
    from baker.io import read_exr
    from baker.scene import load

    old = read_exr(lm / "lightmap_00.exr")
    old_scene = load(lm / "scene.npz")
    for ob in sc.objects:
        ob.select_set(ob.name == "tallBox")
    b.seed = 7
    out["rebake"] = sorted(bpy.ops.baker.bake(selected_only=True))
    lap("rebake")
    new = read_exr(lm / "lightmap_00.exr")
    new_scene = load(lm / "scene.npz")
    manifest = json.loads((lm / "manifest.json").read_text())
    from baker.accel import Accel
    from baker.raster import leak_guard, rasterize
    from baker.rebake import layout_atlas

    atlas = layout_atlas(new_scene, ext.bridge.layout_of(sc))
    accel = Accel(new_scene.positions, new_scene.triangles)
    tx = leak_guard(new_scene, accel, rasterize(new_scene, atlas, 0))  # the texels a bake writes
    accel.close()
    sel = np.array([o.name == "tallBox" for o in new_scene.objects])[new_scene.tri_object][tx.triangle]
    A, B = old.reshape(-1, 3), new.reshape(-1, 3)
    others, mine = tx.pixel[~sel & tx.valid], tx.pixel[sel & tx.valid]
    out["rebake_check"] = {
        "others_identical": bool(np.array_equal(A[others], B[others])) and manifest.get("rebake") is not None,
        "sizes_kept": [list(s) for s in atlas.sizes] == [[a["width"], a["height"]] for a in manifest["atlases"]],
        "uvs_kept": bool(np.array_equal(old_scene.lightmap_uvs, new_scene.lightmap_uvs)),
        "selected_changed": float(np.mean(np.any(A[mine] != B[mine], axis=1))),
        "selected_mean_ratio": float(B[mine].mean() / max(A[mine].mean(), 1e-12)),
    }
    return out


if __name__ == "__main__":  # the subprocess of test_extension_end_to_end
    result = _session(sys.argv[1], sys.argv[2])
    print("RESULT " + json.dumps(result), flush=True)
    sys.stdout.flush()
    os._exit(0)  # skip bpy's slow teardown
