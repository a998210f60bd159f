"""Cycles' side of a validation: `Reference` (texel seeds and camera renders), what it is
computed from (`reference_key`), computing it (`compute_reference`), finding a cached one, and
the bounce limit it is computed at (`bounce_cap`, `reference_bounces`)."""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..settings import MAX_BOUNCES as UNBOUNDED_BOUNCES  # Cycles' max_bounces maximum (1024)
from .bake import Bake
from .defaults import DEFAULT_SPP, RESOLUTION, SEEDS

REFERENCE_FILE = "reference.npz"
REFERENCE_UNBOUNDED_FILE = "reference_unbounded.npz"  # a capped bake's unbounded reference
OLD_DEFAULT_BOUNCES = 8  # manifests without "bounces" predate unbounded bakes: baked at 8
TRUNCATION_SEEDS = 2  # seeds of the unbounded reference (it only has to give one mean)


@dataclass
class Reference:
    """Cycles' side, cached between validations of bakes of the same ``lightmapped.blend``.

    texel_seeds: per atlas, (K, H, W, 3) float32 Cycles Diffuse bakes, one per seed
    cameras:     {camera name: (H, W, 3) float32 scene-linear diffuse render}
    key:         what it was computed from (blend hash, sizes, samples, Cycles' bounce
                 limit, ...); `reference_key`, plus the seeds it got
    """

    texel_seeds: list
    cameras: dict
    key: dict
    seconds: dict = field(default_factory=dict)

    def save(self, path: Path) -> None:
        from ..io import atomic_path

        arrays = {f"atlas_{i}": a for i, a in enumerate(self.texel_seeds)}
        names = list(self.cameras)
        arrays.update({f"camera_{i}": self.cameras[n] for i, n in enumerate(names)})
        meta = {"key": self.key, "cameras": names, "atlases": len(self.texel_seeds),
                "seconds": self.seconds}
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, meta=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def load(cls, path: Path) -> "Reference | None":
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                seeds = [z[f"atlas_{i}"] for i in range(meta["atlases"])]
                cams = {n: z[f"camera_{i}"] for i, n in enumerate(meta["cameras"])}
        except (OSError, ValueError, KeyError):
            return None
        return cls(seeds, cams, meta["key"], meta.get("seconds", {}))


def bounce_cap(settings: dict) -> int | None:
    """The bake's bounce cap from its manifest ``settings``; None for an unbounded bake.

    ``bounces`` null is unbounded (Russian roulette ends the paths), and so is a cap of
    UNBOUNDED_BOUNCES or more (the bake's own path length limit); a missing ``bounces`` is a
    manifest written before bakes were unbounded, when every bake was capped at
    OLD_DEFAULT_BOUNCES."""
    if "bounces" not in settings:
        return OLD_DEFAULT_BOUNCES
    b = settings["bounces"]
    return None if b is None or int(b) >= UNBOUNDED_BOUNCES else int(b)


def reference_bounces(settings: dict) -> int:
    """Cycles' total and diffuse bounce limit for the reference of a bake with manifest
    ``settings``: the bake's cap, UNBOUNDED_BOUNCES for an unbounded bake."""
    cap = bounce_cap(settings)
    return UNBOUNDED_BOUNCES if cap is None else cap


def reference_key(bake: Bake, spp: int, resolution: int, bounces: int | None = None) -> dict:
    """What a reference is computed from; ``bounces`` is Cycles' bounce limit (default
    `reference_bounces` of the bake). A reference is reused only when its key is equal."""
    if bounces is None:
        bounces = reference_bounces(bake.manifest["settings"])
    h = hashlib.sha256()
    with open(bake.blend, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return {"blend_sha256": h.hexdigest(), "sizes": [list(s) for s in bake.atlas.sizes],
            "spp": int(spp), "bounces": int(bounces),
            "resolution": int(resolution), "camera_denoise": True,
            "reference_version": 2}  # 2: real materials (1: reduced to diffuse)


def compute_reference(bake: Bake, *, spp: int = DEFAULT_SPP, resolution: int = RESOLUTION,
                      threads: int | None = None, time_budget: float | None = None,
                      cameras: bool = True, progress=None, t0: float | None = None,
                      bounces: int | None = None, seeds: int = SEEDS) -> Reference:
    """Cycles Diffuse bakes (``seeds`` seeds of spp // SEEDS samples; fewer seeds, at least 2,
    when the time budget would be exceeded) and the diffuse camera renders, at Cycles' bounce
    limit ``bounces`` (default `reference_bounces` of the bake)."""
    from ..blender.cycles import bake_diffuse
    from ..blender.extract import quiet_stdout
    from ..blender.render import render_cameras

    say = progress or (lambda stage, frac: None)
    t0 = time.perf_counter() if t0 is None else t0
    per_seed = max(1, int(spp) // SEEDS)
    if bounces is None:
        bounces = reference_bounces(bake.manifest["settings"])
    atlas_of = {o["name"]: int(o["atlas"]) for o in bake.manifest["objects"]}
    runs, seconds = [], {}
    for k in range(seeds):
        ts = time.perf_counter()
        say("cycles", k / seeds)
        with quiet_stdout():
            imgs = bake_diffuse(bake.blend, list(bake.atlas.sizes), atlas_of_object=atlas_of,
                                samples=per_seed, seed=1000 + k, threads=threads,
                                max_bounces=bounces)
        runs.append(imgs)
        dt = time.perf_counter() - ts
        seconds.setdefault("texel_seeds", []).append(round(dt, 2))
        elapsed = time.perf_counter() - t0
        # keep room for the camera renders (about as long as two seeds here)
        if time_budget is not None and k >= 1 and elapsed + dt * 3 > time_budget:
            break
    say("cycles", 1.0)
    seeds = [np.stack([r[i] for r in runs]).astype(np.float32) for i in range(len(bake.atlas.sizes))]
    cams = {}
    if cameras:
        ts = time.perf_counter()
        cams = render_cameras(bake.blend, "diffuse", resolution=resolution, samples=int(spp),
                              seed=7, bounces=bounces, threads=threads, denoise=True,
                              progress=lambda f: say("camera", f))
        seconds["camera_renders"] = round(time.perf_counter() - ts, 2)
    key = reference_key(bake, spp, resolution, bounces)
    key["seeds"] = len(runs)
    key["spp_per_seed"] = per_seed
    return Reference(seeds, cams, key, seconds)


def _key_matches(ref: Reference, key: dict, cameras: bool) -> bool:
    if ref is None:
        return False
    k = {a: b for a, b in ref.key.items() if a not in ("seeds", "spp_per_seed")}
    return k == key and (bool(ref.cameras) or not cameras)


def _cached_reference(candidates, key: dict, cameras: bool, name: str = REFERENCE_FILE):
    """The first of ``candidates`` (References, ``.npz`` files, report folders) whose reference
    has ``key``; a folder's is its file ``name``, a file's the file itself or, for another
    ``name``, the file ``name`` beside it. None when none matches."""
    for cand in candidates:
        if isinstance(cand, Reference):
            r = cand
        else:
            f = Path(cand)
            f = f / name if f.is_dir() else (f if name == REFERENCE_FILE else f.with_name(name))
            r = Reference.load(f) if f.exists() else None
        if _key_matches(r, key, cameras):
            return r
    return None

