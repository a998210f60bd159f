"""Blender's view transforms for the PNG previews: scene-linear Rec.709 -> display-encoded
sRGB, through OpenColorIO on Blender's own OCIO config, built as Blender builds its display
processor (``intern/opencolorio/ocio_impl.cc``):

    x 2^exposure (scene linear) -> look (LookTransform into the look's process space)
    -> DisplayViewTransform (view, display; looks bypassed) -> x^(1/gamma) -> clip [0, 1]
    -> 8 bits as round(255 x)  (no dither: Blender's ``dither_intensity`` 0)

The config is Blender's own (``bpy.utils.system_resource('DATAFILES', path='colormanagement')``,
found without importing bpy) when bpy is installed, else the copy shipped in
``baker/data/ocio/``: Blender 4.5's ``config.ocio`` verbatim with the LUTs that the sRGB
display's views (Standard, Khronos PBR Neutral, AgX, Filmic, Filmic Log, Raw) and their
looks read, gzip-compressed (2.6 MB instead of 14 MB; the largest LUT, PBR Neutral's,
is 5.5 MB raw) and unpacked once into the cache (``io.cache_root()/ocio-<digest>/``).
``python -m baker.tonemap --ship COLORMANAGEMENT_FOLDER`` rebuilds the copy.

`ViewSettings` are a scene's colour management (display, view, look, exposure, gamma);
`baker.blender.render.view_settings` reads them from a .blend. An OBJ has none: it gets
Blender 4.5's defaults for a new scene (sRGB, AgX, no look, exposure 0, gamma 1).
"""

from __future__ import annotations

import dataclasses
import gzip
import hashlib
import importlib.util
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from .errors import SettingsError

SHIPPED = Path(__file__).parent / "data" / "ocio"
# the LUTs the sRGB display's views and looks read (checked by tests/test_tonemap.py: every
# view x look of the sRGB display builds a processor from the shipped copy)
SHIPPED_LUTS = (
    "AgX_Base_sRGB.cube", "luminance_compensation_bt2020.cube",
    "pbrNeutral.cube", "xyz_E_to_D65.spimtx", "filmic_desat_33.cube",
    "filmic_to_0-35_1-30.spi1d", "filmic_to_0-48_1-09.spi1d", "filmic_to_0-60_1-04.spi1d",
    "filmic_to_0-70_1-03.spi1d", "filmic_to_0-85_1-011.spi1d", "filmic_to_0.99_1-0075.spi1d",
    "filmic_to_1.20_1-00.spi1d",
)
# the sRGB display's views the shipped copy carries (False Color, a diagnostic view, needs the
# 2.8 MB Rec.2020 AgX LUT: Blender's own config has it)
VIEWS = ("Standard", "Khronos PBR Neutral", "AgX", "Filmic", "Filmic Log", "Raw")


@dataclass(frozen=True)
class ViewSettings:
    """A scene's colour management, as Blender's ``scene.display_settings`` /
    ``scene.view_settings`` hold it (``look`` is the config's look name, e.g.
    ``"AgX - Punchy"``, or ``"None"``)."""

    display: str = "sRGB"
    view: str = "AgX"
    look: str = "None"
    exposure: float = 0.0
    gamma: float = 1.0

    @classmethod
    def of(cls, d) -> "ViewSettings":
        """From a dict with those keys (`baker.blender.render.view_settings`), or a ViewSettings."""
        if isinstance(d, ViewSettings):
            return d
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in dict(d).items() if k in names and v is not None})

    def override(self, view=None, look=None, exposure=None, gamma=None) -> "ViewSettings":
        """These settings with the given fields replaced (None keeps the field)."""
        new = {k: v for k, v in dict(view=view, look=look, exposure=exposure, gamma=gamma).items()
               if v is not None}
        return dataclasses.replace(self, **new)

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def blender_config_folder() -> Path | None:
    """Blender's ``colormanagement`` folder beside an installed bpy (found without importing it:
    ``<bpy>/<major.minor>/datafiles/colormanagement``), or None."""
    try:
        spec = importlib.util.find_spec("bpy")
    except (ImportError, ValueError):
        return None
    roots = list(spec.submodule_search_locations or []) if spec is not None else []
    for root in roots:
        for cfg in sorted(Path(root).glob("*/datafiles/colormanagement/config.ocio")):
            return cfg.parent
    return None


def config_path(prefer_blender: bool = True) -> Path:
    """The ``config.ocio`` to use: Blender's (when bpy is installed and ``prefer_blender``),
    else the shipped copy, unpacked into the cache on first use."""
    folder = blender_config_folder() if prefer_blender else None
    if folder is not None:
        return folder / "config.ocio"
    return _unpacked_shipped()


def _unpacked_shipped() -> Path:
    from .io import cache_root

    files = sorted(SHIPPED.iterdir())
    digest = hashlib.sha256()
    for f in files:
        digest.update(f.name.encode() + f.read_bytes())
    target = cache_root() / f"ocio-{digest.hexdigest()[:16]}"
    if (target / "config.ocio").is_file():
        return target / "config.ocio"
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".ocio.", dir=target.parent))
    try:
        (tmp / "luts").mkdir()  # on the config's search_path ("luts:filmic")
        for f in files:
            if f.suffix == ".gz":
                with gzip.open(f, "rb") as src, open(tmp / "luts" / f.stem, "wb") as dst:
                    shutil.copyfileobj(src, dst)
            else:
                shutil.copyfile(f, tmp / f.name)
        try:
            os.replace(tmp, target)  # whole or not at all (another process may have won)
        except OSError:
            pass
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return target / "config.ocio"


@lru_cache(maxsize=4)
def _config(path: str):
    import PyOpenColorIO as OCIO

    return OCIO.Config.CreateFromFile(path)


@lru_cache(maxsize=32)
def _processor(path: str, display: str, view: str, look: str, exposure: float, gamma: float):
    import PyOpenColorIO as OCIO

    cfg = _config(path)
    displays = list(cfg.getDisplays())
    if display not in displays:
        raise SettingsError(f"unknown display {display!r}", subject="view transform",
                            fix=f"use one of {', '.join(displays)}", code="E-DISPLAY")
    views = list(cfg.getViews(display))
    if view not in views:
        raise SettingsError(f"unknown view transform {view!r} for display {display!r}",
                            subject="view_transform", fix=f"use one of {', '.join(views)}",
                            code="E-VIEW-TRANSFORM")
    group = OCIO.GroupTransform()
    src = OCIO.ROLE_SCENE_LINEAR
    if exposure != 0.0:
        s = 2.0 ** exposure
        group.appendTransform(OCIO.MatrixTransform([s, 0, 0, 0, 0, s, 0, 0, 0, 0, s, 0, 0, 0, 0, 1]))
    use_look = look not in ("", "None")
    if use_look:
        looks = [lk.getName() for lk in cfg.getLooks()]
        if look not in looks:
            raise SettingsError(f"unknown look {look!r}", subject="look",
                                fix=f"use None or one of {', '.join(looks)}", code="E-LOOK")
        # LookTransform::GetLooksResultColorSpace (not in the Python binding): the process
        # space of the last look named
        out = cfg.getLook(look.split(",")[-1].strip().lstrip("+-")).getProcessSpace()
        if out:
            group.appendTransform(OCIO.LookTransform(src=src, dst=out, looks=look))
            src = out
        else:
            use_look = False
    group.appendTransform(OCIO.DisplayViewTransform(src=src, display=display, view=view,
                                                    looksBypass=use_look))
    if gamma != 1.0:
        e = 1.0 / max(gamma, 1e-5)
        group.appendTransform(OCIO.ExponentTransform([e, e, e, 1.0]))
    try:
        return cfg.getProcessor(group).getDefaultCPUProcessor()
    except (OCIO.Exception, OCIO.ExceptionMissingFile) as e:
        raise SettingsError(f"OpenColorIO cannot build the view transform ({e})",
                            subject=f'view "{view}", look "{look}"',
                            fix="use Blender's own config (install bpy) for this display or view",
                            code="E-OCIO") from None


def display(linear: np.ndarray, settings=None, config: str | Path | None = None) -> np.ndarray:
    """(H, W, 3) scene-linear Rec.709 -> (H, W, 3) float32 display-encoded values in [0, 1]
    through ``settings`` (a ViewSettings or its dict; None: Blender's defaults), as Blender
    does when it saves an 8-bit image. ``config``: a config.ocio (default `config_path()`)."""
    v = ViewSettings.of(settings) if settings is not None else ViewSettings()
    cpu = _processor(str(config or config_path()), v.display, v.view, v.look or "None",
                     float(v.exposure), float(v.gamma))
    img = np.asarray(linear, np.float32)
    flat = np.array(img.reshape(-1, img.shape[-1])[:, :3], np.float32, order="C")  # a copy: applyRGB writes in place
    cpu.applyRGB(flat)
    return np.clip(flat, 0.0, 1.0).reshape(img.shape[:-1] + (3,))


def to_uint8(encoded: np.ndarray) -> np.ndarray:
    """[0, 1] display values -> uint8 as Blender rounds them (``unit_float_to_uchar_clamp``)."""
    return (np.clip(encoded, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def preview(linear: np.ndarray, settings=None, config=None) -> np.ndarray:
    """(H, W, 3) uint8 sRGB preview of a lightmap through the view transform ``settings``."""
    return to_uint8(display(linear, settings, config))


def ship(folder: str | Path, dest: str | Path = SHIPPED) -> int:
    """Copy Blender's config.ocio and the `SHIPPED_LUTS` (gzip-compressed) from a
    ``colormanagement`` folder into ``dest``; returns the bytes written."""
    folder, dest = Path(folder), Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    for old in dest.iterdir():
        old.unlink()
    shutil.copyfile(folder / "config.ocio", dest / "config.ocio")
    for name in SHIPPED_LUTS:
        src = next(p for p in (folder / "luts" / name, folder / "filmic" / name) if p.is_file())
        # mtime=0: the same bytes on every run
        with open(src, "rb") as f, open(dest / f"{name}.gz", "wb") as raw, \
                gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=9, mtime=0, filename="") as gz:
            shutil.copyfileobj(f, gz)
    return sum(p.stat().st_size for p in dest.iterdir())


if __name__ == "__main__":
    if len(sys.argv) != 3 or sys.argv[1] != "--ship":
        print("usage: python -m baker.tonemap --ship COLORMANAGEMENT_FOLDER", file=sys.stderr)
        sys.exit(2)
    print(f"{ship(sys.argv[2])} bytes in {SHIPPED}")
