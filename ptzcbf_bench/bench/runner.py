"""The replay runner: every configuration on the identical QP sequence, one row per solve."""

from __future__ import annotations

import contextlib
import gc
import json
import os
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from ptzcbf_bench.bench.backends import make_backend
from ptzcbf_bench.bench.configs import _IDENTITY, REFERENCES, SOLVES_COLUMNS, THREAD_ENV, X_TOL, BenchConfig, Progress
from ptzcbf_bench.bench.reference import Reference, _judge, _x_scale, reference_solutions
from ptzcbf_bench.bench.replay import ReplaySet
from ptzcbf_bench.bench.scaling import ScaledBackend
from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP, Tolerance
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.solution import Solution
from ptzcbf_bench.model.solver import SolverBackend

__all__ = ["BenchResult", "pinned_threads", "run_replay"]


@dataclass
class BenchResult:
    """What :func:`run_replay` measured.

    Attributes
    ----------
    solves : DataFrame
        One row per solve, :data:`SOLVES_COLUMNS`.
    problems : DataFrame
        One row per QP (features and the reference).
    reference : Reference
    configs : dict
        Per configuration label (``"<tier>|<label>"``) its effective settings.
    """

    solves: pd.DataFrame
    problems: pd.DataFrame
    reference: Reference
    configs: dict[str, Any] = field(default_factory=dict)


def _decade(v: float) -> int:
    """``floor(log10(v))``; -99 for 0 and NaN."""
    return int(np.floor(np.log10(v))) if np.isfinite(v) and v > 0 else -99


def _problem_table(qps: Sequence[QP], names: Sequence[str], prov: pd.DataFrame | None, ref: Reference) -> pd.DataFrame:
    rows = []
    for i, qp in enumerate(qps):
        act = qp.active
        b_max = float(np.abs(qp.b[act]).max(initial=0.0))
        rows_only = act & (np.count_nonzero(qp.A, axis=1) > 1)  # not a simple bound
        b_rows = float(np.abs(qp.b[rows_only]).max(initial=0.0))
        y = ref.y[i]
        z = ref.z[i]
        if y is not None and np.all(np.isfinite(z)):
            slack = qp.b - qp.A @ z
            on = act & ((y > 0) | (np.abs(slack) <= 1e-9 * (1.0 + np.abs(np.where(act, qp.b, 0.0)))))
            active = ",".join(n for n, a in zip(qp.row_names, on) if a) or "-"
            y_max = float(np.abs(y).max(initial=0.0))
        else:
            active, y_max = "?", float("nan")
        rows.append(
            {
                "qp": i,
                "name": names[i],
                "n_vars": qp.n_vars,
                "n_rows": qp.n_rows,
                "n_active": int(act.sum()),
                "b_absmax": b_max,
                "b_decade": _decade(b_rows),
                "A_absmax": float(np.abs(qp.A).max(initial=0.0)),
                "ref_status": ref.status[i],
                "ref_diff": float(ref.diff[i]),
                "ref_y_absmax": y_max,
                "y_decade": _decade(y_max),
                "ref_active": active,
            }
        )
    df = pd.DataFrame(rows)
    if prov is not None and len(prov) == len(df):
        p = prov.reset_index(drop=True)
        for col in ("scenario", "case", "step", "t", "h_g", "h_s"):
            if col in p:
                df[col] = p[col].to_numpy()
        if "solver" in p:
            df["driver"] = p["solver"].to_numpy()
        if "params" in p and "t" in p:
            T = []
            for text in p["params"]:
                try:
                    T.append(float(json.loads(text).get("T", np.nan)))
                except (TypeError, ValueError, AttributeError):
                    T.append(np.nan)
            df["t_minus_T"] = p["t"].to_numpy(dtype=np.float64) - np.asarray(T, dtype=np.float64)
    return df


@contextlib.contextmanager
def pinned_threads() -> Iterator[dict[str, Any]]:
    """Pin BLAS/OpenMP threads to 1: the env variables (for libraries loaded later) and
    threadpoolctl (for those already loaded, e.g. numpy's OpenBLAS). Yields what was done."""
    for var in THREAD_ENV:
        os.environ[var] = "1"
    info: dict[str, Any] = {"thread_env": {v: os.environ[v] for v in THREAD_ENV}}
    try:
        from threadpoolctl import threadpool_info, threadpool_limits
    except ImportError:
        info["threadpools"] = "threadpoolctl not installed"
        yield info
        return
    with threadpool_limits(limits=1):
        info["threadpools"] = [
            {k: p.get(k) for k in ("user_api", "internal_api", "num_threads", "version")} for p in threadpool_info()
        ]
        yield info


def _pass(
    backend_factory: Callable[[], SolverBackend], qps: Sequence[QP], cold: bool, progress: Progress | None
) -> tuple[list[Solution], list[bool]]:
    """One timed pass (gc off); returns the solutions and whether each solve set up."""
    backend = backend_factory()
    sols: list[Solution] = []
    setups: list[bool] = []
    chunk = 256
    gc.collect()
    gc.disable()
    try:
        for i, qp in enumerate(qps):
            if cold:
                backend.reset()
            n0 = backend.n_setups
            sols.append(backend.solve(qp))
            setups.append(backend.n_setups != n0)
            if progress is not None and (i + 1) % chunk == 0:
                progress(chunk)
    finally:
        gc.enable()
    if progress is not None:
        progress(len(qps) % chunk)
    return sols, setups


def run_replay(
    replay: ReplaySet | Sequence[QP],
    configs: Sequence[BenchConfig],
    *,
    reg: Registry | None = None,
    repeat: int = 1,
    warmup: int = 10,
    x_tol: float = X_TOL,
    tolerance: Tolerance | None = None,
    references: Sequence[str] = REFERENCES,
    progress: Progress | None = None,
    backend: Callable[[BenchConfig, Registry, Tolerance | None], SolverBackend] = make_backend,
) -> BenchResult:
    """Solve the QP sequence with every configuration; see the module docstring.

    Parameters
    ----------
    replay : ReplaySet or sequence of QP
    configs : sequence of BenchConfig
        From :func:`plan_configs`.
    repeat : int, default 1
        Timed passes per configuration (a fresh backend each).
    warmup : int, default 10
        QPs solved first by a throw-away backend, discarded.
    x_tol : float
        Tolerance on ``x_err_rel``.
    progress : callable, optional
        Called with the number of solves just done.
    """
    reg = reg or registry()
    if repeat < 1:
        raise InvalidArgument("--repeat", repeat, "must be >= 1")
    if warmup < 0:
        raise InvalidArgument("--warmup", warmup, "must be >= 0")
    if isinstance(replay, ReplaySet):
        qps, names, prov = list(replay.qps), list(replay.names), replay.provenance
    else:
        qps, names, prov = list(replay), [f"qp{i}" for i in range(len(replay))], None
    if not qps:
        raise InvalidArgument("--replay", len(qps), "the replay set holds no QPs")
    ref = reference_solutions(qps, references=references, reg=reg)
    problems = _problem_table(qps, names, prov, ref)
    x_scales = [_x_scale(qp) for qp in qps]
    rows: list[dict[str, Any]] = []
    effective: dict[str, Any] = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # qpsolvers and the solvers warn on every conversion/failure
        for cfg in configs:

            def factory(cfg: BenchConfig = cfg) -> SolverBackend:
                return backend(cfg, reg, tolerance)

            probe = factory()
            effective[f"{cfg.tier}|{cfg.label}"] = _effective(cfg, probe)
            cold = cfg.tier in ("cold", "qpsolvers")
            for qp in qps[:warmup]:
                if cold:
                    probe.reset()
                probe.solve(qp)
            del probe
            for rep in range(repeat):
                sols, setups = _pass(factory, qps, cold, progress)
                for i, (sol, setup) in enumerate(zip(sols, setups)):
                    rows.append(_solve_row(cfg, rep, i, names[i], sol, setup, ref, x_scales[i], x_tol))
    solves = pd.DataFrame(rows, columns=SOLVES_COLUMNS)
    return BenchResult(solves, problems, ref, effective)


def _effective(cfg: BenchConfig, probe: SolverBackend) -> dict[str, Any]:
    """A configuration's effective settings, for ``meta.json``."""
    inner = probe.inner if isinstance(probe, ScaledBackend) else probe
    return {
        **asdict(cfg),
        "backend": type(inner).__name__,
        "version": probe.version,
        "solver_settings": _jsonable(inner.settings),
        **({"solve_options": _jsonable(inner.solve_options)} if hasattr(inner, "solve_options") else {}),
    }


def _solve_row(
    cfg: BenchConfig,
    rep: int,
    i: int,
    name: str,
    sol: Solution,
    setup: bool,
    ref: Reference,
    x_scale: FloatArray,
    x_tol: float,
) -> dict[str, Any]:
    x_err, x_rel, x_ok, success, correct = _judge(sol, ref.z[i], ref.status[i], x_scale, x_tol)
    r = sol.residuals
    build_us = sol.build_time_s * 1e6
    solve_us = sol.solve_time_s * 1e6
    return {
        **_identity(cfg),
        "version": sol.solver_version,
        "rep": rep,
        "qp": i,
        "name": name,
        "status": sol.status.value,
        "claimed": sol.claimed.value,
        "raw_status": sol.raw_status,
        "found": sol.found,
        "x_ok": x_ok,
        "success": success,
        "status_correct": correct,
        "r_p": r.primal,
        "r_d": r.dual,
        "r_g": r.gap,
        "r_p_rel": r.primal_rel,
        "r_d_rel": r.dual_rel,
        "r_g_rel": r.gap_rel,
        "dual_sign": r.dual_sign,
        "x_err": x_err,
        "x_err_rel": x_rel,
        "iterations": sol.iterations,
        "setup": setup,
        "build_us": build_us,
        "solve_us": solve_us,
        "time_us": build_us + solve_us,
        "scale_us": float(sol.extras.get("scale_time_s", 0.0)) * 1e6,  # type: ignore[arg-type]
    }


def _identity(cfg: BenchConfig) -> dict[str, str]:
    return {k: (cfg.label if k == "config" else getattr(cfg, k)) for k in _IDENTITY}


def _jsonable(obj: Any) -> Any:
    """Settings as JSON-able values (enums and numpy scalars by their str/py value)."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, bool | int | float | str) or obj is None:
        return obj
    if isinstance(obj, np.generic):
        return obj.item()
    return str(obj)
