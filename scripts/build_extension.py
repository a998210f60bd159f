"""Build the Blender extension zip: ``python scripts/build_extension.py --out DIR``.

Writes ``DIR/baker-<version>.zip`` in the layout Blender's own builder (``blender --command
extension build``) makes: ``blender_manifest.toml`` and the add-on's modules at the root, and
``wheels/`` with a wheel of baker itself and of each of its runtime dependencies
(pyproject.toml's ``dependencies``, pinned to the versions installed here, with their own
dependencies), listed in the manifest's ``wheels``. Packages Blender ships (numpy, and bpy's
own requests, zstandard, cython with theirs) are left out: Blender's copy is the one imported.

The wheels are downloaded for ``--platform`` (default: manylinux x86-64, CPython 3.11, i.e.
Blender 4.2-4.5 on Linux) into ``--cache`` (default ``build/wheelhouse/`` in the repository,
ignored by git); a later build finds them there without the network. For another platform,
e.g. Windows: ``--platform win_amd64 --manifest-platform windows-x64``.
"""

from __future__ import annotations

import argparse
import importlib.metadata as md
import re
import subprocess
import sys
import tempfile
import tomllib
import zipfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
ADDON = REPO / "addon"
DEFAULT_CACHE = REPO / "build" / "wheelhouse"
LINUX_X64 = ("manylinux_2_28_x86_64", "manylinux_2_17_x86_64", "manylinux2014_x86_64")
# shipped with Blender (its Python's site-packages: numpy, and what bpy itself requires)
BLENDER_SHIPS = {"numpy", "requests", "zstandard", "cython", "certifi", "idna", "urllib3",
                 "charset-normalizer"}
_SAVED = re.compile(r"(?:Saved|File was already downloaded)\s+(\S+\.whl)")


def normalize(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def runtime_requirements() -> list[str]:
    """pyproject.toml's dependencies as ``name==installed version`` (numpy too: it pins the
    resolution to the numpy Blender ships and the tests run with, though it is not bundled).
    `build` pins their own dependencies to the installed versions as well."""
    deps = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["dependencies"]
    names = [re.split(r"[<>=!~;\[ ]", d, maxsplit=1)[0] for d in deps]
    return [f"{n}=={md.version(n)}" for n in names]


def download(reqs: list[str], cache: Path, platforms, python_version: str) -> list[Path]:
    """The wheels of ``reqs`` and their dependencies for ``platforms``: from ``cache`` alone
    when it has them all, else from the index into ``cache``."""
    cache.mkdir(parents=True, exist_ok=True)
    base = [sys.executable, "-m", "pip", "download", "--only-binary=:all:", "--dest", str(cache),
            "--python-version", python_version, "--implementation", "cp",
            "--abi", "cp" + python_version.replace(".", ""), "--disable-pip-version-check"]
    for p in platforms:
        base += ["--platform", p]
    for offline in (True, False):
        cmd = base + (["--no-index", "--find-links", str(cache)] if offline else []) + reqs
        run = subprocess.run(cmd, capture_output=True, text=True)
        if run.returncode == 0:
            return sorted({cache / Path(m).name for m in _SAVED.findall(run.stdout)})
        if not offline:
            sys.exit(f"build_extension: pip download failed:\n{run.stdout}\n{run.stderr}")
    raise AssertionError("unreachable")


def build_baker_wheel(dest: Path) -> Path:
    """A wheel of baker (pure Python, ``py3-none-any``) from the package's files (sources and
    data; no caches), written directly: no build backend and no network needed."""
    import base64
    import hashlib

    version = _version()
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    dist = f"baker-{version}.dist-info"
    files = {}
    for f in sorted((REPO / "baker").rglob("*")):
        rel = f.relative_to(REPO).as_posix()
        if f.is_file() and "__pycache__" not in rel and f.suffix not in (".pyc", ".nbi", ".nbc"):
            files[rel] = f.read_bytes()
    meta = ["Metadata-Version: 2.1", "Name: baker", f"Version: {version}",
            f"Summary: {project['description']}", f"Requires-Python: {project['requires-python']}"]
    meta += [f"Requires-Dist: {d}" for d in project["dependencies"]]
    files[f"{dist}/METADATA"] = ("\n".join(meta) + "\n").encode()
    files[f"{dist}/WHEEL"] = (b"Wheel-Version: 1.0\nGenerator: baker build_extension\nRoot-Is-Purelib: true\n"
                              b"Tag: py3-none-any\n")
    files[f"{dist}/entry_points.txt"] = b"[console_scripts]\nbaker = baker.cli:main\n"
    files[f"{dist}/top_level.txt"] = b"baker\n"

    def digest(data: bytes) -> str:
        return "sha256=" + base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()

    record = "".join(f"{k},{digest(v)},{len(v)}\n" for k, v in files.items()) + f"{dist}/RECORD,,\n"
    files[f"{dist}/RECORD"] = record.encode()
    target = dest / f"baker-{version}-py3-none-any.whl"
    with zipfile.ZipFile(target, "w", zipfile.ZIP_DEFLATED) as z:
        for k, v in files.items():
            z.writestr(zipfile.ZipInfo(k, date_time=(2020, 1, 1, 0, 0, 0)), v, zipfile.ZIP_DEFLATED)
    return target


def _version() -> str:
    text = (REPO / "baker" / "version.py").read_text()
    return re.search(r"__version__\s*=\s*[\"']([^\"']+)", text).group(1)


def manifest_text(version: str, wheels: list[str], platforms: list[str]) -> str:
    """addon/blender_manifest.toml with ``version``, ``wheels`` and ``platforms`` filled in."""
    text = (ADDON / "blender_manifest.toml").read_text()
    listed = "[\n" + "".join(f'    "./wheels/{w}",\n' for w in wheels) + "]"
    text = re.sub(r'(?m)^version = ".*"$', f'version = "{version}"', text)
    text = re.sub(r"(?m)^wheels = \[\]$", f"wheels = {listed}", text)
    return re.sub(r"(?m)^platforms = \[.*\]$", "platforms = [" + ", ".join(f'"{p}"' for p in platforms) + "]",
                  text)


def build(out: Path, cache: Path = DEFAULT_CACHE, platforms=LINUX_X64, python_version: str = "3.11",
          manifest_platforms=("linux-x64",)) -> Path:
    """Build ``out/baker-<version>.zip``; returns its path."""
    version = _version()
    reqs = runtime_requirements()
    found = download(reqs, cache, platforms, python_version)
    # the dependencies' dependencies at the versions installed here too, where they are installed
    pinned = {normalize(r.split("==")[0]) for r in reqs}
    extra = []
    for w in found:
        name, got = normalize(w.name.split("-")[0]), w.name.split("-")[1]
        try:
            have = md.version(name)
        except md.PackageNotFoundError:
            continue
        if name not in pinned and have != got:
            extra.append(f"{name}=={have}")
    if extra:
        found = download(reqs + extra, cache, platforms, python_version)
    wheels = [w for w in found if normalize(w.name.split("-")[0]) not in BLENDER_SHIPS]
    out.mkdir(parents=True, exist_ok=True)
    target = out / f"baker-{version}.zip"
    with tempfile.TemporaryDirectory(prefix="baker-ext-") as tmp:
        own = build_baker_wheel(Path(tmp))
        wheels = sorted(wheels + [own], key=lambda p: p.name)
        part = target.with_name(target.name + ".part")
        with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr("blender_manifest.toml",
                       manifest_text(version, [w.name for w in wheels], list(manifest_platforms)))
            for f in sorted(ADDON.glob("*.py")):
                z.write(f, f.name)
            for w in wheels:  # wheels are zips already: stored, not compressed again
                z.write(w, f"wheels/{w.name}", compress_type=zipfile.ZIP_STORED)
        part.replace(target)
    return target


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, type=Path, help="folder for baker-<version>.zip")
    p.add_argument("--cache", type=Path, default=DEFAULT_CACHE, help="downloaded wheels (default: build/wheelhouse)")
    p.add_argument("--platform", action="append", help="pip platform tag (repeatable; default manylinux x86-64)")
    p.add_argument("--manifest-platform", action="append", help="Blender platform (default linux-x64)")
    p.add_argument("--python-version", default="3.11", help="Blender's Python (4.2-4.5: 3.11)")
    a = p.parse_args(argv)
    zp = build(a.out, a.cache, tuple(a.platform or LINUX_X64), a.python_version,
               tuple(a.manifest_platform or ("linux-x64",)))
    print(f"{zp} ({zp.stat().st_size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
