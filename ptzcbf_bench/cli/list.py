"""``ptzcbf-bench list``: the registered methods, solvers, systems, scenarios and properties.

A solver's availability comes from package metadata (installed? which version?), without
importing the solver package, so ``list`` stays fast; an install that is present but broken
is reported when the solver is used (a one-line "not available" error naming the import
error). ``--check-imports`` imports every solver package as well (slower: cvxpy alone takes
about a second).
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

    Solvers' ``available`` / ``version`` / ``reason`` come from
    :meth:`~ptzcbf_bench.model.solver.SolverBackend.availability` (package metadata, nothing
    imported; ``checked`` is ``"metadata"``), or with ``check_imports`` from
    :meth:`~ptzcbf_bench.model.solver.SolverBackend.import_check` (``checked`` is ``"import"``).
    """
    from ptzcbf_bench.model.registry import KINDS, registry

    reg = registry()
    out: dict[str, list[dict[str, str]]] = {}
    for kind in KINDS:
        rows = []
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
