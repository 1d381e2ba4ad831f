"""QP sets in qpbenchmark's formats, read as the project's QPs (``A z <= b``) without unpickling.

qpbenchmark (https://github.com/qpsolvers/qpbenchmark) test sets store one problem
``min 1/2 x'Px + q'x  s.t.  G x <= h,  A x = b,  lb <= x <= ub`` per ``.npz`` file, written by
``qpsolvers.Problem.save`` (the layout of mpc_qpbenchmark's ``data/``), or many problems in one
Parquet file (``qpbenchmark.ProblemList.to_parquet``, read by ``ParquetTestSet``).

``Problem.save`` stores an absent field as ``np.array(None)``, a pickled 0-d object array;
:func:`read_problem_npz` never unpickles: it accepts an object member only when its bytes are one of
:data:`PICKLED_NONE` and refuses any other pickled entry (a one-line ``InvalidArgument``).

Rows (:func:`problem_qp`): variables ``x[j]``; ``G x <= h`` row ``i`` is ``G[i]`` (``h_i = +inf``
keeps the row, inactive); an equality ``A_i x = b_i`` is the two rows ``A[i]<=``
(``A_i x <= b_i``) and ``A[i]>=`` (``-A_i x <= -b_i``); bounds are the rows ``ub[j]``
(``x_j <= ub_j``) and ``lb[j]`` (``-x_j <= -lb_j``), inactive (``+inf``) where the bound is
infinite. The absolute residuals of the project's check on these rows are qpbenchmark's
(``qpsolvers.Solution.primal_residual`` / ``dual_residual`` / ``duality_gap``) with
``y = y_<= - y_>=`` on equalities and ``z_box = y_ub - y_lb`` on bounds.
"""

from __future__ import annotations

import io
import json
import math
import os
import re
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ptzcbf_bench.bench.replay import PROVENANCE_COLUMNS, ReplaySet, file_sha256, load_replay
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP

__all__ = [
    "FIELDS",
    "INDEX_FILE",
    "PICKLED_NONE",
    "load_problem_dir",
    "load_problem_parquet",
    "load_qp_set",
    "natural_key",
    "problem_qp",
    "read_problem_npz",
]

FIELDS = ("P", "q", "G", "h", "A", "b", "lb", "ub")
"""The fields of a ``qpsolvers.Problem`` file, in ``Problem.save``'s order."""
INDEX_FILE = "index.json"
"""Sidecar of a set written by :mod:`ptzcbf_bench.bench.qpb_export`: names and provenance per file."""
MAX_MEMBER_BYTES = 1 << 30
"""Largest ``.npy`` member read (uncompressed), against zip bombs."""

# fmt: off
_NONE_NP2_P4 = (  # numpy 2.x np.save(np.array(None)): protocol 4, module numpy._core
    b"\x80\x04\x95\x87\x00\x00\x00\x00\x00\x00\x00\x8c\x16numpy._core.multiarray\x94\x8c\x0c_reconstruct\x94\x93"
    b"\x94\x8c\x05numpy\x94\x8c\x07ndarray\x94\x93\x94K\x00\x85\x94C\x01b\x94\x87\x94R\x94(K\x01)h\x03\x8c\x05dtype"
    b"\x94\x93\x94\x8c\x02O8\x94\x89\x88\x87\x94R\x94(K\x03\x8c\x01|\x94NNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK?t\x94b"
    b"\x89]\x94Nat\x94b."
)
_NONE_NP1_P4 = _NONE_NP2_P4.replace(  # the same pickle naming numpy 1.x's numpy.core: frame 134 bytes, name 21
    b"\x95\x87\x00\x00\x00\x00\x00\x00\x00\x8c\x16numpy._core",
    b"\x95\x86\x00\x00\x00\x00\x00\x00\x00\x8c\x15numpy.core",
)
_NONE_NP1_P3 = (  # numpy 1.x np.save(np.array(None)): protocol 3 (mpc_qpbenchmark's files)
    b"\x80\x03cnumpy.core.multiarray\n_reconstruct\nq\x00cnumpy\nndarray\nq\x01K\x00\x85q\x02C\x01bq\x03\x87q\x04Rq"
    b"\x05(K\x01)cnumpy\ndtype\nq\x06X\x02\x00\x00\x00O8q\x07\x89\x88\x87q\x08Rq\t(K\x03X\x01\x00\x00\x00|q\nNNNJ"
    b"\xff\xff\xff\xffJ\xff\xff\xff\xffK?tq\x0bb\x89]q\x0cNatq\rb."
)
_NONE_NP2_P3 = _NONE_NP1_P3.replace(b"cnumpy.core.multiarray\n", b"cnumpy._core.multiarray\n")
# fmt: on
PICKLED_NONE: frozenset[bytes] = frozenset(
    {_NONE_NP2_P4, _NONE_NP1_P4, _NONE_NP1_P3, _NONE_NP2_P3, b"N.", b"\x80\x02N.", b"\x80\x03N.", b"\x80\x04N."}
)
"""The exact bytes accepted as an object ``.npy`` member's data: pickles of ``np.array(None)`` or ``None``."""


def _fail(name: str, path: str | os.PathLike[str], field: str | None, reason: str) -> InvalidArgument:
    where = f"field {field!r}: " if field else ""
    return InvalidArgument(name, str(path), where + reason)


# -- one .npy member, one .npz file ---------------------------------------------------
def _read_member(data: bytes, path: str | os.PathLike[str], field: str, name: str) -> np.ndarray | None:
    """The array stored in one ``.npy`` member (``None`` for a pickled ``None``), never unpickling."""
    fh = io.BytesIO(data)
    try:
        version = np.lib.format.read_magic(fh)
        if version == (1, 0):
            shape, _fortran, dtype = np.lib.format.read_array_header_1_0(fh)
        elif version in ((2, 0), (3, 0)):
            shape, _fortran, dtype = np.lib.format.read_array_header_2_0(fh)
        else:
            raise ValueError(f"unsupported .npy version {version}")
    except ValueError as exc:
        raise _fail(name, path, field, f"not a .npy array ({exc})") from None
    if dtype.hasobject:
        if shape == () and data[fh.tell() :] in PICKLED_NONE:
            return None
        raise _fail(
            name,
            path,
            field,
            f"a pickled object of dtype {dtype} and shape {shape}: refused (only a pickled None is read; "
            "store arrays as numbers, sparse matrices dense)",
        )
    fh.seek(0)
    try:
        return np.asarray(np.lib.format.read_array(fh, allow_pickle=False))
    except ValueError as exc:
        raise _fail(name, path, field, f"unreadable array ({exc})") from None


def read_problem_npz(path: str | os.PathLike[str], name: str = "--replay") -> dict[str, np.ndarray | None]:
    """The fields :data:`FIELDS` of a ``qpsolvers.Problem.save`` file (absent ones ``None``), not unpickling.

    Raises
    ------
    InvalidArgument
        Naming ``name``, the file and the field: not a zip/npz file, a member that is no
        ``.npy`` array, a pickled entry other than ``None``, ``P`` or ``q`` missing.
    """
    out: dict[str, np.ndarray | None] = dict.fromkeys(FIELDS)
    try:
        with zipfile.ZipFile(path) as zf:
            members = {info.filename: info for info in zf.infolist()}
            for field in FIELDS:
                info = members.get(f"{field}.npy")
                if info is None:
                    continue
                if info.file_size > MAX_MEMBER_BYTES:
                    raise _fail(name, path, field, f"member of {info.file_size} bytes (limit {MAX_MEMBER_BYTES})")
                out[field] = _read_member(zf.read(info), path, field, name)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, RuntimeError) as exc:
        raise _fail(name, path, None, f"not a qpsolvers Problem file ({type(exc).__name__}: {exc})") from None
    for field in ("P", "q"):
        if out[field] is None:
            raise _fail(name, path, field, "missing (a qpsolvers Problem file needs P and q)")
    return out


# -- a problem's fields as the project's QP -------------------------------------------
def _float(
    fields: Mapping[str, Any], key: str, path: Any, name: str, shape: tuple[int, ...], finite: bool = False
) -> np.ndarray:
    arr = fields[key]
    if arr.dtype.kind not in "iuf":
        raise _fail(name, path, key, f"expected real numbers, got dtype {arr.dtype}")
    arr = np.asarray(arr, dtype=np.float64)
    if arr.shape != shape:
        raise _fail(name, path, key, f"expected shape {shape}, got {arr.shape}")
    if np.any(np.isnan(arr)):
        raise _fail(name, path, key, "contains NaN")
    if finite and not np.all(np.isfinite(arr)):
        raise _fail(name, path, key, "contains inf")
    return arr


def _pair(fields: Mapping[str, Any], mat: str, rhs: str, path: Any, name: str, n: int) -> tuple[Any, Any]:
    """``(M, v)`` of a constraint block, both present or both absent; ``M`` finite."""
    if (fields[mat] is None) != (fields[rhs] is None):
        given, absent = (mat, rhs) if fields[rhs] is None else (rhs, mat)
        raise _fail(name, path, absent, f"absent while {given!r} is given (both or neither)")
    if fields[mat] is None:
        return None, None
    if fields[rhs].ndim != 1:
        raise _fail(name, path, rhs, f"expected a vector, got shape {fields[rhs].shape}")
    m = int(fields[rhs].shape[0])
    M = _float(fields, mat, path, name, (m, n), finite=True)
    return M, _float(fields, rhs, path, name, (m,))


def problem_qp(fields: Mapping[str, Any], path: str | os.PathLike[str], name: str = "--replay") -> QP:
    """The QP ``A z <= b`` of a problem's fields (see the module docstring for the rows and their names).

    Raises
    ------
    InvalidArgument
        Naming ``name``, the file and the field: a shape, NaN, ``+-inf`` where it means no
        feasible point, a ``P`` that is not symmetric positive definite.
    """
    q = fields["q"]
    if q.ndim != 1:
        raise _fail(name, path, "q", f"expected a vector, got shape {q.shape}")
    n = int(q.shape[0])
    P = _float(fields, "P", path, name, (n, n), finite=True)
    q = _float(fields, "q", path, name, (n,), finite=True)
    G, h = _pair(fields, "G", "h", path, name, n)
    A, b = _pair(fields, "A", "b", path, name, n)
    rows: list[np.ndarray] = []
    rhs: list[np.ndarray] = []
    row_names: list[str] = []
    if G is not None:
        if np.any(h == -np.inf):
            raise _fail(name, path, "h", "contains -inf (no feasible point)")
        rows.append(G)
        rhs.append(h)
        row_names += [f"G[{i}]" for i in range(len(h))]
    if A is not None:
        if not np.all(np.isfinite(b)):
            raise _fail(name, path, "b", "contains inf")
        rows += [A, -A]
        rhs += [b, -b]
        row_names += [f"A[{i}]<=" for i in range(len(b))] + [f"A[{i}]>=" for i in range(len(b))]
    eye = np.eye(n)
    for key, sign, bad in (("ub", 1.0, -np.inf), ("lb", -1.0, np.inf)):
        if fields[key] is None:
            continue
        bound = _float(fields, key, path, name, (n,))
        if np.any(bound == bad):
            raise _fail(name, path, key, f"contains {bad} (no feasible point)")
        rows.append(sign * eye)
        rhs.append(np.where(np.isfinite(bound), sign * bound, np.inf))
        row_names += [f"{key}[{j}]" for j in range(n)]
    A_all = np.vstack(rows) if rows else np.zeros((0, n))
    b_all = np.concatenate(rhs) if rhs else np.zeros(0)
    try:
        return QP(P, q, A_all, b_all, [f"x[{j}]" for j in range(n)], row_names)
    except InvalidArgument as exc:
        field = "P" if exc.name == "H" else "G/A/lb/ub"
        raise _fail(name, path, field, exc.reason) from None


# -- sets: a folder of .npz files, a Parquet problem list ------------------------------
def natural_key(text: str) -> tuple[Any, ...]:
    """Sort key ordering ``LIPMWALK2`` before ``LIPMWALK10`` (runs of digits compared as numbers)."""
    return tuple(int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text))


def _provenance(names: Sequence[str], scenario: str) -> pd.DataFrame:
    """Provenance rows of problems that come with none: the set as scenario, the problem as case."""
    digits = [re.search(r"(\d+)$", stem) for stem in names]
    steps = [int(m.group(1)) if m else i for i, m in enumerate(digits)]
    cols: dict[str, Any] = {"name": list(names), **{col: [""] * len(names) for col in PROVENANCE_COLUMNS}}
    cols.update(scenario=scenario, case=list(names), params="{}", method_params="{}", step=steps)
    cols.update({col: np.full(len(names), np.nan) for col in ("t", "h_g", "h_s")})
    return pd.DataFrame(cols)


def _problem_folder(path: Path) -> Path:
    """``path``, or its ``data/`` when the problems live there (an exported set, mpc_qpbenchmark's layout)."""
    if not any(path.glob("*.npz")) and (path / "data").is_dir():
        return path / "data"
    return path


def load_problem_dir(path: str | os.PathLike[str], name: str = "--replay") -> ReplaySet:
    """Every ``*.npz`` problem of a folder (or of its ``data/``), in natural order of the file names.

    The QP names are the file stems (qpbenchmark's problem names). A set written by
    :func:`ptzcbf_bench.bench.qpb_export.export_qpbenchmark` carries :data:`INDEX_FILE`,
    which restores its original QP, variable and row names and its provenance.
    """
    root = Path(path)
    folder = _problem_folder(root)
    files = sorted(folder.glob("*.npz"), key=lambda p: natural_key(p.stem))
    if not files:
        raise InvalidArgument(name, str(path), "no problem files (*.npz) in this folder or in its data/")
    qps = [problem_qp(read_problem_npz(f, name), f, name) for f in files]
    stems = [f.stem for f in files]
    meta: dict[str, Any] = {
        "source": "qpbenchmark",
        "format": "qpsolvers.Problem.save (.npz per problem)",
        "path": str(folder),
        "files_sha256": {f.name: file_sha256(f) for f in files},
        "problem_files": stems,
    }
    index = _read_index(root, folder, name)
    if index is None:
        return ReplaySet(qps, stems, _provenance(stems, root.name), meta)
    return _apply_index(qps, stems, index, root / INDEX_FILE, name, meta)


def _read_index(root: Path, folder: Path, name: str) -> dict[str, Any] | None:
    for where in (root / INDEX_FILE, folder / INDEX_FILE):
        if where.is_file():
            try:
                data = json.loads(where.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, ValueError) as exc:
                raise _fail(name, where, None, f"unreadable index ({exc})") from None
            if not isinstance(data, dict) or not isinstance(data.get("problems"), list):
                raise _fail(name, where, "problems", "expected a JSON object with a list 'problems'")
            return data
    return None


def _apply_index(
    qps: list[QP], stems: list[str], index: Mapping[str, Any], where: Path, name: str, meta: dict[str, Any]
) -> ReplaySet:
    """The QPs with the names and provenance of an export's index (every file must be listed)."""
    by_stem = {str(e.get("file", "")).removesuffix(".npz"): e for e in index["problems"] if isinstance(e, dict)}
    named: list[QP] = []
    rows: list[dict[str, Any]] = []
    for qp, stem in zip(qps, stems):
        entry = by_stem.get(stem)
        if entry is None:
            raise _fail(name, where, "problems", f"no entry for {stem}.npz")
        var_names, row_names = entry.get("var_names"), entry.get("row_names")
        if not isinstance(var_names, list) or len(var_names) != qp.n_vars:
            raise _fail(name, where, f"{stem}.var_names", f"expected a list of {qp.n_vars} names")
        if not isinstance(row_names, list) or len(row_names) != qp.n_rows:
            raise _fail(name, where, f"{stem}.row_names", f"expected a list of {qp.n_rows} names")
        named.append(QP(qp.H, qp.q, qp.A, qp.b, [str(v) for v in var_names], [str(r) for r in row_names]))
        raw = entry.get("provenance")
        prov: dict[str, Any] = raw if isinstance(raw, dict) else {}
        rows.append({"name": str(entry.get("name", stem)), **{c: prov.get(c) for c in PROVENANCE_COLUMNS}})
    prov_df = pd.DataFrame(rows)
    for col in ("t", "h_g", "h_s"):
        prov_df[col] = pd.to_numeric(prov_df[col], errors="coerce").astype(np.float64)
    prov_df["step"] = pd.to_numeric(prov_df["step"], errors="coerce").fillna(-1).astype(np.int64)
    for col in set(PROVENANCE_COLUMNS) - {"t", "h_g", "h_s", "step"}:
        prov_df[col] = prov_df[col].fillna("").astype(str)
    meta = {**meta, "exported_from": index.get("source", {})}
    return ReplaySet(named, list(prov_df["name"]), prov_df, meta)


def load_problem_parquet(path: str | os.PathLike[str], name: str = "--replay") -> ReplaySet:
    """A problem list written by ``qpbenchmark.ProblemList.to_parquet`` (read by ``ParquetTestSet``).

    Columns ``P, q, G, h, A, b, lb, ub, name``: flattened arrays (``P``, ``G``, ``A``
    reshaped to ``(size // n, n)`` with ``n = q.size``, as ``ParquetTestSet`` does) or null.
    """
    try:
        df = pd.read_parquet(path)
    except Exception as exc:  # noqa: BLE001 - pyarrow raises many types for a bad file; each means "not a set"
        raise _fail(name, path, None, f"not a Parquet problem list ({type(exc).__name__}: {exc})") from None
    missing = [c for c in (*FIELDS, "name") if c not in df.columns]
    if missing:
        raise _fail(name, path, missing[0], f"column missing (a qpbenchmark problem list has {[*FIELDS, 'name']})")
    qps, names = [], []
    for k, row in enumerate(df.itertuples(index=False)):
        label = f"{path}[{k}]"
        fields: dict[str, Any] = {}
        for key in FIELDS:
            value = getattr(row, key)
            null = value is None or (isinstance(value, float) and math.isnan(value))
            fields[key] = None if null else np.asarray(value)
        if fields["P"] is None or fields["q"] is None:
            raise _fail(name, label, "P" if fields["P"] is None else "q", "missing")
        n = max(1, int(fields["q"].size))
        for key in ("P", "G", "A"):
            if fields[key] is not None and fields[key].ndim == 1 and fields[key].size % n == 0:
                fields[key] = fields[key].reshape(fields[key].size // n, n)
        qps.append(problem_qp(fields, label, name))
        names.append(str(row.name))
    if not qps:
        raise _fail(name, path, None, "the problem list is empty")
    meta = {"source": "qpbenchmark", "format": "qpbenchmark ProblemList (Parquet)", "path": str(path)}
    return ReplaySet(qps, names, _provenance(names, Path(path).stem), meta)


def _npz_kind(path: Path) -> str:
    """``"problem"`` for a qpsolvers Problem file, else ``"replay"`` (whose loader reports what is wrong)."""
    try:
        with zipfile.ZipFile(path) as zf:
            names = set(zf.namelist())
    except (zipfile.BadZipFile, OSError, EOFError):
        return "replay"
    return "problem" if {"P.npy", "q.npy"} <= names and "format.npy" not in names else "replay"


def load_qp_set(source: str | os.PathLike[str], name: str = "--replay") -> ReplaySet:
    """Any QP set the benchmark reads, by what ``source`` is.

    - a folder: qpbenchmark problems (:func:`load_problem_dir`);
    - ``*.parquet``: a qpbenchmark problem list (:func:`load_problem_parquet`);
    - ``*.npz`` holding ``P.npy`` and ``q.npy``: one qpsolvers Problem;
    - any other ``*.npz``: a replay file (:func:`ptzcbf_bench.bench.replay.load_replay`).
    """
    p = Path(source)
    if p.is_dir():
        return load_problem_dir(p, name)
    if p.suffix.lower() == ".parquet" and p.is_file():
        return load_problem_parquet(p, name)
    if p.is_file() and _npz_kind(p) == "problem":
        qp = problem_qp(read_problem_npz(p, name), p, name)
        meta = {"source": "qpbenchmark", "format": "qpsolvers.Problem.save (.npz)", "path": str(p)}
        return ReplaySet([qp], [p.stem], _provenance([p.stem], p.parent.name), meta)
    return load_replay(p, name)
