"""The Scene: plain numpy arrays that every stage after extraction reads. No bpy here.

All geometry is in world space, metres. Triangles of every object are concatenated; per-object
ranges say which belong to which object. Colours are linear Rec.709.

Saved as one ``.npz`` bundle (`save` / `load`): arrays as arrays, everything else as one JSON
string, so any process can load it without Blender.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np

from .errors import InputError
from .mapcheck import check_map

LIGHT_TYPES = ("POINT", "SPOT", "SUN", "AREA")
AREA_SHAPES = ("SQUARE", "RECTANGLE", "DISK", "ELLIPSE")


@dataclass(frozen=True)
class ObjectInfo:
    """One mesh object. Its triangles are ``tri_start : tri_start + tri_count`` of the scene,
    its vertices ``vert_start : vert_start + vert_count`` (triangles index global vertices).

    ``mesh_key``: objects with the same non-empty key have the same local-space mesh (same
    vertices and triangles in the same order; only the world matrix differs, a mirroring one
    included, where the triangles' corners 1 and 2 are swapped): linked duplicates, collection
    and geometry-nodes instances of one mesh. They may share one unwrap. "" (bundles written
    before it, OBJ files): the object shares nothing.
    ``skipped_edges``: loose edges of the evaluated mesh (two-vertex faces among them: Blender
    stores those as loose edges); they have no area and are not baked."""

    name: str
    tri_start: int
    tri_count: int
    vert_start: int
    vert_count: int
    bake: bool = True  # False: casts shadows and bounces light but gets no lightmap
    mesh_key: str = ""
    skipped_edges: int = 0


@dataclass(frozen=True)
class Material:
    """A surface as Cycles' Principled BSDF describes it (Blender 4.5 input names in brackets).

    Colours are linear Rec.709; texture indices index ``Scene.textures`` (-1: none), read
    through ``Scene.corner_uvs`` (one UV map per material).

    base_color:     (Base Color) albedo of the diffuse part, F0 of the metal, tint of the
                    transmitted light (sqrt(base) at each interface, so base through a pane);
                    ``base_color_texture`` multiplies it
    emission:       (Emission Color x Emission Strength) emitted radiance, W/(m^2 sr) per
                    channel; ``emission_texture`` multiplies it
    metallic:       (Metallic) 0..1, weight of the metal lobe (GGX, Cycles' F82-tint Fresnel:
                    F0 = base colour, F82 tint = specular tint)
    roughness:      (Roughness) 0..1 of every lobe; GGX alpha = roughness**2
    ior:            (IOR) of the dielectric reflection and of the transmission
    specular:       (Specular IOR Level) dielectric F0 = ((ior-1)/(ior+1))^2 x 2 x specular
                    (0.5: F0 from the IOR alone; 0: no dielectric reflection); Cycles turns
                    the scaled F0 back into an IOR for that reflection
    specular_tint:  (Specular Tint) multiplies the dielectric F0 (normal incidence; grazing
                    stays white)
    transmission:   (Transmission Weight) 0..1, weight of the refracting lobe (a solid glass
                    interface at ``ior``)
    alpha:          (Alpha) 0..1 coverage: 1 - alpha of the light passes straight through,
                    unchanged; ``alpha_texture`` multiplies it (its channel 0; all three
                    channels hold the alpha)
    fallback:       inputs baker could not read from the node tree and Cycles baked to images
                    (`baker.blender.material_bake`), e.g. ("Base Color", "Alpha")
    approximations: what baker reads differently from Cycles, one phrase each (coat, sheen,
                    subsurface, a textured roughness taken as its mean, ...)

    Lobe weights as in Cycles' Principled: metal x metallic, glass x (1 - metallic) x
    transmission, diffuse (Lambertian) x base x (1 - metallic) x (1 - transmission) layered
    under the dielectric reflection (it gets what that reflection leaves); everything,
    emission included, x alpha. Defaults are Cycles' Principled defaults but for ``specular``:
    0, so that a Material made in code (an OBJ's, a test's) is the Lambertian of its base colour
    unless it says otherwise (the Blender bridge sets every field it reads); `load` reads
    bundles written before these fields existed the same way (they were diffuse only).
    """

    name: str
    base_color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    base_color_texture: int = -1
    emission: tuple[float, float, float] = (0.0, 0.0, 0.0)
    emission_texture: int = -1
    metallic: float = 0.0
    roughness: float = 0.5
    ior: float = 1.5
    specular: float = 0.0
    specular_tint: tuple[float, float, float] = (1.0, 1.0, 1.0)
    transmission: float = 0.0
    alpha: float = 1.0
    alpha_texture: int = -1
    fallback: tuple[str, ...] = ()
    approximations: tuple[str, ...] = ()

    @property
    def is_emissive(self) -> bool:
        return max(self.emission) > 0.0

    @property
    def diffuse_weight(self) -> tuple[float, float, float]:
        """Constant diffuse albedo base x (1 - metallic) x (1 - transmission) x alpha (textures
        not applied; without the dielectric layer's own loss)."""
        k = (1.0 - self.metallic) * (1.0 - self.transmission) * self.alpha
        return tuple(float(c * k) for c in self.base_color)


@dataclass(frozen=True)
class Light:
    """A Blender light, with every parameter Cycles uses.

    ``matrix`` is the 4x4 world matrix (row-major, column vectors: p_world = M @ p_local).
    The light shines along its local -Z axis (spot, sun, area). ``power`` is W for point, spot
    and area lights and W/m^2 (irradiance) for a sun; ``color`` multiplies it.
    """

    name: str
    type: str  # one of LIGHT_TYPES
    color: tuple[float, float, float]
    power: float
    matrix: tuple[tuple[float, ...], ...]  # 4x4
    radius: float = 0.0  # point / spot: sphere radius (Blender's shadow_soft_size)
    spot_size: float = np.pi / 4  # full cone angle, radians
    spot_blend: float = 0.15
    shape: str = "SQUARE"  # area: one of AREA_SHAPES
    size: float = 1.0  # area: size along local X
    size_y: float = 1.0  # area: size along local Y (RECTANGLE, ELLIPSE)
    angle: float = 0.0  # sun: angular diameter, radians
    soft_falloff: bool = True  # point / spot: Blender 4's use_soft_falloff
    spread: float = np.pi  # area: spread angle, radians (pi = Lambertian)

    @property
    def position(self) -> np.ndarray:
        return np.array([row[3] for row in self.matrix[:3]], dtype=np.float64)

    @property
    def direction(self) -> np.ndarray:
        """Unit vector the light points along (world-space local -Z)."""
        m = np.array(self.matrix, dtype=np.float64)
        d = -m[:3, 2]
        return d / np.linalg.norm(d)


@dataclass(frozen=True)
class World:
    """The world: constant ``color`` or a lat-long ``texture`` (index into Scene.textures),
    times ``strength``. ``rotation`` is the Mapping node's Euler XYZ rotation (radians)."""

    color: tuple[float, float, float] = (0.0, 0.0, 0.0)
    strength: float = 1.0
    texture: int = -1
    rotation: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Camera:
    """A camera: 4x4 world matrix (looks along local -Z, +Y up), horizontal field of view
    (radians) and resolution."""

    name: str
    matrix: tuple[tuple[float, ...], ...]
    fov: float
    resolution: tuple[int, int] = (512, 512)


@dataclass(frozen=True)
class Scene:
    """A scene ready to bake.

    positions:      (V, 3) float32 world-space vertex positions
    triangles:      (T, 3) int32 indices into positions
    corner_normals: (T, 3, 3) float32 unit shading normal at each triangle corner
    corner_uvs:     (T, 3, 2) float32 material (texture) UV at each corner; zeros if none
    tri_object:     (T,) int32 index into ``objects``
    tri_material:   (T,) int32 index into ``materials``
    lightmap_uvs:   (T, 3, 2) float32 an existing ``LightmapUV`` layer, or None
    lightmap_atlas: (len(objects),) int32 atlas of each object for ``lightmap_uvs``, or None
    textures:       tuple of (H, W, 3) float32 linear images; row 0 is the top (v = 1)
    """

    positions: np.ndarray
    triangles: np.ndarray
    corner_normals: np.ndarray
    corner_uvs: np.ndarray
    tri_object: np.ndarray
    tri_material: np.ndarray
    objects: tuple[ObjectInfo, ...]
    materials: tuple[Material, ...]
    lights: tuple[Light, ...] = ()
    world: World = field(default_factory=World)
    cameras: tuple[Camera, ...] = ()
    textures: tuple[np.ndarray, ...] = ()
    lightmap_uvs: np.ndarray | None = None
    lightmap_atlas: np.ndarray | None = None
    source: str = ""  # the file it came from, if any

    @property
    def num_triangles(self) -> int:
        return int(self.triangles.shape[0])

    def object_triangles(self, index: int) -> slice:
        o = self.objects[index]
        return slice(o.tri_start, o.tri_start + o.tri_count)

    def triangle_positions(self) -> np.ndarray:
        """(T, 3, 3) float32 corner positions."""
        return self.positions[self.triangles]

    def triangle_albedo(self) -> np.ndarray:
        """(T, 3) float32 constant base colour of each triangle's material (textures ignored)."""
        colors = np.array([m.base_color for m in self.materials], dtype=np.float32).reshape(-1, 3)
        return colors[self.tri_material]

    def triangle_emission(self) -> np.ndarray:
        """(T, 3) float32 emitted radiance of each triangle."""
        em = np.array([m.emission for m in self.materials], dtype=np.float32).reshape(-1, 3)
        return em[self.tri_material]

    def with_lightmap_uvs(self, uvs: np.ndarray, atlas_of_object: np.ndarray) -> "Scene":
        return replace(self, lightmap_uvs=np.asarray(uvs, np.float32),
                       lightmap_atlas=np.asarray(atlas_of_object, np.int32))


def scene_notes(scene: Scene) -> list[str]:
    """What extraction read differently from Cycles or left out, for the manifest's warnings
    and the terminal: materials Cycles baked to images (`Material.fallback`), each kind of
    approximation with the materials it concerns, loose edges skipped. [] when none."""
    notes = []
    for m in scene.materials:
        if m.fallback:
            notes.append(f'material "{m.name}": {", ".join(m.fallback)} baked to images by Cycles '
                         "(a node tree baker cannot read)")
    kinds: dict[str, list[str]] = {}
    for m in scene.materials:
        for a in m.approximations:
            kinds.setdefault(a, []).append(m.name)
    for a, names in kinds.items():
        shown = ", ".join(f'"{n}"' for n in names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
        notes.append(f"material{'s' if len(names) > 1 else ''} {shown}: {a}")
    skipped = [(o.name, o.skipped_edges) for o in scene.objects if o.skipped_edges]
    if skipped:
        total = sum(n for _, n in skipped)
        where = ", ".join(f'"{n}" ({k})' for n, k in skipped[:5]) + (" ..." if len(skipped) > 5 else "")
        notes.append(f"{total} loose edge{'s' if total > 1 else ''} (two-vertex faces among them) have no "
                     f"area and are not baked: {where}")
    return notes


def triangle_areas(corners: np.ndarray) -> np.ndarray:
    """(T, 3, 3) corner positions (`Scene.triangle_positions` or a part of it) -> (T,) float64
    world areas."""
    p = corners.astype(np.float64)
    return 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)


# ----------------------------------------------------------------------------- validation

def _name_of(scene: Scene, tri: int) -> str:
    o = scene.objects[int(scene.tri_object[tri])]
    return f'object "{o.name}"'


def validate(scene: Scene) -> Scene:
    """Check a scene at the boundary; raise InputError naming the object and the fix.

    Returns the scene unchanged. Never repairs anything.
    """
    T = scene.num_triangles
    V = scene.positions.shape[0]
    if not scene.objects or T == 0:
        raise InputError("the scene has no mesh triangles to bake", subject="scene",
                         fix="add at least one mesh object with faces", code="E-EMPTY-SCENE")
    _shape(scene.positions, (V, 3), "positions")
    _shape(scene.triangles, (T, 3), "triangles")
    _shape(scene.corner_normals, (T, 3, 3), "corner_normals")
    _shape(scene.corner_uvs, (T, 3, 2), "corner_uvs")
    _shape(scene.tri_object, (T,), "tri_object")
    _shape(scene.tri_material, (T,), "tri_material")
    for o in scene.objects:
        if o.tri_count == 0:
            raise InputError("the mesh has no faces", subject=f'object "{o.name}"',
                             fix="delete the object or give it faces", code="E-EMPTY-MESH")
    bad = ~np.isfinite(scene.positions).all(axis=1)
    if bad.any():
        vi = np.flatnonzero(bad)
        owner = _object_of_vertex(scene, int(vi[0]))
        n = int(bad.sum())
        raise InputError(f"{n} vertex{'es are' if n > 1 else ' is'} NaN or infinite (vertex "
                         f"{int(vi[0]) - scene.objects[owner].vert_start})",
                         subject=f'object "{scene.objects[owner].name}"',
                         fix="fix the mesh or exclude the object", code="E-NAN-VERTEX")
    if T and (scene.triangles.min() < 0 or scene.triangles.max() >= V):
        t = int(np.flatnonzero((scene.triangles < 0).any(1) | (scene.triangles >= V).any(1))[0])
        raise InputError(f"triangle {t - scene.objects[scene.tri_object[t]].tri_start} refers to a "
                         f"vertex that does not exist (index {scene.triangles[t].tolist()}, "
                         f"{V} vertices)", subject=_name_of(scene, t),
                         fix="fix the face indices of the mesh", code="E-BAD-INDEX")
    if scene.tri_material.min() < 0 or scene.tri_material.max() >= len(scene.materials):
        raise InputError("a triangle refers to a missing material", subject="scene",
                         fix="assign a material to every face", code="E-BAD-MATERIAL")
    for m in scene.materials:
        _check_material(m, len(scene.textures), scene.world.texture)
    area2 = 2.0 * triangle_areas(scene.triangle_positions())
    ext = float(np.ptp(scene.positions, axis=0).max()) if V else 0.0
    degenerate = area2 <= (1e-12 * max(ext, 1e-6) ** 2)
    for i, o in enumerate(scene.objects):
        if degenerate[scene.object_triangles(i)].all():
            raise InputError("every face has zero area", subject=f'object "{o.name}"',
                             fix="fix the mesh (merge by distance, dissolve degenerate) or delete it",
                             code="E-DEGENERATE-MESH")
    for tex_i, tex in enumerate(scene.textures):
        if tex_i == scene.world.texture:
            check_map(tex)  # E-BAD-ENVMAP / E-NAN-ENVMAP / E-NEGATIVE-ENVMAP (material), subject "world"
            continue
        if tex.ndim != 3 or tex.shape[2] != 3 or tex.shape[0] < 1 or tex.shape[1] < 1:
            raise InputError(f"image {tex_i} has shape {tex.shape}, expected (H, W, 3)",
                             subject="texture", fix="use an RGB image", code="E-BAD-IMAGE")
        if not np.isfinite(tex).all():
            raise InputError(f"image {tex_i} contains NaN or infinite pixels", subject="texture",
                             fix="fix or replace the image", code="E-NAN-IMAGE")
    return scene


_UNIT_FIELDS = ("metallic", "roughness", "transmission", "alpha")
_TEXTURE_FIELDS = ("base_color_texture", "emission_texture", "alpha_texture")


def _check_material(m: Material, n_textures: int, world_texture: int) -> None:
    """InputError E-BAD-MATERIAL for a material whose values Cycles could not have given."""
    subject = f'material "{m.name}"'
    colours = {"base_color": m.base_color, "emission": m.emission, "specular_tint": m.specular_tint}
    for name, c in colours.items():
        if len(c) != 3 or not all(math.isfinite(x) and x >= 0 for x in c):
            raise InputError(f"{name} {tuple(c)} is not three finite values >= 0", subject=subject,
                             fix="fix the material's colour", code="E-BAD-MATERIAL")
    for name in _UNIT_FIELDS:
        v = getattr(m, name)
        if not (math.isfinite(v) and 0.0 <= v <= 1.0):
            raise InputError(f"{name} {v} is outside [0, 1]", subject=subject,
                             fix=f"set the material's {name} between 0 and 1", code="E-BAD-MATERIAL")
    if not (math.isfinite(m.ior) and m.ior > 0) or not (math.isfinite(m.specular) and m.specular >= 0):
        raise InputError(f"ior {m.ior} / specular {m.specular}: the IOR must be > 0 and the specular "
                         "level >= 0", subject=subject, fix="fix the material's IOR or Specular IOR Level",
                         code="E-BAD-MATERIAL")
    for name in _TEXTURE_FIELDS:
        t = getattr(m, name)
        if t != -1 and not (0 <= t < n_textures and t != world_texture):
            raise InputError(f"{name} {t} names no image ({n_textures} textures)", subject=subject,
                             fix="re-extract the scene", code="E-BAD-MATERIAL")


def _shape(a: np.ndarray, shape: tuple, name: str) -> None:
    if a.shape != shape:
        raise InputError(f"{name} has shape {a.shape}, expected {shape}", subject="scene",
                         code="E-BAD-SCENE")


def _object_of_vertex(scene: Scene, v: int) -> int:
    for i, o in enumerate(scene.objects):
        if o.vert_start <= v < o.vert_start + o.vert_count:
            return i
    return 0


# ----------------------------------------------------------------------------- bundle I/O

_ARRAYS = ("positions", "triangles", "corner_normals", "corner_uvs", "tri_object", "tri_material",
           "lightmap_uvs", "lightmap_atlas")


def save(scene: Scene, path: str | Path) -> None:
    """Write the scene as one .npz bundle (atomically)."""
    from .io import atomic_path

    meta = {
        "objects": [asdict(o) for o in scene.objects],
        "materials": [asdict(m) for m in scene.materials],
        "lights": [asdict(light) for light in scene.lights],
        "world": asdict(scene.world),
        "cameras": [asdict(c) for c in scene.cameras],
        "num_textures": len(scene.textures),
        "source": scene.source,
    }
    arrays = {k: getattr(scene, k) for k in _ARRAYS if getattr(scene, k) is not None}
    for i, t in enumerate(scene.textures):
        arrays[f"texture_{i}"] = t
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)


def _tupleize(x):
    if isinstance(x, list):
        return tuple(_tupleize(v) for v in x)
    return x


def _make(cls, d: dict):
    names = {f.name for f in fields(cls)}
    return cls(**{k: _tupleize(v) for k, v in d.items() if k in names})


def load(path: str | Path) -> Scene:
    """Read a bundle written by `save`."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            arrays = {k: z[k] for k in _ARRAYS if k in z.files}
            textures = tuple(z[f"texture_{i}"] for i in range(meta["num_textures"]))
    except (OSError, ValueError, KeyError) as e:
        raise InputError(f"not a baker scene bundle ({e})", subject=f'file "{path}"',
                         fix="write it with baker.scene.save", code="E-BAD-BUNDLE") from None
    return Scene(
        objects=tuple(_make(ObjectInfo, o) for o in meta["objects"]),
        materials=tuple(_make(Material, {"specular": 0.0, **m}) for m in meta["materials"]),
        lights=tuple(_make(Light, light) for light in meta["lights"]),
        world=_make(World, meta["world"]),
        cameras=tuple(_make(Camera, c) for c in meta["cameras"]),
        textures=textures,
        source=meta.get("source", ""),
        lightmap_uvs=arrays.get("lightmap_uvs"),
        lightmap_atlas=arrays.get("lightmap_atlas"),
        **{k: arrays[k] for k in _ARRAYS[:6]},
    )


def from_objects(meshes: list[dict], materials: list[Material], **kw) -> Scene:
    """Build a Scene from per-object pieces (the shared path of every extractor).

    Each mesh dict: ``name``; ``positions`` (V,3); ``triangles`` (T,3) local indices;
    ``material`` (T,) indices into ``materials``; optional ``corner_normals`` (T,3,3) (else
    flat normals), ``corner_uvs`` (T,3,2), ``lightmap_uvs`` (T,3,2), ``bake`` (bool).
    """
    pos, tris, cn, cu, to, tm, lm = [], [], [], [], [], [], []
    objects = []
    v0 = t0 = 0
    any_lm = all(m.get("lightmap_uvs") is not None for m in meshes) and bool(meshes)
    for i, m in enumerate(meshes):
        p = np.asarray(m["positions"], np.float32).reshape(-1, 3)
        t = np.asarray(m["triangles"], np.int64).reshape(-1, 3)
        n = m.get("corner_normals")
        if n is None:
            n = _flat_normals(p, t)
        uv = m.get("corner_uvs")
        if uv is None:
            uv = np.zeros((len(t), 3, 2), np.float32)
        pos.append(p)
        tris.append((t + v0).astype(np.int32))
        cn.append(np.asarray(n, np.float32).reshape(-1, 3, 3))
        cu.append(np.asarray(uv, np.float32).reshape(-1, 3, 2))
        to.append(np.full(len(t), i, np.int32))
        tm.append(np.asarray(m["material"], np.int32).reshape(-1))
        if any_lm:
            lm.append(np.asarray(m["lightmap_uvs"], np.float32).reshape(-1, 3, 2))
        objects.append(ObjectInfo(m["name"], t0, len(t), v0, len(p), bool(m.get("bake", True))))
        v0 += len(p)
        t0 += len(t)
    def cat(xs, shape, dt):
        return np.concatenate(xs).astype(dt) if xs else np.zeros(shape, dt)

    return Scene(
        positions=cat(pos, (0, 3), np.float32),
        triangles=cat(tris, (0, 3), np.int32),
        corner_normals=cat(cn, (0, 3, 3), np.float32),
        corner_uvs=cat(cu, (0, 3, 2), np.float32),
        tri_object=cat(to, (0,), np.int32),
        tri_material=cat(tm, (0,), np.int32),
        objects=tuple(objects),
        materials=tuple(materials),
        lightmap_uvs=cat(lm, (0, 3, 2), np.float32) if any_lm else None,
        **kw,
    )


def _flat_normals(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    tp = p[t].astype(np.float64)
    with np.errstate(invalid="ignore", over="ignore"):  # NaN input is reported by validate
        n = np.cross(tp[:, 1] - tp[:, 0], tp[:, 2] - tp[:, 0])
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        n = np.where(ln > 0, n / np.where(ln > 0, ln, 1), np.array([0.0, 0.0, 1.0]))
    return np.repeat(n[:, None, :], 3, axis=1).astype(np.float32)
