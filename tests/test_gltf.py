"""``baker export-gltf`` (baker/blender/gltf.py): the .glb re-imports into Blender with two UV
maps (the lightmap UVs second) and the lightmap textures; atlas index and UV scale / offset in
the manifest and the node extras.

The export and the re-import run in a subprocess that leaves with os._exit: after a bake and
a glTF export in one process, bpy's teardown can wait forever on its delayed-close thread
(seen with bpy 4.5: GlobalState::~GlobalState in a condition-variable destroy)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.blender


def _check(bake_dir: str, out: str) -> dict:
    """The subprocess: export through the CLI, re-import into an empty Blender, report."""
    import bpy
    import numpy as np

    from baker.cli import main

    status = main(["export-gltf", bake_dir, "--out", out])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.import_scene.gltf(filepath=f"{out}/scene.glb")
    objects = {}
    for ob in bpy.context.scene.objects:
        if ob.type != "MESH":
            continue
        extras = ob.get("baker_lightmap")
        imgs = sorted({n.image.name for mat in ob.data.materials if mat for n in mat.node_tree.nodes
                       if n.type == "TEX_IMAGE" and n.image is not None})
        uv = np.empty(len(ob.data.loops) * 2, np.float32)
        ob.data.uv_layers[-1].data.foreach_get("uv", uv)
        objects[ob.name] = {"uv_layers": len(ob.data.uv_layers), "images": imgs,
                            "atlas": None if extras is None else int(extras["atlas"]),
                            "scale_offset": None if extras is None else list(extras["uv_scale_offset"]),
                            "uv_range": [float(uv.min()), float(uv.max())]}
    return {"status": status, "objects": objects}


def test_glb_reimports_with_two_uv_maps_and_the_lightmaps(tmp_path):
    import baker
    from conftest import CORNELL_BLEND, REPO

    baker.bake(CORNELL_BLEND, out=tmp_path / "b", samples=1, denoise=False, texels_per_unit=8)
    code = (f"import json, os, sys\nsys.path.insert(0, {str(REPO / 'tests')!r})\n"
            "from test_gltf import _check\n"
            f"print('RESULT ' + json.dumps(_check({str(tmp_path / 'b')!r}, {str(tmp_path / 'g')!r})), flush=True)\n"
            "os._exit(0)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=REPO)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")]
    assert line, r.stderr[-3000:]
    got = json.loads(line[0][len("RESULT "):])
    assert got["status"] == 0
    m = json.loads((tmp_path / "g" / "manifest.json").read_text())
    assert m["objects"] and all(o["uv_scale_offset"] == [1.0, 1.0, 0.0, 0.0] for o in m["objects"])
    for a in m["atlases"]:
        assert (tmp_path / "g" / a["file"]).is_file() and (tmp_path / "g" / a["preview"]).is_file()
    for o in m["objects"]:
        ob = got["objects"][o["name"]]
        assert ob["uv_layers"] == 2, o["name"]
        assert ob["atlas"] == o["atlas"] and ob["scale_offset"] == [1.0, 1.0, 0.0, 0.0]
        assert any(i.startswith("lightmap_") for i in ob["images"]), ob
        assert 0.0 <= ob["uv_range"][0] and ob["uv_range"][1] <= 1.0


def test_uv_layer_name_is_extracts():
    from baker.blender import extract, gltf

    assert gltf.LIGHTMAP_UV == extract.LIGHTMAP_UV
