"""Imports flow one way and the import graph has no cycle (ARCHITECTURE.md; issues 16, 22).

Layers, lowest first: ``fields``/``scene``/``_version`` → ``forward`` → ``data`` (its
subpackages ``output``, ``synthetic``, ``afm``, and the features task) → ``inference`` |
``classify`` → ``studies`` and ``batch`` → ``api`` → ``cli*`` (docs/architecture.md).
A module may import its own layer and the ones below; ``inference`` and ``classify``
do not import each other; nothing of the library imports a ``cli*`` module; inside
``data``, ``output`` imports neither ``synthetic`` nor ``afm``. Checked on the source
(every ``import`` statement, also those inside functions, relative ones resolved), and
every module is imported once so that a broken import fails here. The graph of those
imports, between modules, has no cycle (issue 22 §3): a cycle hidden by a function-level
import fails as well as one at module level.
"""

from __future__ import annotations

import ast
import importlib
import pkgutil
from pathlib import Path

import pytest

import brushmap

PKG = Path(brushmap.__file__).parent


def _layer(mod: str) -> tuple[int, str]:
    parts = mod.split(".")
    if len(parts) == 1 or parts[1] in ("__init__", "__main__"):
        return (0, "root") if len(parts) == 1 else (7, "main")
    top = parts[1]
    if top in ("fields", "scene", "scenes", "_version"):
        return 0, "ground"
    if top == "forward":
        return 1, "forward"
    if top in ("data", "tasks"):
        return 2, "data"
    if top in ("inference", "classify"):
        return 3, top
    if top in ("studies", "batch"):
        return 4, top
    if top == "api":  # the public functions of ``import brushmap``, over the studies
        return 5, "api"
    if top.startswith("cli"):
        return 6, "cli"
    raise AssertionError(f"module {mod} has no layer in tests/test_layers.py")


def _modules() -> list[str]:
    names = ["brushmap"]
    for m in pkgutil.walk_packages([str(PKG)], prefix="brushmap."):
        names.append(m.name)
    return sorted(names)


def _imports(mod: str) -> set[str]:
    spec = importlib.util.find_spec(mod)
    tree = ast.parse(Path(spec.origin).read_text())
    pkg = mod if spec.submodule_search_locations else mod.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("brushmap")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            if target.startswith("brushmap"):
                out.add(target)
                for a in node.names:  # `from . import x` may name a module
                    cand = f"{target}.{a.name}"
                    if importlib.util.find_spec(cand.split(".")[0]) and _is_module(cand):
                        out.add(cand)
    return out


def _is_module(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


@pytest.mark.parametrize("mod", _modules())
def test_every_module_imports(mod):
    importlib.import_module(mod)


@pytest.mark.parametrize("mod", [m for m in _modules() if m != "brushmap"])
def test_imports_flow_one_way(mod):
    lv, name = _layer(mod)
    for imp in _imports(mod):
        if imp == "brushmap":
            continue
        ilv, iname = _layer(imp)
        if name == "main":
            continue
        assert iname != "cli" or name == "cli", f"{mod} imports the CLI module {imp}"
        assert ilv <= lv, f"{mod} (layer {name}) imports {imp} (layer {iname}) from above"
        assert {name, iname} != {"inference", "classify"}, f"{mod} imports {imp}"


@pytest.mark.parametrize(
    "mod", [m for m in _modules() if m.startswith("brushmap.cli.") and m != "brushmap.cli.__main__"]
)
def test_command_modules_do_not_import_the_cli_back(mod):
    """Issue 16 §3 / 22 §3: shared CLI helpers live in brushmap.cli.options, which imports
    no command; no command module imports the package ``brushmap.cli`` back."""
    assert "brushmap.cli" not in _imports(mod), f"{mod} imports brushmap.cli"


def _edges(mod: str) -> set[str]:
    """The modules ``mod`` imports, as the graph counts them: ``from pkg import sub`` of a
    submodule is an edge to ``pkg.sub`` only (the parent package is initialised first
    anyway, whatever imports it), ``from pkg import name`` of anything else an edge to
    ``pkg`` (its ``__init__``)."""
    spec = importlib.util.find_spec(mod)
    tree = ast.parse(Path(spec.origin).read_text())
    pkg = mod if spec.submodule_search_locations else mod.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("brushmap")}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join([*base, *([node.module] if node.module else [])])
            else:
                target = node.module or ""
            if not target.startswith("brushmap"):
                continue
            for a in node.names:
                sub = f"{target}.{a.name}"
                out.add(sub if _is_module(sub) else target)
    return out


def _graph() -> dict[str, set[str]]:
    """Module → the brushmap modules it imports (a package stands for its __init__)."""
    mods = set(_modules())
    return {m: {i for i in _edges(m) if i in mods and i != m} for m in sorted(mods)}


def _components(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components with more than one module or a self-import
    (Tarjan's algorithm, iterative): the modules of every cycle."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    comps: list[set[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = set()
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.add(w)
                        if w == v:
                            break
                    if len(comp) > 1 or v in graph[v]:
                        comps.append(comp)
    return comps


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (as a closed path) per strongly connected component (:func:`_components`):
    a shortest one through the component's first module."""
    out = []
    for comp in _components(graph):
        start = min(comp)
        prev = {start: None}
        queue = [start]
        end = None
        while queue and end is None:
            v = queue.pop(0)
            for w in sorted(graph[v] & comp):
                if w == start:
                    end = v
                    break
                if w not in prev:
                    prev[w] = v
                    queue.append(w)
        path = [start]
        while end is not None and end != start:
            path.insert(1, end)
            end = prev[end]
        out.append([*path, start])
    return out


def test_cycle_finder_finds_a_hidden_cycle():
    """The checker itself: a cycle closed by one edge is found and printed in order."""
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": {"e"}}
    assert sorted(_cycles(g)) == [["a", "b", "c", "a"], ["e", "e"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_function_level_imports_are_edges():
    """``measured.curves_map`` imports ``output.io`` inside the function: an edge."""
    assert "brushmap.data.output.io" in _imports("brushmap.data.afm.measured")


#: Cycles known and waiting for their fix, each with why it exists and how it goes away.
#: Every other cycle fails; a known one that is gone fails too (remove it here).
KNOWN_CYCLES: dict[frozenset, str] = {}


def test_import_graph_has_no_cycle():
    graph = _graph()
    comps = [frozenset(c) for c in _components(graph)]
    new = [c for c in _cycles(graph) if frozenset(c) not in KNOWN_CYCLES]
    assert not new and set(comps) <= set(KNOWN_CYCLES), (
        "import cycles (function-level imports count):\n"
        + "\n".join(" -> ".join(c) for c in new)
        + "".join(f"\n{sorted(c)}" for c in comps if c not in KNOWN_CYCLES)
    )
    gone = set(KNOWN_CYCLES) - set(comps)
    assert not gone, f"no longer a cycle, remove it from KNOWN_CYCLES: {sorted(map(sorted, gone))}"


@pytest.mark.parametrize("mod", [m for m in _modules() if m.startswith("brushmap.data.output")])
def test_output_imports_no_other_data_job(mod):
    for imp in _imports(mod):
        assert not imp.startswith(("brushmap.data.synthetic", "brushmap.data.afm")), (
            f"{mod} imports {imp}"
        )


@pytest.mark.parametrize("mod", _modules())
def test_every_import_statement_resolves(mod):
    """Also those inside functions, which importing the module does not run: every name
    a ``from brushmap... import name`` takes exists (a moved module or function fails
    here, not when the function is first called)."""
    spec = importlib.util.find_spec(mod)
    tree = ast.parse(Path(spec.origin).read_text())
    pkg = mod if spec.submodule_search_locations else mod.rsplit(".", 1)[0]
    missing = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.ImportFrom):
            continue
        if node.level:
            base = pkg.split(".")
            base = base[: len(base) - node.level + 1]
            target = ".".join([*base, *([node.module] if node.module else [])])
        else:
            target = node.module or ""
        if not target.startswith("brushmap"):
            continue
        m = importlib.import_module(target)
        for a in node.names:
            if not (hasattr(m, a.name) or _is_module(f"{target}.{a.name}")):
                missing.append(f"line {node.lineno}: {target} has no {a.name}")
    assert not missing, f"{mod}: " + "; ".join(missing)


def test_the_package_does_not_import_the_test_oracles():
    """Issue 22 §3: reference loops live in tests/oracles.py; no module of the package
    imports ``tests`` (every import statement, also inside functions), and the oracles
    the tests use are gone from the package."""
    for mod in _modules():
        spec = importlib.util.find_spec(mod)
        tree = ast.parse(Path(spec.origin).read_text())
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level:
                names = [node.module or ""]
            assert not any(n == "tests" or n.startswith("tests.") for n in names), mod
    from brushmap.forward import exact, reference, system

    for module, name in (
        (system, "_solve_piecewise_loop"),
        (reference, "_RadauPropagator"),
        (exact, "expm_propagator"),
    ):
        assert not hasattr(module, name), f"{module.__name__}.{name} is a test oracle"
