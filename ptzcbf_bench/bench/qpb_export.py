"""Export a QP set (a barrier-QP replay set) as a qpbenchmark test set.

``export_qpbenchmark(rs, OUT)`` writes, in one go (a temporary folder renamed onto ``OUT``)::

    OUT/<name>.py        a qpbenchmark TestSet (class <Name>: qpbenchmark's own naming rule)
    OUT/data/*.npz       one problem per QP, exactly as ``qpsolvers.Problem.save`` writes it
    OUT/index.json       per file: the QP's name, variable and row names, provenance
    OUT/README.md        what the set is, where it comes from, how to run it

File ``i`` is ``data/<i:05d>_<name>.npz`` (sorted names keep the set's order). Each QP becomes
``P = H, q, G = A[active], h = b[active]``: inactive rows (``b = +inf``) are left out, since qpsolvers'
duality gap would be NaN on an infinite ``h``. Every float is written bit for bit;
:func:`ptzcbf_bench.bench.formats.load_problem_dir` reads ``OUT`` back, names included.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ptzcbf_bench.bench.formats import INDEX_FILE, load_qp_set
from ptzcbf_bench.bench.replay import PROVENANCE_COLUMNS, ReplaySet, file_sha256
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.io import check_writable, json_default
from ptzcbf_bench.model.qp import QP

__all__ = ["EXPORT_FORMAT", "class_name", "export_from", "export_qpbenchmark", "problem_arrays", "set_name"]

EXPORT_FORMAT = "ptzcbf_bench.qpbenchmark_export/1"


def class_name(module: str) -> str:
    """The TestSet class qpbenchmark's ``load_test_set`` looks for in ``<module>.py``."""
    return module.title().replace("_", "")


def set_name(text: str) -> str:
    """A module name for the set from ``text`` (a file stem): lower case, ``[a-z][a-z0-9_]*``."""
    name = re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")
    return name if re.fullmatch(r"[a-z][a-z0-9_]*", name) else f"set_{name}".rstrip("_")


def _check_name(name: str, arg: str) -> None:
    if not re.fullmatch(r"[a-z][a-z0-9_]*", name):
        raise InvalidArgument(arg, name, "expected a module name: a lower-case letter, then letters, digits, '_'")
    if name in sys.stdlib_module_names or name in ("qpbenchmark", "qpsolvers") or importlib.util.find_spec(name):
        raise InvalidArgument(
            arg, name, "a module of that name is importable here: qpbenchmark would import it instead; choose another"
        )


def problem_arrays(qp: QP) -> dict[str, np.ndarray]:
    """The arrays ``qpsolvers.Problem(P, q, G, h).save`` writes for ``qp`` (active rows only)."""
    act = qp.active
    G = np.array(qp.A[act], dtype=np.float64) if act.any() else None
    h = np.array(qp.b[act], dtype=np.float64) if act.any() else None
    return {
        "P": np.array(qp.H, dtype=np.float64),
        "q": np.array(qp.q, dtype=np.float64),
        "G": np.array(G),
        "h": np.array(h),
        "A": np.array(None),
        "b": np.array(None),
        "lb": np.array(None),
        "ub": np.array(None),
    }


_MODULE = '''#!/usr/bin/env python3
"""{title}: a qpbenchmark test set of {n} problems, exported by ptzcbf-bench.

Run it with qpbenchmark (results and report go to results/ beside this file)::

    python {module}.py run --author NAME
    python {module}.py report --author NAME
"""

import os
from typing import Iterator

import qpbenchmark
from qpbenchmark import Problem
from qpbenchmark.benchmark import main


class {cls}(qpbenchmark.TestSet):
    """{title} ({n} problems, in step order)."""

    data_dir: str

    @property
    def description(self) -> str:
        return {description!r}

    @property
    def title(self) -> str:
        return {title!r}

    @property
    def sparse_only(self) -> bool:
        return False

    def __init__(self):
        super().__init__()
        self.data_dir = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")

    def __iter__(self) -> Iterator[Problem]:
        for fname in sorted(os.listdir(self.data_dir)):
            if fname.endswith(".npz"):
                yield Problem.load(os.path.join(self.data_dir, fname))


if __name__ == "__main__":
    test_set_path = os.path.abspath(__file__)
    results_dir = os.path.join(os.path.dirname(test_set_path), "results")
    os.makedirs(results_dir, exist_ok=True)
    main(test_set_path=test_set_path, results_path=os.path.join(results_dir, "qpbenchmark_results.csv"))
'''


def _readme(module: str, title: str, description: str, rs: ReplaySet, source: dict[str, Any], dropped: int) -> str:
    structures = sorted({(qp.var_names, qp.row_names) for qp in rs.qps})
    shapes = "; ".join(f"variables {', '.join(v)}; rows {', '.join(r)}" for v, r in structures[:4])
    return f"""# {title}

{description}

{len(rs)} problems `data/<i>_<name>.npz`, one per QP of the set, in its order (the step order of
a replay set; file names sort in that order and `{module}.py` yields them sorted). Exported by
`ptzcbf-bench bench export --format qpbenchmark` from `{source.get("path", "?")}`
(SHA-256 `{source.get("sha256", "?")}`).

- Each file is a `qpsolvers.Problem` as `Problem.save` writes it: `P = H`, `q`, `G = A` and
  `h = b` over the QP's active rows; `A`, `b`, `lb`, `ub` absent (pickled `None`). Rows switched off
  (`b = +inf`) are left out ({dropped} rows over the set): qpsolvers' duality gap is NaN on an
  infinite `h`. Input bounds stay rows of `G`, as ptzcbf-bench's backends see them.
- `index.json`: per file the QP's name, variable and row names (of the kept rows) and its
  provenance (scenario, case, method, driving solver, step, t, h_g, h_s).
- Structure: {shapes}.

Run it with qpbenchmark (`pip install qpbenchmark`):

    python {module}.py run --author NAME       # every solver x settings; results/ and {module}.md
    qpbenchmark {module}.py --results-path results/qpbenchmark_results.csv run --solver daqp --author NAME

Read it back with ptzcbf-bench (names and provenance restored from `index.json`):

    ptzcbf-bench bench --replay THIS_FOLDER --settings default,high_accuracy --tiers cold --out results/x

The QPs are ptzcbf-bench's own recordings (MIT licence, as the project).
"""


def _write_set(tmp: Path, rs: ReplaySet, module: str, title: str, description: str, source: dict[str, Any]) -> None:
    data = tmp / "data"
    data.mkdir()
    entries = []
    dropped = 0
    for i, (qp, name) in enumerate(zip(rs.qps, rs.names)):
        fname = f"{i:05d}_{set_name(name)[:80]}.npz"
        with open(data / fname, "wb") as fh:
            np.savez(fh, **problem_arrays(qp))  # type: ignore[arg-type]
        act = qp.active
        dropped += int((~act).sum())
        prov = rs.provenance.iloc[i]
        entries.append(
            {
                "file": fname,
                "name": name,
                "var_names": list(qp.var_names),
                "row_names": [r for r, a in zip(qp.row_names, act) if a],
                "dropped_rows": [r for r, a in zip(qp.row_names, act) if not a],
                "provenance": {c: _plain(prov[c]) for c in PROVENANCE_COLUMNS if c in prov},
            }
        )
    index = {"format": EXPORT_FORMAT, "source": source, "test_set": module, "problems": entries}
    (tmp / INDEX_FILE).write_text(json.dumps(index, indent=1, default=json_default) + "\n", encoding="utf-8")
    text = _MODULE.format(module=module, cls=class_name(module), title=title, description=description, n=len(rs))
    (tmp / f"{module}.py").write_text(text, encoding="utf-8")
    (tmp / "README.md").write_text(_readme(module, title, description, rs, source, dropped), encoding="utf-8")


def export_qpbenchmark(
    rs: ReplaySet,
    out: str | os.PathLike[str],
    *,
    name: str,
    source: dict[str, Any] | None = None,
    out_arg: str = "OUT",
    name_arg: str = "--name",
) -> Path:
    """Write ``rs`` as a qpbenchmark test set in folder ``out`` (see the module docstring).

    Parameters
    ----------
    name : str
        Module name of the TestSet (``acc_seed_small`` -> ``acc_seed_small.py``, class ``AccSeedSmall``).
    source : dict, optional
        Where the set came from (``path``, ``sha256``), kept in ``index.json`` and the README.

    Raises
    ------
    InvalidArgument
        ``out`` exists and is not an empty folder, or ``name`` is no usable module name.
    """
    _check_name(name, name_arg)
    target = Path(out)
    if target.exists() and (not target.is_dir() or any(target.iterdir())):
        raise InvalidArgument(out_arg, str(out), "exists and is not an empty folder (an export writes a new set)")
    if not len(rs):
        raise InvalidArgument("--replay", len(rs), "the set holds no QPs")
    parent = target.parent if str(target.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    source = {**(source or {}), "n_qps": len(rs), "meta": rs.meta}
    title = f"ptzcbf-bench QP set {name}"
    default = f"{len(rs)} barrier-QP controller problems recorded by ptzcbf-bench"
    description = str(rs.meta.get("description") or default)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".tmp", dir=parent))
    try:
        _write_set(tmp, rs, name, title, description, source)
        os.chmod(tmp, 0o777 & ~_umask())
        if target.exists():
            target.rmdir()
        os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return target


def export_from(
    source: str | os.PathLike[str], out: str | os.PathLike[str], *, name: str | None, limit: int = 0, stride: int = 1
) -> tuple[Path, int, str]:
    """``bench export``: read ``source`` (anything :func:`~ptzcbf_bench.bench.formats.load_qp_set` reads),
    keep every ``stride``-th QP, then the first ``limit`` (0: all), write it with :func:`export_qpbenchmark`.

    Returns
    -------
    tuple of (Path, int, str)
        The folder, the number of problems and the module name (default: from ``source``'s name).
    """
    for key, value, low in (("--stride", stride, 1), ("--limit", limit, 0)):
        if value < low:
            raise InvalidArgument(key, value, f"must be >= {low}")
    src = Path(source)
    name = name or set_name(src.stem if src.is_file() else src.name)
    _check_name(name, "--name")
    check_writable(Path(out).parent if str(Path(out).parent) else ".", "OUT")
    rs = load_qp_set(src, "--replay")
    rs = rs.select(range(0, len(rs), stride))
    if limit:
        rs = rs.select(range(min(len(rs), limit)))
    sha = file_sha256(src) if src.is_file() else ""
    path = export_qpbenchmark(rs, out, name=name, source={"path": str(src), "sha256": sha})
    return path, len(rs), name


def _plain(value: Any) -> Any:
    """A provenance value as standard JSON (NaN as null)."""
    value = value.item() if isinstance(value, np.generic) else value
    return None if isinstance(value, float) and value != value else value


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
