"""Small analytic scenes built in code (no files, no bpy)."""

from __future__ import annotations

import numpy as np

from baker.scene import Material, from_objects


def mat4(pos, rot=None):
    m = np.eye(4)
    if rot is not None:
        m[:3, :3] = rot
    m[:3, 3] = pos
    return tuple(map(tuple, m))


def quad(name, center, half, normal_z=1.0, material=0, z=None):
    """Axis-aligned square in the plane z = center[2], normal +Z (or -Z with normal_z=-1)."""
    cx, cy, cz = center
    p = [[cx - half, cy - half, cz], [cx + half, cy - half, cz], [cx + half, cy + half, cz],
         [cx - half, cy + half, cz]]
    t = [[0, 1, 2], [0, 2, 3]] if normal_z > 0 else [[0, 2, 1], [0, 3, 2]]
    return dict(name=name, positions=p, triangles=t, material=[material, material])


def box_inside(name, half=1.0, material=0):
    """Closed cube [-half, half]^3 with normals pointing inwards (12 triangles)."""
    h = half
    v = np.array([[x, y, z] for x in (-h, h) for y in (-h, h) for z in (-h, h)], float)
    faces = [[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]]
    tris = []
    for a, b, c, d in faces:
        tris += [[a, b, c], [a, c, d]]
    tris = np.array(tris)
    # orient inwards: normal must point towards the centre
    p = v[tris]
    n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    out = np.einsum("ij,ij->i", n, p.mean(1)) > 0
    tris[out] = tris[out][:, ::-1]
    return dict(name=name, positions=v, triangles=tris, material=[material] * 12)


def plane_scene(lights=(), extra=(), materials=None, half=5.0, **kw):
    mats = materials or [Material("grey", (0.8, 0.8, 0.8))]
    return from_objects([quad("plane", (0, 0, 0), half)] + list(extra), mats, lights=tuple(lights), **kw)


def rect_form_factor(a, b, d):
    """Differential area on the axis through a corner of an a x b rectangle parallel to it at
    distance d: point-to-rectangle form factor (so E = pi L F)."""
    X, Y = a / d, b / d
    return (X / np.sqrt(1 + X * X) * np.arctan(Y / np.sqrt(1 + X * X))
            + Y / np.sqrt(1 + Y * Y) * np.arctan(X / np.sqrt(1 + Y * Y))) / (2 * np.pi)


def centred_rect_ff(a, b, d):
    """Form factor to an a x b rectangle centred on the axis."""
    return 4 * rect_form_factor(a / 2, b / 2, d)
