"""``ptzcbf-bench list``: the registered methods, solvers, systems, scenarios and properties."""

from __future__ import annotations

import argparse
from typing import Any

__all__ = ["list_rows", "register", "run"]


def register(subparsers: Any) -> None:
    """Add the ``list`` subcommand to ``subparsers`` (an ``argparse`` sub-parser action)."""
    p = subparsers.add_parser("list", help="list registered methods, solvers, systems and scenarios")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(run=run)


def list_rows() -> dict[str, list[dict[str, str]]]:
    """What ``ptzcbf-bench list`` shows, as data (the meta-tests compare it with the registry)."""
    from ptzcbf_bench.model.registry import KINDS, registry

    reg = registry()
    out: dict[str, list[dict[str, str]]] = {}
    for kind in KINDS:
        rows = []
        for entry in reg.entries(kind):
            row = {"name": entry.name, "source": entry.source}
            obj = entry.obj
            if kind == "solvers":
                av = obj.availability()
                row.update(available="yes" if av.available else "no", version=av.version, reason=av.reason)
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
    rows = list_rows()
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
    return 0
