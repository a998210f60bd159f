"""Output files: EXR (OpenEXR), PNG previews, the manifest; every write atomic.

Images are (H, W, 3) float32 arrays whose row 0 is the top of the picture (v = 1), which is
the order EXR and PNG store scanlines and the way Blender writes images.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from .color import LUMA
from .errors import InputError, OutputError


def cache_root() -> Path:
    """Where baker keeps what it can always rebuild (``charts/``: each object's charts;
    ``sobol/``: sample tables): ``$BAKER_CACHE_DIR``, else ``~/.cache/baker``."""
    env = os.environ.get("BAKER_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "baker"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary file name beside ``path``; rename it over ``path`` on success only."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    os.chmod(tmp, 0o666 & ~_umask())
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def recover_interrupted(target: str | Path) -> None:
    """Tidy up after a process that was killed while writing ``target``: put back a previous
    output that was moved aside (``.NAME.old-PID``) if the new one never arrived, and delete
    staging folders (``.NAME.PID.*.staging``) of processes that no longer run."""
    target = Path(target)
    parent = target.parent
    if not parent.is_dir():
        return
    for old in parent.glob(f".{target.name}.old-*"):
        pid = old.name.rsplit("-", 1)[-1]
        if pid.isdigit() and _alive(int(pid)) and int(pid) != os.getpid():
            continue
        if not target.exists():
            os.replace(old, target)
        else:
            shutil.rmtree(old, ignore_errors=True)
    for st in parent.glob(f".{target.name}.*.staging"):
        pid = st.name[len(target.name) + 2:].split(".", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            shutil.rmtree(st, ignore_errors=True)


def check_output_dir(target: str | Path) -> None:
    """OutputError unless ``target`` can become a bake folder: not an existing file, and the
    nearest existing folder on its path writable."""
    target = Path(target)
    if target.exists() and not target.is_dir():
        raise OutputError("the output path exists and is not a folder", subject=f'path "{target}"',
                          fix="choose another --out or remove the file", code="E-OUT-NOT-DIR")
    probe = target if target.exists() else next((p for p in target.parents if p.exists()), Path("."))
    if not os.access(probe, os.W_OK):
        raise OutputError("the output folder is not writable", subject=f'path "{target}"',
                          fix="choose a writable --out", code="E-OUT-NOT-WRITABLE")


@contextlib.contextmanager
def staged_directory(target: str | Path):
    """Yield a fresh temporary folder beside ``target``; when the block succeeds it replaces
    ``target`` whole. On any failure (or Ctrl-C) ``target`` is left exactly as it was; if the
    process is killed, `recover_interrupted` (run here first) tidies up on the next write."""
    target = Path(target)
    check_output_dir(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        recover_interrupted(target)
        stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.{os.getpid()}.", suffix=".staging",
                                      dir=target.parent))
        os.chmod(stage, 0o777 & ~_umask())
    except OSError as e:
        raise OutputError(f"cannot create the output folder ({e.strerror})", subject=f'path "{target}"',
                          fix="choose a writable --out", code="E-OUT-NOT-WRITABLE") from None
    try:
        yield stage
        old = None
        if target.exists():
            old = target.with_name(f".{target.name}.old-{os.getpid()}")
            os.replace(target, old)
        os.replace(stage, target)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise


HALF_MAX = 65504.0  # the largest finite half float
EXR_COMPRESSION = ("none", "rle", "zips", "zip", "piz", "pxr24", "b44", "b44a", "dwaa", "dwab")


def exr_compression(name: str):
    """The OpenEXR compression constant of ``name`` (one of `EXR_COMPRESSION`)."""
    import OpenEXR

    from .errors import SettingsError

    if name not in EXR_COMPRESSION:
        raise SettingsError(f"unknown EXR compression {name!r}", subject="exr_compression",
                            fix=f"use one of {', '.join(EXR_COMPRESSION)}", code="E-SETTINGS")
    return getattr(OpenEXR, f"{name.upper()}_COMPRESSION" if name != "none" else "NO_COMPRESSION")


def to_half(image: np.ndarray) -> np.ndarray:
    """(..., C) -> float16, round to nearest, clamped to +-65504 (no infinities): the half EXR
    (`baker.encode` states its error)."""
    return np.clip(np.asarray(image, np.float32), -HALF_MAX, HALF_MAX).astype(np.float16)


def write_exr(path: str | Path, image: np.ndarray, half: bool = False, compression: str = "zip") -> None:
    """Write (H, W, 3) linear RGB as an EXR: float32, or half floats (``half``: values rounded
    to the nearest half, `to_half`), with ``compression`` (one of `EXR_COMPRESSION`)."""
    import OpenEXR

    img = to_half(image) if half else np.ascontiguousarray(image, np.float32)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"expected (H, W, 3), got {img.shape}")
    header = {"compression": exr_compression(compression), "type": OpenEXR.scanlineimage}
    channels = {"RGB": img}
    with atomic_path(path) as tmp:
        with OpenEXR.File(header, channels) as f:
            f.write(str(tmp))


def read_exr(path: str | Path) -> np.ndarray:
    """Read an RGB EXR as (H, W, 3) float32 (row 0 = top)."""
    import OpenEXR

    try:
        with OpenEXR.File(str(path)) as f:
            ch = f.channels()
            if "RGB" in ch:
                return np.asarray(ch["RGB"].pixels, np.float32)
            if "RGBA" in ch:
                return np.asarray(ch["RGBA"].pixels, np.float32)[..., :3]
            return np.stack([np.asarray(ch[c].pixels, np.float32) for c in "RGB"], axis=-1)
    except Exception as e:  # OpenEXR raises bare exceptions for bad files
        raise InputError(f"cannot read EXR ({e})", subject=f'file "{path}"',
                         fix="re-bake or replace the file", code="E-BAD-EXR") from None


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear -> sRGB transfer (IEC 61966-2-1), clipped to [0, 1]."""
    x = np.clip(linear, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def srgb_decode(encoded: np.ndarray) -> np.ndarray:
    """sRGB-encoded [0, 1] -> linear."""
    x = np.asarray(encoded, np.float64)
    return np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def preview(image: np.ndarray, exposure: float | None = None) -> np.ndarray:
    """(H, W, 3) uint8 preview: exposure to put the 99th percentile of lit texels near 0.8,
    Reinhard-style shoulder, sRGB encoding. (A bake's previews use Blender's view transform
    instead: `tonemap.preview`.)"""
    img = np.asarray(image, np.float32)
    lum = img @ LUMA.astype(np.float32)
    if exposure is None:
        lit = lum[lum > 0]
        ref = float(np.percentile(lit, 99)) if lit.size else 1.0
        exposure = 0.8 / ref if ref > 0 else 1.0
    x = img * exposure
    x = x / (1.0 + x / 4.0) * 1.25  # gentle shoulder, 1 stays ~1
    return (srgb_encode(x) * 255.0 + 0.5).astype(np.uint8)


def write_png(path: str | Path, rgb8: np.ndarray, mode: str = "RGB") -> None:
    """Write (H, W, 3) uint8 (``mode`` "RGB") or (H, W, 4) ("RGBA") as a PNG, atomically."""
    from PIL import Image

    with atomic_path(path) as tmp:
        Image.fromarray(np.ascontiguousarray(rgb8), mode).save(tmp, format="PNG")


def write_json(path: str | Path, data: dict) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")


def read_json(path: str | Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError("file not found", subject=f'file "{path}"', code="E-NO-FILE") from None
    except (ValueError, UnicodeDecodeError) as e:
        raise InputError(f"not valid JSON ({e})", subject=f'file "{path}"', code="E-BAD-JSON") from None
