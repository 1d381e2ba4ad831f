"""Scenario sweeps as one batch: :func:`prepare_scenario_batch` and :func:`run_scenario_batch`.

A disturbance of the batch path is a callable ``d(t, X)`` with ``X`` of shape ``(B, n)``;
per-member parameters are arrays of shape ``(B,)`` aligned with ``X``'s rows. The members'
disturbance functions are batched by rebinding their numeric closure variables to such arrays
(checked against the per-member functions on probe points, with a per-member loop as the
fallback), so a sweep over e.g. ``C_delta`` of ``acc_seed_4_3`` is batched.
"""

from __future__ import annotations

import numbers
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from ptzcbf_bench.engine.batch.simulate import DEFAULT_MAX_BATCH_STEPS, BatchDisturbance, BatchResult, simulate_batch
from ptzcbf_bench.model._validation import FloatArray, as_float_array
from ptzcbf_bench.model.errors import InvalidArgument, ShapeError
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = ["BatchSetup", "prepare_scenario_batch", "run_scenario_batch"]


# -- batched disturbances ----------------------------------------------------------------------
def _is_number(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _batched_disturbance(fns: Sequence[Callable[[float, FloatArray], FloatArray]]) -> BatchDisturbance | None:
    """One ``d(t, X)`` for members whose disturbances share code and differ in numeric closure values."""
    first = fns[0]
    code = getattr(first, "__code__", None)
    if code is None or any(getattr(f, "__code__", None) is not code for f in fns):
        return None
    closure = first.__closure__ or ()
    cells = []
    for ci in range(len(closure)):
        vals = [f.__closure__[ci].cell_contents for f in fns]  # type: ignore[index]
        v0 = vals[0]
        if all(_is_number(v) for v in vals):
            arr = np.asarray(vals, dtype=np.float64)
            cells.append(types.CellType(v0 if np.all(arr == arr[0]) else arr))
        elif all(v is v0 for v in vals):
            cells.append(types.CellType(v0))
        else:
            return None
    return types.FunctionType(code, first.__globals__, first.__name__, first.__defaults__, tuple(cells))


def _reproduces(
    fn: BatchDisturbance, fns: Sequence[Any], idx: np.ndarray, X0: FloatArray, t_probe: Sequence[float]
) -> bool:
    """``fn`` (batched) equals the per-member functions ``fns`` on a few members and times."""
    probe = np.unique(np.linspace(0, idx.size - 1, min(idx.size, 5)).astype(np.int64))
    for tp in t_probe:
        try:
            got = np.asarray(fn(tp, X0[idx]))
        except Exception:  # noqa: BLE001 - user code rebound to arrays may fail any way: then the per-member loop
            return False
        if got.shape != (idx.size, X0.shape[1]) or any(
            not np.array_equal(got[j], np.asarray(fns[j](tp, X0[idx[j]])), equal_nan=True) for j in probe
        ):
            return False
    return True


def _combine_disturbances(dists: Sequence[Any], X0: FloatArray, t_probe: Sequence[float]) -> BatchDisturbance | None:
    """A batched disturbance from one per-member ``d_i(t, x)`` (or None) each."""
    B = len(dists)
    groups: list[tuple[np.ndarray, BatchDisturbance]] = []
    by_code: dict[Any, list[int]] = {}
    for i, d in enumerate(dists):
        if d is not None:
            by_code.setdefault(getattr(d, "__code__", id(d)), []).append(i)
    for idx_list in by_code.values():
        idx = np.asarray(idx_list, dtype=np.int64)
        fns = [dists[i] for i in idx_list]
        fn = _batched_disturbance(fns)
        if fn is None or not _reproduces(fn, fns, idx, X0, t_probe):

            def fn(t: float, X: FloatArray, _fns: Sequence[Any] = fns) -> FloatArray:
                return np.stack([np.asarray(f(t, X[j])) for j, f in enumerate(_fns)])

        groups.append((idx, fn))
    if not groups:
        return None
    if len(groups) == 1 and groups[0][0].size == B:
        return groups[0][1]

    def combined(t: float, X: FloatArray) -> FloatArray:
        out = np.zeros(X.shape)
        for idx, fn in groups:
            out[idx] = fn(t, X[idx])
        return out

    return combined


def _per_row(d: Callable[[float, FloatArray], FloatArray]) -> BatchDisturbance:
    """A disturbance shared by every member: it is already vectorized over ``(..., n)``, or looped."""

    def fn(t: float, X: FloatArray) -> FloatArray:
        try:
            out = np.asarray(d(t, X))
        except Exception:  # noqa: BLE001 - user code not vectorized (fails any way): evaluate member by member
            out = np.empty(0)
        if out.shape == X.shape:
            return out
        return np.stack([np.asarray(d(t, x)) for x in X])

    return fn


# -- the members -------------------------------------------------------------------------------
def _same_setup(case0: Any, case: Any, method: Any) -> str:
    """Why ``case`` cannot share ``case0``'s system, spec and method (``""`` if it can)."""
    if type(case.system) is not type(case0.system) or case.system.params != case0.system.params:
        return "the system's parameters"
    s0, s1 = case0.spec, case.spec
    if (
        s0.T != s1.T
        or s0.extras != s1.extras
        or not np.array_equal(s0.inputs.A_u, s1.inputs.A_u)
        or not np.array_equal(s0.inputs.b_u, s1.inputs.b_u)
    ):
        return "the spec"
    if case.params_for(method) != case0.params_for(method):
        return "the method's parameters"
    if case.dt != case0.dt or case.horizon != case0.horizon:
        return "dt or horizon"
    return ""


def _swept_params(
    scen: Any, overrides: dict[str, Any], param_sweep: Mapping[str, Any], columns: dict[str, np.ndarray]
) -> list[dict[str, Any]]:
    """Each member's full scenario parameters for a ``param_sweep`` (its values go to ``columns``)."""
    if not isinstance(param_sweep, Mapping):
        raise InvalidArgument("param_sweep", param_sweep, "expected a mapping of parameter name to values")
    sweep_vals: dict[str, FloatArray] = {}
    size = None
    for key, vals in param_sweep.items():
        if key not in scen.defaults:
            raise InvalidArgument(
                "param_sweep", key, f"unknown parameter of scenario {scen.name!r}; known: {scen.parameters}"
            )
        arr = as_float_array(f"param_sweep[{key!r}]", vals, (None,))
        if size is not None and arr.shape[0] != size:
            raise ShapeError(f"param_sweep[{key!r}]", vals, f"expected {size} values like the others")
        size = arr.shape[0]
        sweep_vals[key] = arr
    if not size:
        raise ShapeError("param_sweep", param_sweep, "expected at least one member")
    base = scen.resolve({**overrides, **{k: float(v[0]) for k, v in sweep_vals.items()}})[0]
    plist = [{**base, **{k: float(v[i]) for k, v in sweep_vals.items()}} for i in range(size)]
    columns.update(sweep_vals)
    return plist


def _member_params(
    scen: Any, overrides: dict[str, Any], x0_sweep: Any, param_sweep: Mapping[str, Any] | None, columns: dict[str, Any]
) -> list[dict[str, Any]]:
    """Each member's full scenario parameters (the swept values go to ``columns``)."""
    if param_sweep:
        return _swept_params(scen, overrides, param_sweep, columns)
    if x0_sweep is not None and scen.sweep and scen.sweep not in overrides:
        # the members are the rows of x0_sweep: the scenario's own sweep stays at its default
        plist: list[dict[str, Any]] = scen.resolve({**overrides, scen.sweep: scen.defaults[scen.sweep]})
    else:
        plist = scen.resolve(overrides)
    if scen.sweep and len(plist) > 1:
        columns[scen.sweep] = np.array([p[scen.sweep] for p in plist], dtype=np.float64)
    return plist


def _member_cases(scen: Any, plist: list[dict[str, Any]], reg: Any, method: str, swept: bool) -> list[Any]:
    """The members' cases; InvalidArgument unless they share system, spec, method parameters, dt and horizon."""
    from ptzcbf_bench.model.scenario import Case

    cases = [
        Case(
            scenario=scen.name,
            label=f"member {i}",
            params=p,
            dt=float(p["dt"] or 0.0),
            horizon=float(p["horizon"] or 0.0),
            **scen.factory(p),
        )
        for i, p in enumerate(plist)
    ]
    for i, case in enumerate(cases[1:], start=1):
        why = _same_setup(cases[0], case, reg.method(method))
        if why:
            changed = sorted(k for k in plist[i] if plist[i][k] != plist[0][k])
            raise InvalidArgument(
                "param_sweep" if swept else "overrides",
                changed,
                f"member {i} changes {why}; a batch shares system, spec and method "
                "(sweep x0 or disturbance parameters, or run separate batches)",
            )
    return cases


def _initial_states(
    cases: list[Any], plist: list[dict[str, Any]], x0_sweep: Any, columns: dict[str, Any]
) -> tuple[FloatArray, list[Any], list[dict[str, Any]]]:
    """``(X0 (B, n), each member's disturbance, each member's parameters)``; ``x0_<state>`` columns for ``x0_sweep``."""
    case0 = cases[0]
    if x0_sweep is None:
        X0 = np.stack([np.asarray(c.x0, dtype=np.float64) for c in cases])
        return X0, [c.disturbance for c in cases], plist
    X0 = as_float_array("x0_sweep", x0_sweep, (None, case0.system.n))
    if X0.shape[0] == 0:
        raise InvalidArgument("x0_sweep", "array of shape (0, n)", "needs at least one initial state (one row)")
    if len(plist) > 1 and any(not np.array_equal(c.x0, case0.x0) for c in cases):
        raise InvalidArgument("x0_sweep", "...", "the parameter sweep already varies x0; give one or the other")
    if len(plist) > 1 and X0.shape[0] != len(plist):
        raise ShapeError("x0_sweep", X0.shape, f"expected {len(plist)} rows like the parameter sweep")
    if len(plist) == 1:
        dists = [case0.disturbance] * X0.shape[0]
        plist = [dict(plist[0]) for _ in range(X0.shape[0])]
    else:
        dists = [c.disturbance for c in cases]
    for j, name in enumerate(case0.system.state_names):
        columns[f"x0_{name}"] = X0[:, j].copy()
    return X0, dists, plist


# -- the setup ---------------------------------------------------------------------------------
@dataclass
class BatchSetup:
    """Everything :func:`simulate_batch` needs for a scenario sweep (see :func:`prepare_scenario_batch`)."""

    system: ControlAffineSystem
    method: Method
    X0: FloatArray
    dt: float
    horizon: float
    disturbance: BatchDisturbance | None
    columns: dict[str, np.ndarray]
    params: list[dict[str, Any]]
    """Full scenario parameters of each member (what :meth:`Scenario.cases` would take)."""
    member_disturbances: list[Any] | None = None
    """Each member's own ``d(t, x)`` (or None), for the compiled loop's disturbance kernels."""

    def run(self, **kwargs: Any) -> BatchResult:
        """:func:`simulate_batch` on this setup (``keep``, ``goal_eps``, ``engine`` ... pass through)."""
        kwargs.setdefault("member_disturbances", self.member_disturbances)
        return simulate_batch(
            self.system,
            self.method,
            self.X0,
            dt=self.dt,
            horizon=self.horizon,
            disturbance=self.disturbance,
            columns=self.columns,
            **kwargs,
        )


def prepare_scenario_batch(
    scenario_name: str,
    method: str,
    overrides: Mapping[str, Any] | None = None,
    *,
    x0_sweep: Any = None,
    param_sweep: Mapping[str, Any] | None = None,
    method_params: Mapping[str, Any] | None = None,
    reg: Any = None,
) -> BatchSetup:
    """Turn a scenario sweep into one batch.

    Parameters
    ----------
    scenario_name, method : str
        Registry names.
    overrides : mapping, optional
        Scenario parameters fixed for every member (as ``--set``).
    x0_sweep : array_like, shape (B, n), optional
        Initial states of the members (the scenario's ``x0`` is replaced).
    param_sweep : mapping of str to array_like (B,), optional
        Per-member values of scenario parameters (e.g. ``{"C_delta": ...}`` or
        ``{"v_f0": ..., "D0": ...}``). Each member's case is built by the scenario's
        factory; the members must share system, spec, method parameters, ``dt`` and
        ``horizon`` (parameters that change those cannot be batched and raise
        :class:`InvalidArgument`), and may differ in ``x0`` and the disturbance.
    method_params : mapping, optional
        Method parameters over the scenario's.

    Without ``x0_sweep`` and ``param_sweep`` the scenario's own sweep is the batch.
    """
    from ptzcbf_bench.model.registry import registry

    reg = reg or registry()
    scen = reg.scenario(scenario_name)
    overrides = dict(overrides or {})
    columns: dict[str, np.ndarray] = {}
    plist = _member_params(scen, overrides, x0_sweep, param_sweep, columns)
    cases = _member_cases(scen, plist, reg, method, bool(param_sweep))
    case0 = cases[0]
    dt, horizon = case0.dt, case0.horizon
    X0, dists, plist = _initial_states(cases, plist, x0_sweep, columns)
    if x0_sweep is not None and len(cases) == 1:
        d0 = dists[0]
        disturbance = None if d0 is None else _per_row(d0)
    else:
        disturbance = _combine_disturbances(dists, X0, (0.0, 0.37 * dt + 0.5, horizon))
    method_cls = reg.method(method)
    mp = {**case0.params_for(method_cls), **(method_params or {})}
    known = set(getattr(method_cls, "defaults", {}))
    mp = {k: v for k, v in mp.items() if k in known or k in (method_params or {})}
    meth = method_cls(case0.system, case0.spec, **mp)
    members = list(dists) if any(d is not None for d in dists) else None
    return BatchSetup(case0.system, meth, X0, dt, horizon, disturbance, columns, plist, members)


def run_scenario_batch(
    scenario_name: str,
    method: str,
    overrides: Mapping[str, Any] | None = None,
    *,
    x0_sweep: Any = None,
    param_sweep: Mapping[str, Any] | None = None,
    method_params: Mapping[str, Any] | None = None,
    goal_eps: float | None = None,
    reg: Any = None,
    max_steps: int | None = DEFAULT_MAX_BATCH_STEPS,
    engine: str = "auto",
    threads: int | None = None,
) -> pd.DataFrame:
    """Metrics per member of a scenario sweep run as one batch (see :func:`prepare_scenario_batch`).

    Returns
    -------
    pandas.DataFrame
        One row per member: the swept values (``param_sweep`` keys, ``x0_<state>``
        for ``x0_sweep``, or the scenario's sweep parameter), then the metrics of
        :class:`BatchResult`; ``frame.attrs`` holds scenario, method, steps and
        status counts. For kept trajectories use :meth:`BatchSetup.run` with ``keep``.

    ``max_steps`` (members x steps) guards against a horizon that would run for days: past it
    the batch is refused before it starts (``None``: no limit); see :func:`simulate_batch`.
    ``engine`` and ``threads`` as :func:`simulate_batch` (``"auto"``: the compiled loop where its
    members equal single runs bit for bit); ``frame.attrs["engine"]``,
    ``["path"]``, ``["bit_for_bit"]``, ``["threads"]``, ``["wall_s"]`` say what ran.
    """
    setup = prepare_scenario_batch(
        scenario_name,
        method,
        overrides,
        x0_sweep=x0_sweep,
        param_sweep=param_sweep,
        method_params=method_params,
        reg=reg,
    )
    res = setup.run(goal_eps=goal_eps, max_steps=max_steps, engine=engine, threads=threads)
    frame = res.metrics
    frame.attrs["scenario"] = scenario_name
    frame.attrs["method"] = setup.method.describe()
    frame.attrs["steps"] = res.meta["steps"]
    frame.attrs["status_counts"] = res.meta["status_counts"]
    for key in ("engine", "path", "bit_for_bit", "compiled_loop", "threads", "wall_s"):
        if key in res.meta:
            frame.attrs[key] = res.meta[key]
    return frame
