"""The layout stays readable: short modules, short functions, old import paths still working.

Sizes are counted on the source as a maintainer reads it: a module's lines, a function's lines
from its ``def`` to its end *without* its docstring (numpydoc docstrings giving shapes and units
are wanted, not a size problem). The walls between packages are checked by import-linter in
``.ci/lint-imports`` (contracts in ``pyproject.toml``), not here.
"""

from __future__ import annotations

import ast
import importlib
import sys
import warnings
from pathlib import Path

import pytest

from ptzcbf_bench import _compat

ROOT = Path(__file__).resolve().parents[1]
SOURCES = [ROOT / "ptzcbf_bench", ROOT / "methods", ROOT / "properties"]
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80

# Each exception names the reason it is one.
ALLOWED_LONG_MODULES: dict[str, str] = {}
ALLOWED_LONG_FUNCTIONS: dict[str, str] = {}


def _sources() -> list[Path]:
    return sorted(p for root in SOURCES for p in root.rglob("*.py") if "__pycache__" not in p.parts)


def _function_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    assert node.end_lineno is not None
    total = node.end_lineno - node.lineno + 1
    body = node.body
    if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant):
        doc = body[0]
        if isinstance(doc.value.value, str) and doc.end_lineno is not None:
            total -= doc.end_lineno - doc.lineno + 1
    return total


def test_no_module_is_too_long():
    long = {}
    for path in _sources():
        rel = str(path.relative_to(ROOT))
        n = path.read_text().count("\n")
        if n > MAX_MODULE_LINES and rel not in ALLOWED_LONG_MODULES:
            long[rel] = n
    assert not long, f"modules over {MAX_MODULE_LINES} lines: {long}"


def test_no_function_is_too_long():
    long = {}
    for path in _sources():
        rel = str(path.relative_to(ROOT))
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                n = _function_lines(node)
                key = f"{rel}:{node.name}"
                if n > MAX_FUNCTION_LINES and key not in ALLOWED_LONG_FUNCTIONS:
                    long[key] = n
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines (docstrings excluded): {long}"


def test_allowlists_name_only_what_exists():
    # a stale exception would hide the next long function of that name
    names = {str(p.relative_to(ROOT)) for p in _sources()}
    assert set(ALLOWED_LONG_MODULES) <= names
    for key in ALLOWED_LONG_FUNCTIONS:
        rel, func = key.split(":")
        assert rel in names and f"def {func}(" in (ROOT / rel).read_text(), key


# old modules whose name is now a subpackage: the package re-exports the old module's names
NOW_PACKAGES = {"verify", "bench", "sweep"}


@pytest.mark.parametrize("old", sorted(NOW_PACKAGES))
def test_old_module_names_that_are_packages_now_reexport_them(old):
    package = importlib.import_module(f"ptzcbf_bench.{old}")
    core = importlib.import_module(f"ptzcbf_bench.{_compat.MOVED[old]}")
    missing = [n for n in core.__all__ if getattr(package, n, None) is not getattr(core, n)]
    assert not missing


@pytest.mark.parametrize("old", sorted(set(_compat.MOVED) - NOW_PACKAGES))
def test_old_import_paths_import_the_new_module(old):
    new = importlib.import_module(f"ptzcbf_bench.{_compat.MOVED[old]}")
    name = f"ptzcbf_bench.{old}"
    aliased_at_import = name in ("ptzcbf_bench.simulate", "ptzcbf_bench.registry")
    saved = sys.modules.pop(name, None)
    try:
        if aliased_at_import:
            sys.modules[name] = saved  # type: ignore[assignment]
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            mod = importlib.import_module(name)
        assert mod is new
        if not aliased_at_import:
            assert any(
                issubclass(w.category, DeprecationWarning) and _compat.MOVED[old] in str(w.message) for w in caught
            )
    finally:
        if saved is not None:
            sys.modules[name] = saved


def test_importing_an_old_path_keeps_the_public_functions():
    import ptzcbf_bench

    importlib.import_module("ptzcbf_bench.simulate")
    importlib.import_module("ptzcbf_bench.registry")
    assert callable(ptzcbf_bench.simulate) and not isinstance(ptzcbf_bench.simulate, type(sys))
    assert callable(ptzcbf_bench.registry) and not isinstance(ptzcbf_bench.registry, type(sys))


def test_every_new_module_of_the_map_exists():
    for new in _compat.MOVED.values():
        assert importlib.util.find_spec(f"ptzcbf_bench.{new}") is not None, new
