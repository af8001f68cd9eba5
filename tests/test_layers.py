"""Imports flow one way (ARCHITECTURE.md; issue 16 "Must show").

Layers, lowest first: ``fields``/``scene`` → ``forward`` → ``data`` (and the
features task) → ``inference`` | ``classify`` → ``studies`` and ``batch`` → ``api`` →
``cli*``.
A module may import its own layer and the ones below; ``inference`` and ``classify``
do not import each other; nothing of the library imports a ``cli*`` module. Checked on
the source (every ``import`` statement, also those inside functions), and every module
is imported once so that a broken import fails here.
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
    if top in ("fields", "scene", "scenes"):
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
