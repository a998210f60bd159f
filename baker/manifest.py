"""Reading a bake folder's ``manifest.json`` safely.

A manifest (and the folder it sits in) may come from anywhere: every field is type-checked, and
every file it names is resolved inside the folder -- no absolute paths, no ``..``, no symlink
that leads out -- before `baker validate`, `baker relight` or the add-on open it.
"""

from __future__ import annotations

import json
from pathlib import Path, PurePosixPath

from .errors import InputError

FORMAT = "baker-lightmaps"
VERSION = 1
MAX_SIDE = 65536


def resolve_inside(folder: str | Path, name: object, *, what: str = "file") -> Path:
    """``folder / name`` if ``name`` is a plain relative path that stays inside ``folder``
    (after resolving symlinks); InputError E-UNSAFE-PATH otherwise."""
    folder = Path(folder)
    bad = None
    if not isinstance(name, str) or not name or "\x00" in name or "\\" in name:
        bad = "is not a plain file name"
    else:
        p = PurePosixPath(name)
        if p.is_absolute() or name.startswith("~"):
            bad = "is an absolute path"
        elif any(part == ".." for part in p.parts):
            bad = "climbs out of the folder (..)"
    if bad is None:
        target = folder / name
        try:
            inside = target.resolve().is_relative_to(folder.resolve())
        except (OSError, RuntimeError, ValueError):
            inside = False
        if inside:
            return target
        bad = "leads outside the folder"
    raise InputError(f"the {what} named {name!r} {bad}", subject=f'folder "{folder}"',
                     fix="use the manifest baker wrote; file names must stay inside the bake folder",
                     code="E-UNSAFE-PATH")


def _fail(path: Path, msg: str) -> InputError:
    return InputError(msg, subject=f'file "{path}"', fix="re-bake into this folder",
                      code="E-BAD-MANIFEST")


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def load_manifest(out_dir: str | Path) -> dict:
    """Read and check ``out_dir/manifest.json``; returns the manifest dict.

    Raises InputError: E-NO-BAKE (not a folder), E-NO-FILE, E-BAD-JSON, E-BAD-MANIFEST
    (wrong format, version or field types), E-UNSAFE-PATH (a named file escapes the folder).
    """
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        raise InputError("not a bake folder", subject=f'path "{out_dir}"',
                         fix="give the folder `baker bake` wrote (it holds manifest.json)",
                         code="E-NO-BAKE")
    path = out_dir / "manifest.json"
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError("the folder has no manifest.json", subject=f'path "{out_dir}"',
                         fix="give the folder `baker bake` wrote", code="E-NO-FILE") from None
    except OSError as e:
        raise InputError(f"cannot read it ({e.strerror})", subject=f'file "{path}"',
                         code="E-NO-FILE") from None
    try:
        m = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise InputError(f"not valid JSON ({type(e).__name__})", subject=f'file "{path}"',
                         fix="re-bake into this folder", code="E-BAD-JSON") from None
    if not isinstance(m, dict):
        raise _fail(path, "the manifest is not a JSON object")
    if m.get("format") != FORMAT:
        raise _fail(path, f"format is {m.get('format')!r}, not {FORMAT!r}")
    if m.get("version") != VERSION:
        raise _fail(path, f"version {m.get('version')!r} is not supported (this baker reads {VERSION})")
    atlases = m.get("atlases")
    if not isinstance(atlases, list) or not atlases:
        raise _fail(path, "'atlases' must be a non-empty list")
    for i, a in enumerate(atlases):
        if not isinstance(a, dict):
            raise _fail(path, f"atlas {i} is not an object")
        if a.get("index") != i or not _is_int(a.get("index")):
            raise _fail(path, f"atlas {i} has index {a.get('index')!r}")
        for k in ("width", "height"):
            if not _is_int(a.get(k)) or not 1 <= a[k] <= MAX_SIDE:
                raise _fail(path, f"atlas {i} has {k} {a.get(k)!r}")
        for k in ("file", "preview", "variance", "raw"):
            if k in a:
                resolve_inside(out_dir, a[k], what=f"atlas {i} {k}")
        if "file" not in a:
            raise _fail(path, f"atlas {i} names no file")
    for key in ("objects", "emitters"):
        items = m.get(key, [])
        if not isinstance(items, list):
            raise _fail(path, f"'{key}' must be a list")
        for j, o in enumerate(items):
            if not isinstance(o, dict) or not isinstance(o.get("name"), str):
                raise _fail(path, f"{key} entry {j} has no name")
            if key == "objects" and (not _is_int(o.get("atlas")) or not -1 <= o["atlas"] < len(atlases)):
                raise _fail(path, f"object {o['name']!r} has atlas {o.get('atlas')!r}")
            if key == "emitters" and not isinstance(o.get("kind"), str):
                raise _fail(path, f"emitter {o['name']!r} has no kind")
    for key in ("settings", "stats"):
        if not isinstance(m.get(key, {}), dict):
            raise _fail(path, f"'{key}' must be an object")
    for key in ("blend", "scene", "transport"):
        v = m.get(key)
        if v is not None:
            resolve_inside(out_dir, v, what=key)
    directional = m.get("directional")
    if directional is not None:  # a directional bake's atlases (baker.sh)
        if not isinstance(directional, dict) or not isinstance(directional.get("atlases"), list):
            raise _fail(path, "'directional' must be an object with a list 'atlases'")
        for i, d in enumerate(directional["atlases"]):
            names = (d.get("sh"), d.get("direction"), d.get("ambient"), d.get("directional")) \
                if isinstance(d, dict) else None
            if names is None or not isinstance(names[0], list):
                raise _fail(path, f"directional atlas {i} is not an object with a list 'sh'")
            for name in [*names[0], *names[1:]]:
                resolve_inside(out_dir, name, what=f"directional atlas {i} file")
    return m
