"""Test fixtures: a tiny OBJ reader (positions + faces, one object per ``o``/``g``) and
simple synthetic scenes. Kept local so these tests do not depend on baker.obj."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from baker.scene import Material, from_objects

REPO = Path(__file__).resolve().parents[1]
XATLAS_MODELS = REPO / "tests" / "fixtures" / "xatlas_models"  # xatlas' test meshes (MIT, LICENSE.xatlas)
CORNELL = REPO / "baker" / "data" / "CornellBox-Original.obj"


def read_obj(path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """[(name, positions (V,3) float32, triangles (T,3) int64 local)], one part per group or
    material run (named after the material when there is one: the Cornell box declares its
    groups after their faces)."""
    verts, groups = [], []
    name, faces = "default", []
    for line in open(path):
        s = line.split()
        if not s:
            continue
        if s[0] == "v":
            verts.append([float(x) for x in s[1:4]])
        elif s[0] in ("o", "g", "usemtl"):  # a new part at every group or material change
            new = s[1] if len(s) > 1 else "default"
            if faces:
                groups.append((name, faces))
            name, faces = new, []
        elif s[0] == "f":
            idx = [int(t.split("/")[0]) for t in s[1:]]
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
    if faces:
        groups.append((name, faces))
    V = np.array(verts, np.float32)
    out = []
    for name, f in groups:
        f = np.array(f, np.int64)
        used, inv = np.unique(f, return_inverse=True)
        out.append((name, V[used], inv.reshape(-1, 3)))
    return out


def scene_from_parts(parts, bake=None):
    meshes = [{"name": n, "positions": p, "triangles": t, "material": np.zeros(len(t), np.int32),
               "bake": True if bake is None else bake[i]} for i, (n, p, t) in enumerate(parts)]
    return from_objects(meshes, [Material("m")])


def obj_scene(path):
    return scene_from_parts(read_obj(path))


def components(positions, triangles):
    """Split one mesh into connected components (by shared vertices) -> parts."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    T = len(triangles)
    rows = np.repeat(np.arange(T), 3)
    g = coo_matrix((np.ones(3 * T), (rows, triangles.reshape(-1))), shape=(T, len(positions)))
    n, lab = connected_components((g @ g.T).tocsr(), directed=False)
    parts = []
    for c in range(n):
        t = triangles[lab == c]
        used, inv = np.unique(t, return_inverse=True)
        parts.append((f"part{c}", positions[used], inv.reshape(-1, 3)))
    return parts


def quad(name, corners):
    """A quad object from 4 corners (counter-clockwise seen from the front)."""
    return (name, np.asarray(corners, np.float32), np.array([[0, 1, 2], [0, 2, 3]]))


def box(name, lo, hi):
    """A closed axis-aligned box with outward-facing triangles."""
    lo, hi = np.asarray(lo, np.float32), np.asarray(hi, np.float32)
    c = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], np.float32)
    p = lo + c * (hi - lo)
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    t = [[a, b, cc] for a, b, cc, d in quads] + [[a, cc, d] for a, b, cc, d in quads]
    return (name, p, np.array(t))


# -- fault injection for the worker isolation tests (imported by spawned workers) --------

def hang(positions, triangles, options):
    time.sleep(60)


def crash(positions, triangles, options):
    os._exit(3)


def crash_packing(uv_meshes, tpu, padding, resolution):
    os._exit(3)
