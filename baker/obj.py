"""Wavefront OBJ/MTL reader (no bpy): groups or objects become scene objects.

Reads ``v``, ``vt``, ``vn``, ``f`` (polygons fan-triangulated, negative indices), ``g``/``o``,
``usemtl``, ``mtllib`` (objects: see `_object_names`); from MTL ``Kd``, ``Ke`` and ``map_Kd``.
Coordinates are kept as they are in the file (no axis conversion). What Blender's importer
accepts but has no area is skipped and counted, not refused: two-vertex faces and ``l`` lines
(loose edges: ``ObjectInfo.skipped_edges`` of the object they belong to), one-vertex faces and
``p`` points (the ``report``). Anything unparsable raises `InputError` with the line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError
from .scene import Material, Scene, from_objects, validate


def _floats(parts: list[str], n: int, where: str) -> list[float]:
    try:
        vals = [float(x) for x in parts[:n]]
    except ValueError:
        raise InputError(f"expected {n} numbers, got {' '.join(parts)!r}", subject=where,
                         fix="fix the file", code="E-BAD-OBJ") from None
    if len(vals) < n:
        raise InputError(f"expected {n} numbers, got {len(vals)}", subject=where,
                         fix="fix the file", code="E-BAD-OBJ")
    return vals


def _statements(text: str, path: Path):
    """(keyword, arguments, 'file "name" line N') for every non-empty, non-comment line."""
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.split("#", 1)[0].strip()
        if line:
            key, *rest = line.split()
            yield key, rest, f'file "{path.name}" line {lineno}'


def read_mtl(path: Path) -> dict[str, dict]:
    """{material name: {"Kd": (3,), "Ke": (3,), "map_Kd": Path | None}}"""
    mats: dict[str, dict] = {}
    cur = None
    try:
        text = path.read_text(errors="replace")
    except OSError as e:
        raise InputError(f"cannot read ({e.strerror})", subject=f'file "{path}"',
                         code="E-NO-FILE") from None
    for key, rest, where in _statements(text, path):
        if key == "newmtl":
            cur = mats.setdefault(" ".join(rest) or f"material{len(mats)}",
                                  {"Kd": (0.8, 0.8, 0.8), "Ke": (0.0, 0.0, 0.0), "map_Kd": None})
        elif cur is None:
            continue
        elif key in ("Kd", "Ke"):
            vals = _floats(rest, 3 if len(rest) >= 3 else 1, where)
            cur[key] = tuple(vals * 3)[:3] if len(vals) == 1 else tuple(vals)
        elif key == "map_Kd" and rest:
            cur["map_Kd"] = path.parent / rest[-1]
    return mats


def _find_mtl(obj_path: Path, name: str) -> Path | None:
    p = obj_path.parent / name
    if p.is_file():
        return p
    alt = obj_path.parent / Path(name).name  # files often name a folder they were moved out of
    return alt if alt.is_file() else None


def _load_texture(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        img = np.asarray(Image.open(path).convert("RGB"), np.float32) / 255.0
    except Exception as e:  # PIL raises many kinds
        raise InputError(f"cannot read the image ({e})", subject=f'image "{path}"',
                         fix="fix the path in the .mtl or convert the image", code="E-BAD-IMAGE") from None
    from .io import srgb_decode

    return srgb_decode(img).astype(np.float32)


def _vertex_index(c: str, n: int, where: str) -> int:
    """0-based position index of one ``l``/``p``/face corner token ('3', '3/1', '-2//4')."""
    try:
        i = int(c.split("/")[0])
    except ValueError:
        raise InputError(f"bad vertex index {c!r}", subject=where, fix="fix the file", code="E-BAD-OBJ") from None
    j = i - 1 if i > 0 else n + i
    if i == 0 or not 0 <= j < n:
        raise InputError(f"vertex index {i} is out of range ({n} defined)", subject=where,
                         fix="fix the indices", code="E-BAD-INDEX")
    return j


def load_obj(path: str | Path, report: dict | None = None) -> Scene:
    """Read an OBJ (and its MTL) into a validated Scene.

    report: if given, filled with what was skipped: ``{"two_vertex_faces": n, "lines": n
    (line segments of ``l`` statements), "points": n (``p`` vertices and one-vertex faces)}``.
    The loose edges (two-vertex faces and line segments) are also counted in each object's
    ``ObjectInfo.skipped_edges``: the object of their group and material, else the first of
    their group, else the first object."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found", subject=f'file "{path}"',
                         fix="check the path", code="E-NO-FILE")
    try:
        text = path.read_text(errors="strict")
    except UnicodeDecodeError:
        raise InputError("not a text OBJ file", subject=f'file "{path}"',
                         fix="export the mesh as OBJ", code="E-BAD-OBJ") from None
    v, vt, vn = [], [], []
    groups: dict[tuple, dict] = {}
    order: list[tuple] = []
    mtl: dict[str, dict] = {}
    cur_group, cur_mat = "default", None
    skipped: dict[tuple, int] = {}  # (group, material) -> loose edges
    counts = {"two_vertex_faces": 0, "lines": 0, "points": 0}

    def group():
        key = (cur_group, cur_mat)
        if key not in groups:
            groups[key] = {"faces": [], "mats": []}
            order.append(key)
        return groups[key]

    for key, rest, where in _statements(text, path):
        if key == "v":
            v.append(_floats(rest, 3, where))
        elif key == "vt":
            vt.append((_floats(rest, 2, where) if len(rest) >= 2 else _floats(rest, 1, where) + [0.0]))
        elif key == "vn":
            vn.append(_floats(rest, 3, where))
        elif key in ("g", "o"):
            cur_group = " ".join(rest) or "default"
        elif key == "usemtl":
            cur_mat = " ".join(rest)
        elif key == "mtllib":
            for name in rest:
                p = _find_mtl(path, name)
                if p is not None:
                    mtl.update(read_mtl(p))
        elif key in ("l", "p") or (key == "f" and len(rest) < 3):
            # loose edges and points: Blender's importer keeps them as edges / vertices, which
            # have no area to bake; checked, counted and skipped
            ids = [_vertex_index(c, len(v), where) for c in rest]
            if key == "p" or len(ids) == 1:
                counts["points"] += len(ids)
            elif ids:
                n_edges = len(ids) - 1
                counts["two_vertex_faces" if key == "f" else "lines"] += 1 if key == "f" else n_edges
                skipped[(cur_group, cur_mat)] = skipped.get((cur_group, cur_mat), 0) + n_edges
        elif key == "f":
            corners = []
            for c in rest:
                idx = c.split("/")
                try:
                    ids = [int(x) if x else 0 for x in idx[:3]] + [0] * (3 - len(idx[:3]))
                except ValueError:
                    raise InputError(f"bad face index {c!r}", subject=where, fix="fix the file",
                                     code="E-BAD-OBJ") from None
                sizes = (len(v), len(vt), len(vn))
                res = []
                for k, (i, n) in enumerate(zip(ids, sizes)):
                    if i == 0:
                        if k == 0:
                            raise InputError("face vertex index 0", subject=where,
                                             fix="OBJ indices start at 1", code="E-BAD-INDEX")
                        res.append(-1)
                    else:
                        j = i - 1 if i > 0 else n + i
                        if not 0 <= j < n:
                            raise InputError(f"face index {i} is out of range ({n} defined)",
                                             subject=where, fix="fix the face indices",
                                             code="E-BAD-INDEX")
                        res.append(j)
                corners.append(res)
            g = group()
            for k in range(1, len(corners) - 1):  # fan triangulation
                g["faces"].append((corners[0], corners[k], corners[k + 1]))
                g["mats"].append(cur_mat)

    mat_names = [n for n in dict.fromkeys(m for g in groups.values() for m in g["mats"])]
    materials, mat_index, textures = [], {}, []
    for n in mat_names:
        d = mtl.get(n or "", {"Kd": (0.8, 0.8, 0.8), "Ke": (0.0, 0.0, 0.0), "map_Kd": None})
        tex = -1
        if d["map_Kd"] is not None:
            textures.append(_load_texture(d["map_Kd"]))
            tex = len(textures) - 1
        mat_index[n] = len(materials)
        materials.append(Material(name=n or "default", base_color=(1.0, 1.0, 1.0) if tex >= 0 else
                                  tuple(float(x) for x in d["Kd"]), base_color_texture=tex,
                                  emission=tuple(float(x) for x in d["Ke"])))
    P = np.asarray(v, np.float64).reshape(-1, 3)
    UV = np.asarray(vt, np.float64).reshape(-1, 2)
    N = np.asarray(vn, np.float64).reshape(-1, 3)
    meshes = []
    names = _object_names(order)
    for key in order:
        g = groups[key]
        name = names[key]
        f = np.asarray(g["faces"], np.int64)  # (T, 3 corners, 3 kinds)
        used, local = np.unique(f[:, :, 0], return_inverse=True)
        mesh = {"name": name, "positions": P[used], "triangles": local.reshape(-1, 3),
                "material": [mat_index[m] for m in g["mats"]]}
        if len(vn) and (f[:, :, 2] >= 0).all():
            n = N[f[:, :, 2]]
            ln = np.linalg.norm(n, axis=-1, keepdims=True)
            mesh["corner_normals"] = np.where(ln > 0, n / np.where(ln > 0, ln, 1), 0)
        if len(vt) and (f[:, :, 1] >= 0).all():
            mesh["corner_uvs"] = UV[f[:, :, 1]]
        meshes.append(mesh)
    if not meshes:
        raise InputError("the file has no faces", subject=f'file "{path}"',
                         fix="export a mesh with faces", code="E-EMPTY-SCENE")
    scene = from_objects(meshes, materials, textures=tuple(textures), source=str(path))
    if skipped:
        scene = _with_skipped_edges(scene, order, skipped)
    if report is not None:
        report.update(counts)
    return validate(_fix_flat_normals(scene))


def _with_skipped_edges(scene: Scene, order: list[tuple], skipped: dict[tuple, int]) -> Scene:
    """``ObjectInfo.skipped_edges`` from the loose edges counted per (group, material)."""
    from dataclasses import replace

    per = [0] * len(order)
    for key, n in skipped.items():
        if key in order:
            k = order.index(key)
        else:
            k = next((j for j, o in enumerate(order) if o[0] == key[0]), 0)
        per[k] += n
    objects = tuple(replace(o, skipped_edges=o.skipped_edges + n) if n else o
                    for o, n in zip(scene.objects, per))
    return replace(scene, objects=objects)


def _object_names(pieces: list[tuple]) -> dict[tuple, str]:
    """Objects are the (group, material) pieces of the file. Name them after their material
    when every material belongs to one piece (files written one material per object, some with
    ``g`` lines after the faces they name, like the Cornell box); else after the group, with
    the material appended where a group holds several."""
    mats = [m for _, m in pieces]
    if all(m for m in mats) and len(set(mats)) == len(mats):
        return {p: p[1] for p in pieces}
    per_group: dict[str, int] = {}
    for g, _ in pieces:
        per_group[g] = per_group.get(g, 0) + 1
    return {(g, m): g if per_group[g] == 1 else f"{g}.{m}" for g, m in pieces}


def _fix_flat_normals(scene: Scene) -> Scene:
    """OBJ files without ``vn`` get flat normals from `from_objects`; files whose ``vn`` are
    zero keep them zero, which `validate` does not catch, so fall back to flat there."""
    n = scene.corner_normals
    bad = np.linalg.norm(n, axis=-1) < 1e-8
    if not bad.any():
        return scene
    from dataclasses import replace

    from .scene import _flat_normals

    flat = _flat_normals(scene.positions, scene.triangles)
    return replace(scene, corner_normals=np.where(bad[..., None], flat, n).astype(np.float32))
