"""The bake's settings, one table: `SETTINGS` (a `Setting` per field) generates the
`BakeSettings` dataclass, the ``baker bake`` options (`add_arguments`, `from_args`), the
README's option table (`markdown_table`; ``python -m baker.settings --readme`` rewrites it)
and the manifest's ``settings``. Radiosity's `RadiositySettings` takes its defaults from it too.

Imports no numpy: the CLI builds its parser from this table before anything heavy loads.
"""

from __future__ import annotations

import dataclasses
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from . import integrators
from .errors import SettingsError

MAX_BOUNCES = 1024
"""The longest path a bake traces, and the most bounces radiosity adds. An unbounded bake
(``bounces=None``, the default) runs to it: Russian roulette continues a path with probability
at most 0.95 per vertex, so a path outlives it with probability below 0.95**1021 ~ 2e-23, and
the light it leaves out of a closed furnace of albedo 0.9 is 0.9**1025 ~ 1e-47 of the total
(`tests/test_pipeline.py::test_default_bake_is_unbounded`). Cycles' own maximum, so a
reference for an unbounded bake uses it too."""

# denoised, the Cornell box is within 2.0 % RMSE of a converged Cycles bake at 128 paths (64 give
# 2.5 %); 128 also has the least error^2 x time on the props floor and the room (96 and 64 paths:
# props 2.35 / 2.86 %, room 4.1 / 4.9 %); radiosity gets 2.4 % at 64 rays; path+caustics is
# the path tracer plus caustic photons (the same paths); light tracing: photons per texel, at
# the path tracer's count (about 5x its noise power per sample on the Cornell box); the photon
# maps: next-event samples, gather rays and photons per texel, at 128 as the path tracer (their
# noise at 128 is the path tracer's at ~512 on the Cornell box, docs/light_tracing.md); auto:
# what it chooses runs at the path tracer's count
DEFAULT_SAMPLES = {"path": 128, "radiosity": 64, "photon": 128, "light": 128, "path+caustics": 128, "auto": 128,
                   "bdpt": 32}  # bdpt: texel subpaths per texel (each with a light subpath; docs/bdpt.md)
FALLBACK_SAMPLES = 64  # a method without an entry in DEFAULT_SAMPLES
PATH_TRACER = ("path", "auto")  # the methods whose bake is the path tracer's where its options are asked for
PATH_SAMPLES_MAX = 1 << 20
ENCODINGS = ("rgbm", "logluv")  # == baker.encode.ENCODERS (tests/test_encode.py)


@dataclass(frozen=True)
class Setting:
    """One field of `BakeSettings` and its ``baker bake`` option.

    The option is ``--name-with-dashes`` (a bool that defaults to True: ``--no-...``). ``help``
    is Markdown (the README shows it as is; ``--help`` drops the backticks and links).
    ``scale`` converts the option's value to the setting's unit (GB -> bytes: 1e9)."""

    name: str
    type: type                    # int, float, str or bool: what the option parses
    default: object               # the BakeSettings default
    help: str
    shown: str = ""               # the default as people read it ("": the default itself)
    metavar: str | None = None
    choices: tuple[str, ...] | Callable[[], tuple[str, ...]] | None = None  # a callable: read when asked
    scale: float = 1.0
    methods: tuple[str, ...] | None = None  # the methods it changes (None: every one)
    option: str = ""              # the option's name where it is not the field's ("--pass")

    @property
    def flag(self) -> str:
        if self.option:
            return self.option
        dashed = self.name.replace("_", "-")
        return f"--no-{dashed}" if self.type is bool and self.default else f"--{dashed}"

    @property
    def annotation(self) -> str:
        return self.type.__name__ + (" | None" if self.default is None else "")

    @property
    def cli_default(self):
        """The option's default, in the option's unit."""
        return self.default if self.default is None or self.scale == 1 else self.default / self.scale

    def from_cli(self, value):
        """An option's parsed value -> the setting's value (its unit)."""
        return value if value is None or self.scale == 1 else value * self.scale

    def allowed(self) -> tuple[str, ...] | None:
        """The values it may take (None: any of its type)."""
        return self.choices() if callable(self.choices) else self.choices

    def default_text(self) -> str:
        if self.shown:
            return self.shown
        if self.type is bool:
            return "on" if self.default else "off"
        return f"`{self.default}`" if self.type is str else str(self.default)


SETTINGS: tuple[Setting, ...] = (
    Setting("method", str, "auto",
            "`path` (the path tracer), `radiosity` (Monte Carlo form factors, see "
            "[Radiosity](#radiosity-and-relighting); saves its transport for `baker relight`), "
            "`light` (light tracing into the lightmap), `photon` (photon maps: next-event estimation, "
            "a caustic map and final gathering over a global map), `path+caustics` (the path tracer "
            "plus a caustic photon map for light through glass and off mirrors), `bdpt` (bidirectional path "
            "tracing: texel and light subpaths joined with MIS; docs/bdpt.md) or `auto` (`path`, or "
            "`path+caustics` where a point, spot, sun or area light meets a mirror or glass material; "
            "the manifest's `method` says which and why); see docs/light_tracing.md",
            choices=integrators.names),  # the registered integrators, read when asked
    Setting("samples", int, None,
            "paths per texel (the maximum with `--adaptive-error`); radiosity: rays per texel",
            shown="128 (radiosity 64)", metavar="N"),
    Setting("bounces", int, None,
            "a cap on the indirect bounces (0: direct light only), recorded in the manifest; "
            "without it path length is unbounded (Russian roulette ends paths without bias; "
            "radiosity iterates to the infinite-bounce answer)", shown="unbounded", metavar="N"),
    Setting("seed", int, 0, "random seed; same seed, same bytes, whatever `--threads`", metavar="N"),
    Setting("texels_per_unit", float, None, "lightmap texels per metre",
            shown="256×256 texels over the whole baked surface up to 2000 m², × √(area / 2000 m²) "
                  "beyond (a 2 m box: ~50/m; a 120 m building: ~2.2/m)", metavar="F"),
    Setting("max_size", int, 2048, "largest atlas side in texels; more atlases beyond it",
            metavar="N"),
    Setting("padding", int, 2, "texels between charts in an atlas", metavar="N"),
    Setting("dilate", int, 4, "rings of gutter texels filled from their neighbours after the bake",
            metavar="N"),
    Setting("keep_uvs", bool, False,
            "use the objects' existing `LightmapUV` layer instead of unwrapping"),
    Setting("leak_guard", bool, True,
            "turn off the leak guard (by default a texel whose sample point lies inside or behind "
            "geometry moves it out onto its own surface, and one still enclosed is not written)"),
    Setting("denoise", bool, True,
            "write the raw Monte Carlo lightmap; by default OpenImageDenoise's lightmap filter "
            "cleans it, checked against the raw bake (see [Denoising](#denoising)), and the raw "
            "one is written beside it"),
    Setting("light_selection", str, "local",
            "how next-event estimation picks a light: `local` (each light weighed by its "
            "irradiance estimated at the point, like Cycles' light tree), `power`, or `uniform`",
            choices=("local", "power", "uniform")),  # == lights.STRATEGIES (tested)
    Setting("guide_depth", int, 0,
            "path vertices whose bounce may also aim straight at bright surfaces (the fireflies' "
            "source, e.g. a ceiling lit by a light 1 cm below it); unbiased either way, 0 turns "
            "it off", metavar="N", methods=PATH_TRACER),
    # guiding is off by default: measured at equal samples it makes the room's and the props'
    # bakes noisier and only the Cornell box's raw bake better (20 % vs 24 % RMSE, 2.38 % vs
    # 2.50 % denoised)
    Setting("adaptive_error", float, None,
            "adaptive sampling: a pilot of `--min-samples` paths sets how many each texel needs "
            "for a relative error F; the lightmap uses fresh paths only, so it stays unbiased",
            shown="off", metavar="F", methods=PATH_TRACER),
    Setting("min_samples", int, 16,
            "samples every texel gets before adaptive sampling judges it", metavar="N",
            methods=PATH_TRACER),
    Setting("solver", str, "jacobi",
            "radiosity solver: `jacobi` (one bounce per iteration), `gauss-seidel` or "
            "`progressive` (progressive refinement)",
            choices=("jacobi", "gauss-seidel", "progressive"), methods=("radiosity",)),
    Setting("tolerance", float, 1e-4, "relative residual at which the radiosity solver stops",
            shown="1e-4", metavar="F", methods=("radiosity",)),
    Setting("memory_limit", float, 2e9,
            "largest radiosity transport kept in memory; above it, larger patches, then "
            "matrix-free (no relighting)", shown="2 GB", metavar="GB", scale=1e9,
            methods=("radiosity",)),
    Setting("patch_size", int, 0, "texel block side of a radiosity patch, 0: automatic",
            metavar="N", methods=("radiosity",)),
    Setting("threads", int, None, "ray-query threads", shown="all cores", metavar="N"),
    Setting("scheduler", str, None,
            "bake on a Dask cluster: `local:N` (N worker processes here, one thread each) or "
            "`tcp://HOST:PORT` (a running `dask scheduler`); the same lightmap as a bake here, "
            "bit for bit (path tracing, radiosity's form factors, and on `tcp://` the unwrap); needs "
            "`pip install 'baker[dist]'` (see docs/distributed.md)",
            shown="none (threads here)", metavar="ADDRESS", methods=PATH_TRACER + ("radiosity",)),
    Setting("max_memory", float, None,
            "refuse bakes estimated (before any ray) to need more memory", shown="80 % of RAM",
            metavar="GB", scale=1e9),
    Setting("max_seconds", float, None,
            "refuse bakes estimated (before any ray) to take longer", shown="no limit",
            metavar="S"),
    Setting("clamp_world", bool, False,
            "set negative world-map pixels to 0 however many (reported in the manifest's "
            "warnings). Negligible ones (below 1e-4 of the map's power, like the few in 7 of "
            "Blender's 8 bundled HDRIs) are set to 0 without it, also reported; a map with more "
            "is refused (`E-NEGATIVE-ENVMAP`) unless this is given"),
    Setting("bake_pass", str, "light",
            "what the atlases hold: `light` (the lighting, by `--method`) or `ao` (ambient "
            "occlusion, like Cycles' AO bake: the cosine-weighted fraction of the hemisphere "
            "open within `--ao-distance`; same atlases and outputs)", choices=("light", "ao"),
            option="--pass"),
    Setting("ao_distance", float, 10.0,
            "`--pass ao`: the distance in metres beyond which geometry does not occlude "
            "(Cycles: World > Ambient Occlusion > Distance)", metavar="D"),
    Setting("seams", bool, True,
            "leave seams as baked (by default texels along UV seams, within and across objects, "
            "are adjusted so bilinear lookups agree on both sides; see docs/outputs.md)"),
    Setting("view_transform", str, None,
            "view transform of the PNG previews, through Blender's OCIO config (`Standard`, "
            "`AgX`, `Filmic`, `Khronos PBR Neutral`, `Filmic Log`, `Raw`; with Blender installed also `False Color`)",
            shown="the scene's (OBJ: `AgX`)", metavar="VIEW"),
    Setting("look", str, None, "look of the previews, by its config name (e.g. `AgX - Punchy`, "
            "`High Contrast`; `None` for none)", shown="the scene's (OBJ: None)", metavar="LOOK"),
    Setting("exposure", float, None, "exposure of the previews in stops, as Blender's",
            shown="the scene's (OBJ: 0)", metavar="F"),
    Setting("gamma", float, None, "gamma of the previews, as Blender's", shown="the scene's (OBJ: 1)",
            metavar="F"),
    Setting("exr_half", bool, False,
            "write the lightmap EXRs as half floats (16 bits per channel, BC6H-ready; relative "
            "error at most 2^-11 from 6e-5 to 65504) instead of float32"),
    Setting("exr_compression", str, "zip", "EXR compression of every written EXR",
            choices=("none", "rle", "zips", "zip", "piz", "pxr24", "b44", "b44a", "dwaa", "dwab")),
    Setting("encodings", str, "",
            "extra 8-bit encodings of every lightmap, comma-separated: `rgbm` "
            "(`lightmap_00_rgbm.png`), `logluv` (`lightmap_00_logluv.png`); decoders and errors "
            "in docs/outputs.md", shown="none", metavar="LIST"),
    Setting("directional", bool, False,
            "directional lightmaps too: per texel the L1 spherical harmonics of the incident "
            "radiance (`lightmap_00_sh0.exr` .. `_sh3.exr`) and, derived from them, the dominant "
            "direction with ambient and directional colours (`_direction`, `_ambient`, "
            "`_directional.exr`), for normal-mapped shading; denoised with the lightmap; convention and "
            "shader formulas in docs/directional.md", methods=PATH_TRACER),
    Setting("allow_external_files", bool, False,
            "let a `.blend` read images from outside its own folder (refused by default: a "
            "`.blend` is untrusted input; packed images and Blender's bundled data files always "
            "work)"),
)
FIELDS = {s.name: s for s in SETTINGS}


def default(name: str):
    """The table's default of setting ``name``."""
    return FIELDS[name].default


def _with_table_fields(cls):
    """``cls`` as a frozen dataclass with one field per row of SETTINGS, in its order."""
    cls.__annotations__ = {s.name: s.annotation for s in SETTINGS}
    for s in SETTINGS:
        setattr(cls, s.name, s.default)
    return dataclass(frozen=True)(cls)


@_with_table_fields
class BakeSettings:
    """Every setting of a bake: one field per row of `SETTINGS` (name, type and default there);
    the manifest records them. Byte sizes (max_memory, memory_limit) are in bytes."""

    @property
    def max_bounces(self) -> int:
        """The path length the integrators run to: the user's cap, else MAX_BOUNCES (where
        Russian roulette has ended every path)."""
        return MAX_BOUNCES if self.bounces is None else int(self.bounces)

    @property
    def encoding_list(self) -> tuple[str, ...]:
        """The extra 8-bit encodings asked for (`encodings`, split at commas)."""
        return tuple(e.strip().lower() for e in (self.encodings or "").split(",") if e.strip())

    @property
    def integrator(self) -> str:
        """The registered integrator the bake runs: ``ao`` for ``--pass ao``, else ``method``."""
        return "ao" if self.bake_pass == "ao" else self.method

    def resolved(self) -> "BakeSettings":
        """These settings with the method's default filled in where ``samples`` is None."""
        if self.samples is not None:
            return self
        return dataclasses.replace(self, samples=DEFAULT_SAMPLES.get(self.method, FALLBACK_SAMPLES))

    def check(self) -> "BakeSettings":
        """These settings, or SettingsError naming the first bad one; the method's integrator
        checks its own (radiosity: `RadiositySettings`)."""
        def bad(name, msg, fix, code="E-SETTINGS"):
            raise SettingsError(msg, subject=name, fix=fix, code=code)

        if self.texels_per_unit is not None and not (math.isfinite(self.texels_per_unit)
                                                     and self.texels_per_unit > 0):
            bad("texels_per_unit", f"must be a positive number, got {self.texels_per_unit}",
                "use e.g. --texels-per-unit 32", "E-TEXEL-DENSITY")
        if not 1 <= int(self.samples) <= PATH_SAMPLES_MAX:
            bad("samples", f"must be between 1 and {PATH_SAMPLES_MAX}, got {self.samples}",
                "use e.g. --samples 64", "E-SAMPLES")
        if self.bounces is not None and not 0 <= int(self.bounces) <= MAX_BOUNCES:
            bad("bounces", f"must be between 0 and {MAX_BOUNCES}, got {self.bounces}",
                "omit it (unbounded, the default) or use e.g. --bounces 8", "E-BOUNCES")
        if not 16 <= int(self.max_size) <= 16384:
            bad("max_size", f"must be between 16 and 16384, got {self.max_size}",
                "use e.g. --max-size 2048", "E-ATLAS-SIZE")
        if self.adaptive_error is not None and not (math.isfinite(self.adaptive_error)
                                                    and 0 < self.adaptive_error < 1):
            bad("adaptive_error", f"must be between 0 and 1, got {self.adaptive_error}",
                "use e.g. --adaptive-error 0.02", "E-ADAPTIVE")
        if not 1 <= int(self.min_samples) <= PATH_SAMPLES_MAX:
            bad("min_samples", f"must be at least 1, got {self.min_samples}",
                "use e.g. --min-samples 16", "E-SAMPLES")
        for name in ("max_memory", "max_seconds"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0):
                bad(name, f"must be a positive number, got {v}", f"omit --{name.replace('_', '-')}",
                    "E-SETTINGS")
        if self.threads is not None and int(self.threads) < 1:
            bad("threads", f"must be at least 1, got {self.threads}", "omit it to use all cores",
                "E-THREADS")
        if not 0 <= int(self.guide_depth) <= 16:
            bad("guide_depth", f"must be between 0 and 16, got {self.guide_depth}",
                "use e.g. --guide-depth 1 (0 turns guiding off)", "E-SETTINGS")
        if not (math.isfinite(self.ao_distance) and self.ao_distance > 0):
            bad("ao_distance", f"must be a positive number, got {self.ao_distance}",
                "use e.g. --ao-distance 1", "E-SETTINGS")
        if self.gamma is not None and not (math.isfinite(self.gamma) and self.gamma > 0):
            bad("gamma", f"must be a positive number, got {self.gamma}", "use e.g. --gamma 1",
                "E-SETTINGS")
        if self.exposure is not None and not math.isfinite(self.exposure):
            bad("exposure", f"must be a finite number, got {self.exposure}", "use e.g. --exposure 0",
                "E-SETTINGS")
        unknown = set(self.encoding_list) - set(ENCODINGS)
        if unknown:
            bad("encodings", f"unknown encoding(s) {sorted(unknown)}",
                f"use a comma-separated list of {', '.join(ENCODINGS)}", "E-SETTINGS")
        for name in ("bake_pass", "exr_compression"):
            if getattr(self, name) not in FIELDS[name].allowed():
                bad(name, f"unknown value {getattr(self, name)!r}",
                    f"use one of {', '.join(FIELDS[name].allowed())}", "E-SETTINGS")
        strategies = FIELDS["light_selection"].allowed()
        if self.light_selection not in strategies:
            bad("light_selection", f"unknown light selection {self.light_selection!r}",
                f"use one of {', '.join(strategies)}", "E-SETTINGS")
        if self.directional and self.integrator not in PATH_TRACER:
            bad("directional", f"directional lightmaps come from the path tracer, not {self.integrator!r}",
                "use --method path (and --pass light) with --directional", "E-SETTINGS")
        if self.scheduler is not None:
            from .distributed.check import check_scheduler  # imports no Dask

            check_scheduler(self.scheduler, self.integrator)
        if self.method not in integrators.names():
            bad("method", f"unknown method {self.method!r}",
                f"use {' or '.join(integrators.names())}", "E-METHOD")
        integrators.get(self.integrator).check(self)
        return self


# ---- the command line

def _plain(text: str) -> str:
    """Markdown -> argparse help: a link to a README section names it, backticks go, %
    doubles."""
    text = re.sub(r"\[([^\]]+)\]\(#[^)]*\)", r"\1 in the README", text)
    return text.replace("`", "").replace("%", "%%")


def add_arguments(parser) -> None:
    """One option per setting on ``parser`` (an argparse parser), each defaulting to the
    table's default in the option's unit."""
    for s in SETTINGS:
        methods = f"; {', '.join(s.methods)} only" if s.methods else ""
        text = _plain(f"{s.help} (default: {s.default_text()}{methods})")
        if s.type is bool:
            parser.add_argument(s.flag, dest=s.name, help=text,
                                action="store_false" if s.default else "store_true")
        else:
            parser.add_argument(s.flag, dest=s.name, type=s.type, default=s.cli_default,
                                metavar=s.metavar, choices=s.allowed(), help=text)


def from_args(args) -> dict:
    """{setting: value} from parsed options (`add_arguments`), in the settings' units."""
    return {s.name: s.from_cli(getattr(args, s.name)) for s in SETTINGS}


# ---- the README

README = Path(__file__).resolve().parents[1] / "README.md"
START, END = "<!-- settings-table:start -->", "<!-- settings-table:end -->"


def markdown_table() -> str:
    """The README's table of bake settings (option, keyword of `baker.bake`, meaning,
    default, methods), one row per setting."""
    rows = ["| option | `bake()` keyword | meaning | default | methods |", "|---|---|---|---|---|"]
    for s in SETTINGS:
        c = s.allowed()
        option = f"{s.flag} {{{','.join(c)}}}" if c else f"{s.flag} {s.metavar or ''}".rstrip()
        rows.append(f"| `{option}` | `{s.name}` | {s.help} | {s.default_text()} | "
                    f"{', '.join(s.methods) if s.methods else 'all'} |")
    return "\n".join(rows) + "\n"


def readme_with_table(text: str) -> str:
    """``text`` (the README) with the part between START and END replaced by markdown_table()."""
    head, start, rest = text.partition(START)
    _, end, tail = rest.partition(END)
    if not (start and end):
        raise ValueError(f"README has no {START} ... {END} markers")
    return f"{head}{START}\n{markdown_table()}{END}{tail}"


def main(argv: list[str]) -> int:
    if argv != ["--readme"]:
        print("usage: python -m baker.settings --readme   (rewrites README.md's settings table)",
              file=sys.stderr)
        return 2
    README.write_text(readme_with_table(README.read_text(encoding="utf-8")), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
