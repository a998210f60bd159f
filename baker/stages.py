"""The records the bake's stages pass along, the integrator interface, and the stage timer.

    load -> Loaded -> charts -> Charted -> texels -> Context -> integrate -> Integrated
         -> denoise -> Denoised -> post -> BakeResult -> write

(`baker.pipeline` runs them.) An integrator (`Integrator`, registered by name in
`baker.integrators`) turns a `Context` into an `Integrated`: per atlas an `AtlasResult`
with its raw image, variance, film and its own choice of denoiser. The pipeline never asks
which integrator ran.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from contextlib import contextmanager
from dataclasses import dataclass, field
from functools import partial
from typing import Callable, Iterator


class Stages:
    """Times the bake's stages and reports their progress.

    ``progress(label, fraction)`` is the user's callback. `stage` reports a stage at 0 when
    it starts and 1 when it ends and adds its wall time to ``seconds[name]``; a stage may
    hold stages of its own (the path tracer's guide pilot), whose time counts in both.
    ``cancel()`` (or None) says the user asked to stop: integrators poll it between batches."""

    def __init__(self, progress: Callable[[str, float], None] | None = None,
                 cancel: Callable[[], bool] | None = None):
        self.progress = progress or (lambda label, fraction: None)
        self.cancel = cancel
        self.seconds: dict[str, float] = {}
        self.open: list[str] = []  # the stages running, innermost last
        self.label: str | None = None  # the label last reported

    def say(self, label: str, fraction: float) -> None:
        """Report progress under any label (radiosity names its own phases, e.g. "solve")."""
        self.label = label
        self.progress(label, fraction)

    def tick(self, fraction: float) -> None:
        """Report the progress of the innermost stage running."""
        self.say(self.open[-1], fraction)

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Time stage ``name`` and report it at 0 and, when it succeeds, at 1."""
        self.open.append(name)
        self.say(name, 0.0)
        t = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = round(self.seconds.get(name, 0.0) + time.perf_counter() - t, 3)
            self.open.pop()
        # the label last reported ends there: a phase an integrator named (radiosity's
        # "solve") closes where it stands instead of the stage's bar coming back
        self.say(self.label, 1.0)


@dataclass
class Loaded:
    """load: the scene, validated, and the repairs made on the way (manifest warnings)."""

    scene: object  # scene.Scene
    warnings: list[str]


@dataclass
class Charted:
    """charts: the scene with its lightmap UVs, the atlas and the preflight estimate."""

    scene: object  # scene.Scene, with lightmap UVs
    atlas: object  # charts.Atlas
    estimate: dict  # pipeline.preflight: memory_bytes, seconds, rays, texels
    warnings: list[str]


@dataclass
class Context:
    """texels: everything an integrator reads. ``texel_sets``: per atlas the raster.Texels
    (valid ones are written; the leak guard's invalid ones are still real surfaces)."""

    cfg: object  # settings.BakeSettings, resolved and checked
    scene: object
    atlas: object
    accel: object  # accel.Accel (open until the bake ends)
    lights: object  # lights.LightSampler
    env: object  # envmap.Environment
    texel_sets: list
    stages: Stages  # stages.stage(name) for an integrator's own phases; .cancel to poll
    estimate: dict
    warnings: list[str]


@dataclass
class AtlasResult:
    """One atlas as an integrator leaves it.

    image:    (H,W,3) float32 raw estimate, gutters dilated `cfg.dilate` rings
    variance: (H,W,3) float32 variance of each texel's mean, or None (not known; not written)
    film:     the film of the atlas's valid texels, in their order (film.Film or alike)
    denoise:  () -> (H,W,3) float32, the denoised image: the integrator picks the filter and
              its inputs (the path tracer denoises its direct and indirect parts apart)
    extra:    more atlases of the same texels to write beside it, file name -> (H,W,3) float32
              (a directional bake's SH, `baker.sh`); the integrator's manifest names them
    denoise_extra: () -> the extra atlases denoised (same names), or None: a denoised bake
              writes them raw
    """

    image: object
    variance: object
    film: object
    denoise: Callable[[], object]
    extra: dict = field(default_factory=dict)
    denoise_extra: Callable[[], dict] | None = None


@dataclass
class Integrated:
    """integrate: per atlas an AtlasResult, and what the manifest records of the run.

    rays:      rays traced (the manifest's stats.rays)
    stats:     more stats for the manifest (e.g. guide_cells, radiosity's solver residuals)
    warnings:  for the manifest, after the scene's
    manifest:  more top-level manifest keys (radiosity: "transport", the file or None)
    transport: an object with ``save(path)`` written as manifest["transport"], or None
    """

    atlases: list[AtlasResult]
    rays: int
    stats: dict = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    manifest: dict = field(default_factory=dict)
    transport: object = None


@dataclass
class Denoised:
    """denoise: the lightmaps to write, (H,W,3) float32 per atlas, and the raw ones ([] when
    the bake is not denoised: the lightmaps are the raw images); extras: per atlas the extra
    atlases to write (`AtlasResult.extra`, denoised where the integrator can), or None: the
    integrator's raw ones."""

    lightmaps: list
    raw: list
    extras: list | None = None


class Integrator(ABC):
    """A way to fill the texels with light: registered by name in `baker.integrators`.

    ``check(cfg)`` runs before the scene loads (raise errors.SettingsError for settings the
    integrator cannot run); ``integrate(ctx)`` bakes every atlas. An integrator reports its
    progress through ``ctx.stages`` (its phases as stages of their own, or ``say``) and polls
    ``ctx.stages.cancel`` between batches (raising errors.Cancelled)."""

    @classmethod
    def check(cls, cfg) -> None:
        """Nothing to check beyond `BakeSettings.check` (override to add checks)."""
        return None

    @abstractmethod
    def integrate(self, ctx: Context) -> Integrated:
        ...


def atlas_image(tx, values, rings: int = 0):
    """(H,W,3) float32 image of one atlas: values (V,3), one row per valid texel of ``tx``
    (a raster.Texels) in order, at their pixels; 0 elsewhere, or, with ``rings``, the gutters
    dilated that far (`post.texel_image`)."""
    from .post import texel_image

    return texel_image(tx.pixel[tx.valid], values, tx.width, tx.height, rings)


def film_atlas(tx, film, rings: int) -> AtlasResult:
    """One atlas of a film with no direct / indirect split (light tracing, bdpt): its mean
    (gutters dilated ``rings``) and variance as images, denoised as one part by the lightmap
    filter (`denoise.denoise_atlas`)."""
    image = atlas_image(tx, film.mean(), rings)
    variance = atlas_image(tx, film.variance_of_mean())
    return AtlasResult(image=image, variance=variance, film=film,
                       denoise=partial(_denoise_one_part, tx, image, variance, rings))


def _denoise_one_part(tx, image, variance, rings: int):
    from .denoise import denoise_atlas

    return denoise_atlas(image, tx.valid_mask(), variance, rings)
