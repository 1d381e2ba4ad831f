"""Sweeps: many cases, each stored under a content key; resumable, deterministic, local or on Dask.

A sweep is a list of :class:`SweepCase` (scenario x method x solver x parameters), made by
:func:`plan_sweep` and run by :func:`run_sweep`. Each case has a **content key**: the sha256 of
a canonical JSON of everything that determines its result (scenario name, method, solver,
solver profile and effective settings, every scenario parameter, method parameters, the
failure policy and fallback solvers, and the versions of ptzcbf-bench, numpy, scipy and the
solver packages). The versions also hold a fingerprint of ptzcbf_bench's own source (see
:func:`source_fingerprint`: an editable install keeps its version while its code changes),
the distributions providing third-party plugins, and a TOML scenario file's hash. A rerun
skips the cases whose files exist; ``force=True`` recomputes them. Every worker must have the
same versions as the planner: a result computed elsewhere raises :class:`SweepError`.

Files under ``OUT`` (each written atomically: a temp file renamed into place)::

    cases/<key>.parquet        trajectory, timing columns removed          byte-identical
    cases/<key>.json           the case (what the key hashes) + summary    byte-identical
    cases/<key>.times.parquet  per-step solve_time_s, build_time_s         varies (timings)
    sweep.csv                  one row per finished case, sorted           byte-identical
    timings.csv                per-case solve/build time statistics        varies (timings)
    run.json                   the last run: executor, counts, elapsed     varies
    .sweep.lock                held (flock) while a sweep writes here

"Byte-identical" means: the same cases with the same package versions on the same kind of
machine give the same bytes, whatever the executor, the number of workers, the order in
which cases finish, or whether the sweep was interrupted and resumed. A case is *finished*
when its ``.json`` exists (it is written last, after its Parquet files); ``sweep.csv`` is
rebuilt at the end of every completed run from every finished case file in ``OUT/cases``.

Who writes: workers only compute and return a :class:`CaseResult`; the client process (the
one calling :func:`run_sweep`) writes every file. A remote Dask cluster therefore needs no
shared file system, there is a single writer per folder (enforced by the lock), and killing
a worker can never leave a partial file.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import importlib.metadata
import io
import itertools
import json
import math
import os
import re
import socket
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ptzcbf_bench.engine.io import atomic_write, ensure_dir, write_table
from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.engine.simulate import n_steps
from ptzcbf_bench.model.errors import ControllerFailure, InvalidArgument, PtzcbfError, SolverFailure
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import ParamValue, Scenario

__all__ = [
    "DETERMINISTIC_FILES",
    "EXECUTORS",
    "SOURCE_ID_ENV",
    "CaseResult",
    "SweepCase",
    "SweepError",
    "SweepResult",
    "build_index",
    "compute_case",
    "plan_sweep",
    "run_sweep",
    "source_fingerprint",
]

FORMAT = 1
"""Version of the case-file layout (part of every ``.json``)."""
EXECUTORS = ("serial", "processes", "dask")
DETERMINISTIC_FILES = ("cases/<key>.parquet", "cases/<key>.json", "sweep.csv")
TIMING_COLUMNS = ("solve_time_s", "build_time_s")
_TIMING_SUMMARY = ("solve_time_median_s",)
_KEY_RE = re.compile(r"^[0-9a-f]{64}$")
_LOCK = ".sweep.lock"
SOURCE_ID_ENV = "PTZCBF_BENCH_SOURCE_ID"

Progress = Callable[[str, "SweepCase"], None]
"""``progress(event, case)`` with event ``"skipped"``, ``"done"`` or ``"failed"``."""


class SweepError(PtzcbfError):
    """A sweep cannot go on: the folder is in use, a worker differs, a case broke on a worker."""


# -- cases and keys ------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepCase:
    """One case of a sweep: everything a worker needs to compute it, and nothing else.

    Attributes
    ----------
    scenario, method, solver : str
        Registry names (for a TOML scenario, the name its file gives).
    params : dict
        Every parameter of the scenario (one full set: the case is a single run).
    solver_profile : str
    solver_settings : dict
        The *effective* settings (profile merged with the user's), JSON-serialisable.
    on_failure : str
        The controller's failure policy.
    fallback_solvers : tuple of str
        Solvers tried in turn by ``on_failure="fallback"``.
    method_params : dict
        Method parameters given on top of the scenario's.
    versions : dict
        Versions where the sweep was planned: ``ptzcbf-bench`` and its
        ``ptzcbf-bench-source`` fingerprint, ``numpy``, ``scipy``, each solver's
        distribution, ``plugin:<dist>`` for third-party plugins, ``scenario-file``.
    label : str
        Human-readable name (``"v_f0=14"``); not part of the key.
    scenario_file : str
        Absolute path of a TOML scenario file ('' for a registered scenario); not part
        of the key (its content hash is, in ``versions``), so moving the file keeps keys.
    """

    scenario: str
    method: str
    solver: str
    params: dict[str, ParamValue]
    solver_profile: str = "default"
    solver_settings: dict[str, Any] = field(default_factory=dict)
    on_failure: str = "hold"
    fallback_solvers: tuple[str, ...] = ()
    method_params: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    label: str = ""
    scenario_file: str = ""

    def identity(self) -> dict[str, Any]:
        """What the content key hashes."""
        return {
            "scenario": self.scenario,
            "method": self.method,
            "solver": self.solver,
            "solver_profile": self.solver_profile,
            "solver_settings": self.solver_settings,
            "params": self.params,
            "method_params": self.method_params,
            "on_failure": self.on_failure,
            "fallback_solvers": list(self.fallback_solvers),
            "versions": self.versions,
        }

    @property
    def key(self) -> str:
        """sha256 (hex, 64 characters) of the canonical JSON of :meth:`identity`."""
        return hashlib.sha256(canonical_json(self.identity()).encode("utf-8")).hexdigest()


def canonical_json(obj: Any) -> str:
    """Sorted keys, no whitespace, shortest round-trip floats; NaN/inf are refused."""
    try:
        return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False, ensure_ascii=True)
    except (TypeError, ValueError) as exc:
        raise InvalidArgument("case", obj, f"not representable as canonical JSON ({exc})") from None


def _dist_version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def _source_files() -> list[tuple[str, Path]]:
    import ptzcbf_bench
    import ptzcbf_bench.methods
    import ptzcbf_bench.properties

    out = []
    for pkg, mod in (
        ("ptzcbf_bench", ptzcbf_bench),
        ("methods", ptzcbf_bench.methods),
        ("properties", ptzcbf_bench.properties),
    ):
        for base in map(Path, mod.__path__):
            for path in sorted(base.rglob("*.py")):
                rel = path.relative_to(base)
                if pkg == "ptzcbf_bench" and rel.parts[0] in ("methods", "properties"):
                    continue  # a wheel nests them here; they are hashed under their own names
                out.append((f"{pkg}/{rel.as_posix()}", path))
    return out


def _hash_sources() -> str:
    h = hashlib.sha256()
    for name, path in _source_files():
        h.update(name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


_IMPORTED_SOURCE: str | None = None


def source_fingerprint() -> str:
    """sha256 (first 16 hex) of every ``.py`` file of ptzcbf_bench (methods and properties too).

    Part of every key: an editable install keeps its version number while its code
    changes, and a stored result must never outlive the code that made it. It is taken
    once per process, when this module is imported (next to when the rest of the package
    was), so it describes the code the process runs: editing files while a sweep runs
    changes neither its keys nor its results, and a worker started after an edit (which
    runs the new code) is refused. ``PTZCBF_BENCH_SOURCE_ID``, when set, replaces it (to
    pin keys across edits that do not change results; set it on every worker too).
    """
    global _IMPORTED_SOURCE
    pinned = os.environ.get(SOURCE_ID_ENV, "").strip()
    if pinned:
        return f"pinned:{pinned}"
    if _IMPORTED_SOURCE is None:
        _IMPORTED_SOURCE = _hash_sources()
    return _IMPORTED_SOURCE


def _versions(reg: Registry, scenario: str, file: str, method: str, solvers: Sequence[str]) -> dict[str, str]:
    """Versions that the key holds: ours (and our source), numpy, scipy, each solver package,
    and the distributions that provide the scenario, the method and the solvers."""
    out = {"ptzcbf-bench": _dist_version("ptzcbf-bench"), "ptzcbf-bench-source": source_fingerprint()}
    for dist in ("numpy", "scipy"):
        out[dist] = _dist_version(dist)
    for name in solvers:
        dist = reg.solver(name).distribution
        out[dist] = _dist_version(dist)
    for kind, name in (("scenarios", scenario), ("methods", method), *(("solvers", s) for s in solvers)):
        src = next((e.source for e in reg.entries(kind) if e.name == name), None)
        if src is not None and src not in ("api", "ptzcbf-bench"):
            out[f"plugin:{src}"] = _dist_version(src)
    if file:
        out["scenario-file"] = hashlib.sha256(Path(file).read_bytes()).hexdigest()[:16]
    return out


def _as_list(name: str, value: str | Sequence[str]) -> list[str]:
    items = [value] if isinstance(value, str) else list(value)
    items = [s.strip() for s in items]
    if not items or any(not s for s in items):
        raise InvalidArgument(name, value, "expected one or more non-empty names")
    return list(dict.fromkeys(items))


def _scenario(reg: Registry, name: str) -> tuple[Scenario, str]:
    """A registered scenario, or a TOML scenario file (through ``ptzcbf_bench.model.scenario_toml``).

    Returns the scenario and, for a file, its absolute path ('' for a registered one).
    """
    path = Path(name)
    is_file = name.endswith(".toml") or (path.suffix == ".toml" and path.is_file())
    if not is_file:
        return reg.scenario(name), ""
    try:
        loader = importlib.import_module("ptzcbf_bench.model.scenario_toml")
    except ModuleNotFoundError:
        raise InvalidArgument("--scenario", name, "TOML scenario files need ptzcbf_bench.model.scenario_toml") from None
    scenario: Scenario = loader.load_scenario(path, reg)
    return scenario, str(path.resolve())


def _norm_param(key: str, value: Any) -> ParamValue:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise InvalidArgument(key, value, "expected a number or None")
    return float(value)


def plan_sweep(
    scenarios: str | Sequence[str],
    methods: str | Sequence[str],
    solvers: str | Sequence[str],
    *,
    overrides: Mapping[str, Any] | None = None,
    grid: Mapping[str, Sequence[Any]] | None = None,
    profiles: str | Sequence[str] = "default",
    solver_settings: Mapping[str, Any] | None = None,
    on_failure: str = "hold",
    fallback_solvers: Sequence[str] = (),
    method_params: Mapping[str, Any] | None = None,
    reg: Registry | None = None,
) -> list[SweepCase]:
    """Every case of scenarios x grid x methods x solvers x profiles, validated up front.

    Parameters
    ----------
    scenarios, methods, solvers : str or sequence of str
        Registry names.
    overrides : mapping, optional
        Scenario parameters set for every case (``--set KEY=VALUE``).
    grid : mapping of str to sequence, optional
        Scenario parameters swept as a Cartesian product (``--set KEY=V1,V2``). Setting
        the scenario's own swept parameter here or in ``overrides`` replaces its sweep.
    profiles : str or sequence of str, default "default"
    solver_settings : mapping, optional
        Solver settings (by the solver's names) for every solver.
    on_failure : str, default "hold"
    fallback_solvers : sequence of str, optional
        Solvers for ``on_failure="fallback"``.
    method_params : mapping, optional
        Method parameters on top of the scenario's.

    Returns
    -------
    list of SweepCase
        In plan order, duplicates (same key) removed. Every case has been built once
        (method, solver, controller), so a bad name, parameter or setting raises here,
        before anything is written.
    """
    reg = reg or registry()
    sc_names = _as_list("scenario", scenarios)
    m_names = _as_list("method", methods)
    s_names = _as_list("solver", solvers)
    p_names = _as_list("profile", profiles)
    for name in m_names:
        reg.method(name)
    fallbacks = tuple(_as_list("fallback_solvers", fallback_solvers)) if fallback_solvers else ()
    for name in (*s_names, *fallbacks):
        reg.solver(name)
    scs = [_scenario(reg, name) for name in sc_names]
    fixed = {k: _norm_param(k, v) for k, v in (overrides or {}).items()}
    axes: list[tuple[str, list[ParamValue]]] = []
    for k, values in (grid or {}).items():
        vals = [_norm_param(k, v) for v in (values if isinstance(values, list | tuple) else [values])]
        if not vals:
            raise InvalidArgument(k, values, "a grid axis needs at least one value")
        axes.append((k, list(dict.fromkeys(vals))))
    settings = dict(solver_settings or {})
    mparams = dict(method_params or {})
    canonical_json({"solver_settings": settings, "method_params": mparams})
    shown = sorted({*fixed, *(k for k, _ in axes)})
    out: dict[str, SweepCase] = {}
    for sc, sc_file in scs:
        for combo in itertools.product(*(vals for _, vals in axes)):
            ov = {**fixed, **{k: v for (k, _), v in zip(axes, combo, strict=True)}}
            for case in sc.cases(ov):
                n_steps(case.dt, case.horizon)  # horizon a whole multiple of dt: checked here, not on a worker
                params = {k: _norm_param(k, v) for k, v in case.params.items()}
                extra = [f"{k}={_fmt(params[k])}" for k in shown if k != sc.sweep and k in params]
                label = ",".join([case.label, *extra]) if extra else case.label
                for method, solver, profile in itertools.product(m_names, s_names, p_names):
                    ctrl = make_controller(
                        case,
                        method,
                        solver,
                        method_params=mparams,
                        solver_settings=settings,
                        solver_profile=profile,
                        on_failure=on_failure,
                        fallback_solvers=fallbacks,
                        reg=reg,
                    )
                    sc_case = SweepCase(
                        scenario=sc.name,
                        method=method,
                        solver=solver,
                        params=params,
                        solver_profile=profile,
                        solver_settings=dict(ctrl.solver.settings),
                        on_failure=on_failure,
                        fallback_solvers=fallbacks,
                        method_params=mparams,
                        versions=_versions(reg, sc.name, sc_file, method, (solver, *fallbacks)),
                        label=label,
                        scenario_file=sc_file,
                    )
                    out.setdefault(sc_case.key, sc_case)
    return list(out.values())


def _fmt(v: ParamValue) -> str:
    return "none" if v is None else f"{v:g}"


# -- computing one case (runs on a worker) -------------------------------------------------------


@dataclass
class CaseResult:
    """What a worker sends back to the client (which writes the files)."""

    key: str
    frame: pd.DataFrame | None
    times: pd.DataFrame | None
    summary: dict[str, Any]
    error: str | None
    fatal: str | None
    versions: dict[str, str]
    host: str
    pid: int


def compute_case(case: SweepCase) -> CaseResult:
    """Run one case where this function is called (a worker, or the client when serial).

    A :class:`SolverFailure` or :class:`ControllerFailure` (``on_failure="raise"``) is a
    result: the case is finished with ``error`` set. Any other :class:`PtzcbfError` comes
    back as ``fatal`` (the client raises :class:`SweepError`); other exceptions propagate.
    """
    reg = registry()
    base = CaseResult(case.key, None, None, {}, None, None, {}, socket.gethostname(), os.getpid())
    try:
        sc_name = case.scenario_file or case.scenario
        base.versions = _versions(
            reg, case.scenario, case.scenario_file, case.method, (case.solver, *case.fallback_solvers)
        )
        cases = _scenario(reg, sc_name)[0].cases(case.params)
        if len(cases) != 1:
            raise InvalidArgument("params", case.params, f"expected one case, the scenario gives {len(cases)}")
        (c,) = cases
        traj = run_case(
            c,
            case.method,
            case.solver,
            method_params=case.method_params,
            solver_settings=case.solver_settings,
            solver_profile=case.solver_profile,
            on_failure=case.on_failure,
            fallback_solvers=case.fallback_solvers,
            reg=reg,
        )
    except (SolverFailure, ControllerFailure) as exc:
        base.error = f"{type(exc).__name__}: {exc}"
    except PtzcbfError as exc:  # typed errors with custom __init__ do not survive pickling
        base.fatal = f"{type(exc).__name__}: {exc}"
    else:
        from ptzcbf_bench.reproduce import case_summary  # imports matplotlib: only where cases run

        full = traj.to_frame()
        timing = [c for c in TIMING_COLUMNS if c in full.columns]
        base.times = full[["t", *timing]].copy()
        base.frame = full.drop(columns=timing)
        base.summary = {
            k: v
            for k, v in case_summary(traj, c).items()
            if k not in _TIMING_SUMMARY and k not in ("scenario", "case", "method", "solver")
        }
    return base


# -- files ---------------------------------------------------------------------------------------


def _clean(value: Any) -> Any:
    """JSON-safe: numpy scalars to Python, NaN to None, +-inf to the strings "inf"/"-inf"."""
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def _dump(doc: Mapping[str, Any]) -> str:
    return json.dumps(_clean(dict(doc)), sort_keys=True, indent=1, allow_nan=False) + "\n"


def _write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda p: p.write_text(text, encoding="utf-8"))


def _write_case(cases_dir: Path, case: SweepCase, res: CaseResult) -> None:
    key = case.key
    if res.times is not None:
        write_table(res.times, cases_dir / f"{key}.times.parquet")
    if res.frame is not None:
        write_table(res.frame, cases_dir / f"{key}.parquet")
    doc = {
        "format": FORMAT,
        "key": key,
        "label": case.label,
        "case": case.identity(),
        "error": res.error,
        "rows": 0 if res.frame is None else len(res.frame),
        "summary": res.summary,
    }
    _write_text(cases_dir / f"{key}.json", _dump(doc))  # last: its presence marks the case finished


def _read_doc(path: Path) -> dict[str, Any] | None:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and doc.get("format") == FORMAT else None


def _finished(cases_dir: Path, key: str) -> bool:
    doc = _read_doc(cases_dir / f"{key}.json")
    if doc is None or doc.get("key") != key:
        return False
    return bool(doc.get("error")) or (cases_dir / f"{key}.parquet").is_file()


def _docs(cases_dir: Path) -> list[dict[str, Any]]:
    docs = []
    for path in sorted(cases_dir.glob("*.json")):
        if not _KEY_RE.match(path.stem):
            continue
        doc = _read_doc(path)
        if doc is not None and doc.get("key") == path.stem:
            docs.append(doc)
    return docs


_ID_COLS = ("key", "scenario", "label", "method", "solver", "solver_profile", "on_failure", "error")


def _sort_key(doc: dict[str, Any], names: list[str]) -> tuple[Any, ...]:
    c = doc["case"]
    params = c["params"]
    vals = tuple((0, 0.0) if params.get(n) is None else (1, float(params[n])) for n in names)
    return (c["scenario"], c["method"], c["solver"], c["solver_profile"], c["on_failure"], vals, doc["key"])


def _cell(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def _csv(header: list[str], rows: list[list[Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([_cell(v) for v in row])
    return buf.getvalue()


def build_index(out: str | os.PathLike[str]) -> pd.DataFrame:
    """Rebuild ``OUT/sweep.csv`` from every finished case file; return it as a DataFrame.

    Columns: ``key, scenario, label, method, solver, solver_profile, on_failure, error``,
    then the scenario parameters that differ between cases (sorted by name), then the
    summary metrics (in the order :func:`ptzcbf_bench.reproduce.case_summary` gives them).
    Rows are sorted by scenario, method, solver, profile, policy, parameter values, key.
    Floats are written as Python's shortest round-trip ``repr``, NaN as an empty cell.
    """
    root = Path(out)
    docs = _docs(root / "cases")
    all_params = sorted({n for d in docs for n in d["case"]["params"]})
    varying = [n for n in all_params if len({canonical_json(d["case"]["params"].get(n)) for d in docs}) > 1]
    docs.sort(key=lambda d: _sort_key(d, varying))
    metrics = list(dict.fromkeys(k for d in docs for k in d["summary"]))
    header = [*_ID_COLS, *varying, *metrics]
    rows = []
    for d in docs:
        c = d["case"]
        ident = [d["key"], c["scenario"], d["label"], c["method"], c["solver"], c["solver_profile"], c["on_failure"]]
        rows.append(
            [
                *ident,
                d.get("error"),
                *(c["params"].get(n) for n in varying),
                *(d["summary"].get(k) for k in metrics),
            ]
        )
    text = _csv(header, rows)
    _write_text(root / "sweep.csv", text)
    return pd.read_csv(io.StringIO(text)) if rows else pd.DataFrame(columns=header)


def _build_timings(root: Path, docs: list[dict[str, Any]]) -> None:
    header = ["key", "scenario", "label", "method", "solver", "solver_profile", "steps"]
    stats = ("median", "mean", "p95", "max", "total")
    header += [f"{col}_{s}" for col in TIMING_COLUMNS for s in stats]
    rows = []
    for d in sorted(docs, key=lambda d: d["key"]):
        path = root / "cases" / f"{d['key']}.times.parquet"
        if not path.is_file():
            continue
        times = pd.read_parquet(path)
        c = d["case"]
        row: list[Any] = [d["key"], c["scenario"], d["label"], c["method"], c["solver"], c["solver_profile"]]
        row.append(len(times))
        for col in TIMING_COLUMNS:
            v = times[col].to_numpy(dtype=float) if col in times else np.full(1, np.nan)
            row += [float(np.median(v)), float(np.mean(v)), float(np.quantile(v, 0.95)), float(v.max()), float(v.sum())]
        rows.append(row)
    _write_text(root / "timings.csv", _csv(header, rows))


# -- running -------------------------------------------------------------------------------------


@dataclass
class SweepResult:
    """What :func:`run_sweep` did."""

    out: Path
    total: int
    computed: int
    skipped: int
    failed: int
    elapsed_s: float
    index: pd.DataFrame


@contextlib.contextmanager
def _folder_lock(root: Path) -> Iterator[None]:
    """One sweep writes into a folder at a time (released by the OS if the process dies)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock
        yield
        return
    fh = open(root / _LOCK, "a+")  # noqa: SIM115 - held for the whole block
    try:
        try:
            fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise SweepError(f"another sweep is writing into {str(root)!r}; wait for it or use another --out") from None
        yield
    finally:
        fh.close()


def _remove_stale_temps(*folders: Path) -> None:
    """Temp files left by a killed writer (only safe while holding the folder lock)."""
    for folder in folders:
        for tmp in folder.glob(".*.tmp"):
            tmp.unlink(missing_ok=True)


def _check_executor(
    executor: str, workers: int | None, scheduler: str | None, dask_local: int | None
) -> tuple[str, int]:
    if scheduler is not None and dask_local is not None:
        raise InvalidArgument("--scheduler", scheduler, "give either --scheduler or --dask-local, not both")
    if executor == "auto":
        dask = scheduler is not None or dask_local is not None
        executor = "dask" if dask else ("processes" if workers is not None else "serial")
    if executor not in EXECUTORS:
        raise InvalidArgument("--executor", executor, f"expected one of {EXECUTORS}")
    if (scheduler is not None or dask_local is not None) and executor != "dask":
        what = "--scheduler" if scheduler is not None else "--dask-local"
        raise InvalidArgument("--executor", executor, f"{what} needs the dask executor")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise InvalidArgument("--workers", workers, "expected a whole number >= 1")
    if executor == "serial" and workers not in (None, 1):
        raise InvalidArgument("--workers", workers, "the serial executor runs one case at a time; use processes")
    if executor == "dask":
        if scheduler is None and dask_local is None:
            raise InvalidArgument("--executor", executor, "the dask executor needs --scheduler or --dask-local")
        if dask_local is not None and (isinstance(dask_local, bool) or not isinstance(dask_local, int)):
            raise InvalidArgument("--dask-local", dask_local, "expected a whole number >= 1")
        if dask_local is not None and dask_local < 1:
            raise InvalidArgument("--dask-local", dask_local, "expected a whole number >= 1")
        if scheduler is not None and not re.match(r"^(tcp|tls|ws|wss|ucx)://[^/\s]+$", scheduler):
            raise InvalidArgument("--scheduler", scheduler, "expected a scheduler address like tcp://HOST:8786")
        if workers is not None:
            raise InvalidArgument("--workers", workers, "with dask, the cluster sets the workers (--dask-local N)")
    if executor == "processes":
        return executor, workers or os.cpu_count() or 1
    return executor, dask_local or 1


def run_sweep(
    cases: Sequence[SweepCase],
    out: str | os.PathLike[str],
    *,
    executor: str = "auto",
    workers: int | None = None,
    scheduler: str | None = None,
    dask_local: int | None = None,
    connect_timeout: float = 10.0,
    force: bool = False,
    progress: Progress | None = None,
    command: str = "",
) -> SweepResult:
    """Compute every unfinished case of ``cases`` and write its files under ``out``.

    Parameters
    ----------
    cases : sequence of SweepCase
        From :func:`plan_sweep`.
    out : path
        Results folder (created if needed).
    executor : {"auto", "serial", "processes", "dask"}, default "auto"
        ``auto``: dask if ``scheduler`` or ``dask_local`` is given, processes if
        ``workers`` is, else serial.
    workers : int, optional
        Processes of the ``processes`` executor (default: the CPU count).
    scheduler : str, optional
        Address of a running ``distributed`` scheduler (``tcp://HOST:8786``).
    dask_local : int, optional
        Start a ``distributed.LocalCluster`` with this many single-threaded worker processes.
    connect_timeout : float, default 10
        Seconds to wait for ``scheduler``.
    force : bool, default False
        Recompute finished cases too.
    progress : callable, optional
        ``progress(event, case)`` per case: ``"skipped"``, ``"done"`` or ``"failed"``.

    Raises
    ------
    KeyboardInterrupt
        After cancelling the pending cases: finished cases are kept (their files are
        complete), nothing partial is left, ``sweep.csv`` is not rewritten.
    SweepError
        The folder is locked by another sweep, a worker's package versions differ from
        the planner's, or a case raised a typed error on a worker.
    """
    started = time.perf_counter()
    executor, n = _check_executor(executor, workers, scheduler, dask_local)
    if connect_timeout <= 0 or not math.isfinite(connect_timeout):
        raise InvalidArgument("--connect-timeout", connect_timeout, "expected a finite number of seconds > 0")
    unique = list({c.key: c for c in cases}.values())
    root_path = Path(out)
    created = _missing_parents(root_path)
    root = ensure_dir(root_path)
    try:
        cases_dir = ensure_dir(root / "cases")
    except BaseException:
        _remove_created(created)
        raise
    wrote_any = False
    try:
        with _folder_lock(root):
            _remove_stale_temps(root, cases_dir)
            todo = []
            for c in unique:
                if not force and _finished(cases_dir, c.key):
                    if progress is not None:
                        progress("skipped", c)
                else:
                    todo.append(c)
            counts = {"done": 0, "failed": 0}

            def sink(case: SweepCase, res: CaseResult) -> None:
                nonlocal wrote_any
                if res.fatal is not None:
                    raise SweepError(f"case {case.label!r} ({case.scenario}, {case.method}/{case.solver}): {res.fatal}")
                if res.versions != case.versions:
                    raise SweepError(
                        f"worker {res.host} (pid {res.pid}) has versions {res.versions}, the sweep was planned "
                        f"with {case.versions}; install the same versions everywhere"
                    )
                _write_case(cases_dir, case, res)
                wrote_any = True
                event = "failed" if res.error else "done"
                counts[event] += 1
                if progress is not None:
                    progress(event, case)

            used = _EXECUTE[executor](todo, sink, n, scheduler, connect_timeout) if todo else 0
            docs = _docs(cases_dir)
            index = build_index(root)
            _build_timings(root, docs)
            run_info = {
                "format": FORMAT,
                "command": command,
                "executor": executor,
                "workers": used,
                "scheduler": scheduler,
                "total": len(unique),
                "computed": counts["done"] + counts["failed"],
                "failed": counts["failed"],
                "skipped": len(unique) - len(todo),
                "elapsed_s": round(time.perf_counter() - started, 3),
            }
            _write_text(root / "run.json", _dump(run_info))
    except BaseException:
        if not wrote_any:
            _remove_created(created, root / _LOCK)
        raise
    return SweepResult(
        root,
        len(unique),
        counts["done"] + counts["failed"],
        len(unique) - len(todo),
        counts["failed"],
        time.perf_counter() - started,
        index,
    )


def _missing_parents(path: Path) -> list[Path]:
    """``path`` and its ancestors that do not exist yet (deepest first)."""
    out = []
    p = path.absolute()
    while not p.exists() and p != p.parent:
        out.append(p)
        p = p.parent
    return out


def _remove_created(created: list[Path], *files: Path) -> None:
    """Undo the folders this run created (if they are still empty but for ``files``)."""
    if not created:
        return
    for f in files:
        with contextlib.suppress(OSError):
            f.unlink(missing_ok=True)
    for p in [created[0] / "cases", *created]:
        with contextlib.suppress(OSError):
            p.rmdir()


Sink = Callable[[SweepCase, CaseResult], None]


def _run_serial(todo: list[SweepCase], sink: Sink, n: int, scheduler: str | None, timeout: float) -> int:
    for case in todo:
        sink(case, compute_case(case))
    return 1


def _alive(pid: int) -> bool:
    """Is process ``pid`` running? A zombie (killed, not yet reaped by its parent) is not."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # pragma: no cover - the pid was reused by another user's process
        return False
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:  # not Linux: trust kill(pid, 0)
        return True
    return stat.rpartition(")")[2].split()[0] not in ("Z", "X")


def _worker_init(client_pid: int) -> None:
    """Worker initializer: Ctrl-C is the client's to handle; exit when the client is gone.

    A pool worker holds both ends of its own task pipe, so it would wait for work forever
    after the client was killed (``kill -9``): a daemon thread checks for the client.
    """
    import signal
    import threading

    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while _alive(client_pid):
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, name="ptzcbf-sweep-client-watch", daemon=True).start()


def _run_processes(todo: list[SweepCase], sink: Sink, n: int, scheduler: str | None, timeout: float) -> int:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    methods = multiprocessing.get_all_start_methods()
    if "forkserver" in methods:
        ctx: Any = multiprocessing.get_context("forkserver")
        # Workers fork from a server that has imported everything once (about 1.5 s each otherwise).
        ctx.set_forkserver_preload(["ptzcbf_bench.sweep.core", "ptzcbf_bench.reproduce", "ptzcbf_bench.model.registry"])
    else:  # pragma: no cover - not POSIX
        ctx = multiprocessing.get_context("spawn")
    n = min(n, len(todo))
    pool = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),))
    futures: dict[Any, SweepCase] = {}
    try:
        futures = {pool.submit(compute_case, c): c for c in todo}
        for fut in as_completed(futures):
            sink(futures[fut], fut.result())
    except BaseException:
        for fut in futures:
            fut.cancel()
        for proc in list(getattr(pool, "_processes", {}).values()):  # no public terminate before 3.14
            proc.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    return n


def _run_dask(todo: list[SweepCase], sink: Sink, n: int, scheduler: str | None, timeout: float) -> int:
    import logging

    try:
        import distributed
    except ImportError:
        raise SweepError("the dask executor needs the 'distributed' package; pip install distributed") from None
    cluster = None
    client = None
    try:
        if scheduler is not None:
            try:
                client = distributed.Client(scheduler, timeout=timeout, set_as_default=False)
            except (OSError, TimeoutError) as exc:
                raise InvalidArgument(
                    "--scheduler", scheduler, f"cannot connect within {timeout:g} s ({type(exc).__name__})"
                ) from None
        else:
            cluster = distributed.LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=":0",  # a free port, never a clash (nor its warning) with 8787
                silence_logs=logging.ERROR,
            )
            client = distributed.Client(cluster, set_as_default=False)
        n = len(client.scheduler_info().get("workers", {})) if scheduler is not None else n
        futures = client.map(compute_case, todo, pure=False)
        by_key = {fut.key: case for fut, case in zip(futures, todo, strict=True)}
        try:
            for fut in distributed.as_completed(futures, loop=client.loop):
                sink(by_key[fut.key], fut.result())
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()
    return n


_EXECUTE: dict[str, Callable[[list[SweepCase], Sink, int, str | None, float], int]] = {
    "serial": _run_serial,
    "processes": _run_processes,
    "dask": _run_dask,
}


source_fingerprint()  # at import: the code this process runs (see its docstring)
