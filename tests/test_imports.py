"""The import graph of ``baker/``: no cycles, and light commands stay light.

Every ``import`` / ``from ... import`` of a baker module counts, at any nesting level: a lazy
import inside a function is the same dependency as one at the top, only deferred.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "baker"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _modules() -> dict[str, Path]:
    """{dotted name: file} for every module and package under baker/ (baker/blender too)."""
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _resolve(name: str, known: set[str]) -> str | None:
    """The baker module ``name`` refers to (``baker.a.b`` may be a function ``b`` of module
    ``baker.a``): the longest prefix that is a module, or None outside baker."""
    while name:
        if name in known:
            return name
        name = name.rpartition(".")[0]
    return None


def import_graph() -> dict[str, set[str]]:
    """{module: baker modules it imports}, from the source (ast), not from running it."""
    mods = _modules()
    known = set(mods)
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: "." is the package, each further dot one level up
                    base = package.split(".")
                    base = base[:len(base) - (node.level - 1)]
                    prefix = ".".join(base + ([node.module] if node.module else []))
                else:
                    prefix = node.module or ""
                # "from pkg import sub" imports the module pkg.sub when there is one
                targets = [f"{prefix}.{a.name}" for a in node.names] or [prefix]
            for t in targets:
                dep = _resolve(t, known)
                if dep is not None and dep != mod:
                    graph[mod].add(dep)
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted:
    every module of one imports every other, directly or not."""
    index, low, stack, on_stack, comps = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(comps)


def shortest_cycle(graph: dict[str, set[str]], comp: list[str]) -> list[str]:
    """A shortest import cycle through the first module of ``comp`` (breadth first), as
    [a, b, ..., a]."""
    start, inside = comp[0], set(comp)
    parent, frontier = {start: None}, [start]
    while frontier:
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & inside):
                if w == start:
                    path = [v]
                    while parent[path[-1]] is not None:
                        path.append(parent[path[-1]])
                    return path[::-1] + [start]
                if w not in parent:
                    parent[w] = v
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"{comp} is not strongly connected")


def describe_cycles(graph: dict[str, set[str]]) -> list[str]:
    """One line per strongly connected component: a shortest cycle, and every module in it."""
    lines = []
    for comp in strongly_connected(graph):
        line = " -> ".join(shortest_cycle(graph, comp))
        lines.append(line + (f"   (all of: {', '.join(comp)})" if len(comp) > 2 else ""))
    return lines


def test_graph_sees_lazy_and_relative_imports():
    g = import_graph()
    assert "baker.blender.extract" in g and "baker.errors" in g["baker.blender.extract"]
    assert "baker.pipeline" in g["baker.cli"]  # imported inside _bake


def test_cycles_are_found_and_described():
    g = {"a": {"b"}, "b": {"c", "a"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert strongly_connected(g) == [["a", "b", "c"]]
    assert describe_cycles(g) == ["a -> b -> a   (all of: a, b, c)"]
    assert describe_cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    cycles = describe_cycles(import_graph())
    assert not cycles, "import cycles among baker modules:\n" + "\n".join(cycles)


BASE = {"baker.errors", "baker.color", "baker.texels"}  # import no baker module at all


def test_scene_is_the_bottom_layer():
    """scene.py (the Scene dataclasses) imports only base modules and leaf modules (ones that
    import no baker module but base ones)."""
    g = import_graph()
    assert not [m for m in BASE if g[m]], {m: sorted(g[m]) for m in BASE}
    for dep in g["baker.scene"]:
        assert g[dep] <= BASE, f"baker.scene imports {dep}, which imports {sorted(g[dep])}"


def _imported_by(code: str) -> set[str]:
    r = subprocess.run([sys.executable, "-c", f"import sys\n{code}\nprint(' '.join(sys.modules))"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return set(r.stdout.split())


HEAVY = ("numpy", "numba", "embreex", "xatlas", "scipy", "bpy", "tqdm")


@pytest.mark.parametrize("argv", [["--help"], ["bake", "--help"], ["validate", "--help"]])
def test_help_imports_no_numpy(argv):
    """``baker --help``, ``baker bake --help`` and ``baker validate --help`` answer before numpy
    would finish loading."""
    code = ("from baker.cli import main\n"
            f"try:\n    main({argv!r})\nexcept SystemExit:\n    pass")
    loaded = _imported_by(code)
    assert not [m for m in HEAVY if m in loaded]


def test_validate_package_loads_its_parts_on_first_use():
    """Importing baker.validate (which ``baker --help`` does, for ``baker.validate.cli``) loads
    only its defaults; a name of its public API loads the module that holds it."""
    loaded = _imported_by("import baker.validate.cli")
    assert not [m for m in HEAVY if m in loaded]
    assert not [m for m in loaded if m.startswith("baker.validate.") and m not in
                ("baker.validate.cli", "baker.validate.defaults")]
    loaded = _imported_by("from baker.validate import compared_texels")
    assert "baker.validate.bake" in loaded and "baker.validate.run" not in loaded


TRACER = ("embreex", "xatlas", "bpy", "baker.accel", "baker.charts", "baker.film",
          "baker.integrators.path", "baker.integrators.fast_path", "baker.integrators.radiosity.tracing",
          "baker.raster", "baker.lights", "baker.pipeline",
          # the validator; not its package, its cli or its defaults (every baker run loads those)
          "baker.validate.bake", "baker.validate.reference", "baker.validate.stats",
          "baker.validate.images", "baker.validate.report", "baker.validate.run")


def test_transport_imports_no_tracer_and_no_jit():
    loaded = _imported_by("import baker.integrators.radiosity.transport")
    assert not [m for m in TRACER + ("numba",) if m in loaded]


def test_relight_imports_only_what_it_uses(tmp_path):
    """``baker relight`` loads the transport, sums its stored solutions, denoises and writes:
    no ray tracing, no charts, no Blender, and neither numba (`baker.post.dilate` is numpy
    where numba is not loaded) nor scipy (no solve, no form factors to read)."""
    import baker
    from baker.scene import Light, Material, from_objects

    from _scenes import mat4, quad

    scene = from_objects([quad("floor", (0, 0, 0), 1.0)], [Material("grey", (0.7, 0.7, 0.7))],
                         lights=(Light("A", "POINT", (1, 1, 1), 500.0, mat4([0.3, -0.2, 1.0])),))
    baker.bake(scene, out=tmp_path / "bake", method="radiosity", samples=8, bounces=2,
               texels_per_unit=8)
    loaded = _imported_by(f"from baker.cli import main\n"
                          f"assert main(['relight', {str(tmp_path / 'bake')!r}, '--emitter', 'A=2', "
                          f"'--out', {str(tmp_path / 'x2')!r}, '--quiet']) == 0")
    assert (tmp_path / "x2" / "manifest.json").is_file()
    assert "baker.integrators.radiosity.transport" in loaded
    assert not [m for m in TRACER if m in loaded]
    assert not [m for m in ("numba", "scipy") if m in loaded]
