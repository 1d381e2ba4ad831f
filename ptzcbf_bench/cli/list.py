"""``ptzcbf-bench list``: the registered methods, solvers, systems, scenarios and properties.

Solvers' availability comes from package metadata without importing them, so ``list`` stays fast
(cvxpy alone takes about a second to import); ``--check-imports`` imports every solver package.
"""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["METADATA_NOTE", "list_rows", "register", "run"]

METADATA_NOTE = (
    "solvers: 'available' is from package metadata (installed, version), without importing the "
    "solver package; a broken install is reported when the solver is used. "
    "`ptzcbf-bench list --check-imports` imports each one."
)
"""The footnote under the solvers table (its ``checked`` column: ``metadata`` or ``import``)."""


def register(subparsers: Any) -> None:
    """Add the ``list`` subcommand to ``subparsers`` (an ``argparse`` sub-parser action)."""
    p = subparsers.add_parser("list", help="list registered methods, solvers, systems and scenarios")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument(
        "--check-imports",
        action="store_true",
        help="import every solver package to check availability (default: package metadata only; slower)",
    )
    p.set_defaults(run=run)


def _solver_row(obj: Any, check_imports: bool) -> dict[str, str]:
    try:
        av = obj.import_check() if check_imports else obj.availability()
    except Exception as exc:  # noqa: BLE001 - a third party's availability() must not take list down
        return {"available": "no", "version": "", "reason": f"availability() raised {exc!r}", "checked": "error"}
    checked = getattr(av, "checked", "import" if check_imports else "metadata")
    return {
        "available": "yes" if av.available else "no",
        "version": av.version,
        "reason": av.reason,
        "checked": checked,
    }


def list_rows(check_imports: bool = False) -> dict[str, list[dict[str, str]]]:
    """What ``ptzcbf-bench list`` shows, as data (the meta-tests compare it with the registry).

    Solvers' ``checked`` is ``"metadata"`` (``availability()``) or, with ``check_imports``, ``"import"``
    (``import_check()``). Properties are described from their source (the ``property_check``
    decorator's ``reference`` and ``claim``) without importing the verifier, unless ``check_imports``
    or the source does not say.
    """
    from ptzcbf_bench.model.registry import KINDS, loaded_registry, registry

    static = None if check_imports else _static_properties()
    loaded = loaded_registry()  # if something loaded it: with the plugins registered through the API
    reg = registry() if static is None else (loaded if loaded is not None else _registry_without_properties())
    out: dict[str, list[dict[str, str]]] = {}
    for kind in KINDS:
        rows = []
        if kind == "properties" and static is not None:
            out[kind] = static
            continue
        for entry in reg.entries(kind):
            row = {"name": entry.name, "source": entry.source}
            obj = entry.obj
            if kind == "solvers":
                row.update(_solver_row(obj, check_imports))
            elif kind == "scenarios":
                row["description"] = obj.description
            else:
                doc = (getattr(obj, "__doc__", "") or "").strip().splitlines()
                row["description"] = doc[0] if doc else ""
            rows.append(row)
        for (k, name), err in sorted(reg.broken.items()):
            if k == kind:
                rows.append({"name": name, "source": "BROKEN", "description": err, "available": "no"})
        out[kind] = rows
    return out


def _entry_points(kind: str) -> list[Any]:
    """The entry points of one plugin group, as :meth:`Registry.load_entry_points` selects them."""
    import importlib.metadata
    import os

    from ptzcbf_bench.model.registry import DISABLE_ENV, OWN_DISTRIBUTION

    own_only = os.environ.get(DISABLE_ENV, "").strip().lower() not in ("", "0", "false", "no")

    def own(ep: Any) -> bool:
        return ep.dist is not None and ep.dist.name.lower().replace("_", "-").replace(".", "-") == OWN_DISTRIBUTION

    eps = sorted(importlib.metadata.entry_points().select(group=f"ptzcbf_bench.{kind}"), key=lambda e: e.name)
    return [e for e in eps if not own_only or own(e)]


def _static_properties() -> list[dict[str, str]] | None:
    """The properties' rows read from their source files (``None`` where one cannot be read so)."""
    import ast
    import importlib.util

    rows = []
    for ep in _entry_points("properties"):
        module, _, attr = ep.value.partition(":")
        try:
            spec = importlib.util.find_spec(module)
            if spec is None or not spec.origin or not spec.origin.endswith(".py"):
                return None
            with open(spec.origin, encoding="utf-8") as fh:
                tree = ast.parse(fh.read())
        except (ImportError, OSError, SyntaxError, ValueError):
            return None
        found = None
        for node in tree.body:
            if not (isinstance(node, ast.FunctionDef) and node.name == attr):
                continue
            for deco in node.decorator_list:
                if isinstance(deco, ast.Call) and getattr(deco.func, "id", "") == "property_check":
                    kw = {k.arg: k.value for k in deco.keywords}
                    claim, ref = kw.get("claim"), kw.get("reference")
                    texts = [c.value for c in (ref, claim) if isinstance(c, ast.Constant) and isinstance(c.value, str)]
                    if len(texts) == 2:
                        found = f"{texts[0]}: {texts[1]}."
        if found is None:
            return None
        rows.append(
            {"name": ep.name, "source": ep.dist.name if ep.dist is not None else "unknown", "description": found}
        )
    return rows


def _registry_without_properties() -> Any:
    """A registry of every kind but the properties (whose modules import the verifier), loaded as
    :meth:`Registry.load_entry_points` loads it (a plugin that raises is kept aside as broken)."""
    from ptzcbf_bench.model.errors import PluginError
    from ptzcbf_bench.model.registry import KINDS, Registry

    reg = Registry(load_entry_points=False)
    for kind in KINDS:
        if kind == "properties":
            continue
        for ep in _entry_points(kind):
            dist = ep.dist.name if ep.dist is not None else "unknown"
            try:
                obj = ep.load()
            except Exception as exc:  # noqa: BLE001 - a third party's import error must not take list down
                reg.broken[(kind, ep.name)] = f"import of {ep.value!r} from {dist} raised {exc!r}"
                continue
            try:
                reg.register(kind, ep.name, obj, source=dist)
            except PluginError as exc:
                reg.broken[(kind, ep.name)] = str(exc)
    return reg


def run(args: argparse.Namespace) -> int:
    """Print :func:`list_rows` as tables (or as JSON with ``--json``)."""
    rows = list_rows(check_imports=bool(getattr(args, "check_imports", False)))
    if args.json:
        import json

        print(json.dumps(rows, indent=2))
        return 0
    from rich.console import Console
    from rich.table import Table

    console = Console(width=160)
    for kind, items in rows.items():
        if not items:
            continue
        table = Table(title=kind, title_justify="left")
        cols = list(dict.fromkeys(k for r in items for k in r))
        for c in cols:
            table.add_column(c, overflow="fold")
        for r in items:
            table.add_row(*(r.get(c, "") for c in cols))
        console.print(table)
        if kind == "solvers" and any(r.get("checked") == "metadata" for r in items):
            console.print(METADATA_NOTE, markup=False, highlight=False)
    return 0
