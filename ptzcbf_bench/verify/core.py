"""Property verification: method x scenario x property -> :class:`~ptzcbf_bench.verify.verdict.Verdict`.

The pieces a property check is made of, and the runner that calls every check:

- :class:`CheckContext` — one method on one scenario with one solver: cases,
  method instances, fresh solves at a state, and cached closed-loop runs (one
  run serves every property that looks at it);
- :func:`search` — Hypothesis looks for an example whose :class:`Evaluation`
  fails and shrinks it; the shrunk example is the counterexample. Searches run
  with an explicit seed and no example database, so ``seed`` + profile
  reproduce them anywhere; :func:`survey` samples without stopping (for the
  fraction of failing examples and the worst margin, steered by ``target``);
- :func:`property_check` — the decorator that turns ``fn(ctx, **options) ->
  Outcome`` into the registered check ``check(method, scenario, *, solver,
  settings, seed, ...) -> Verdict`` (timing, applicability, errors as verdicts);
- :func:`verify` — the runner; ``ptzcbf-bench verify`` is its command line.

Applicability: a check returns ``not_applicable`` when the method cannot be built
for the scenario's system, when its own ``applies`` test says so, or — for
claim-based properties (``convergence_by_T``, ``slack_sign``, ``settling_bound``) —
when the method class declares ``claims`` (a set of property keys) without it.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import math
import random
import time
import traceback
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from hypothesis import HealthCheck, Phase, Verbosity, given, target
from hypothesis import seed as hypothesis_seed
from hypothesis import settings as hyp_settings
from hypothesis import strategies as st

from ptzcbf_bench.engine.run import run_case
from ptzcbf_bench.engine.simulate import Trajectory
from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.controller import RESIDUAL_RECORDS, QPController
from ptzcbf_bench.model.errors import InvalidArgument, PtzcbfError
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.qp import QP, QPBatch
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import Case, Scenario
from ptzcbf_bench.model.solution import Solution, Status
from ptzcbf_bench.model.solver import SolverBackend
from ptzcbf_bench.verify.strategies import StateBox, profile_settings, state_box
from ptzcbf_bench.verify.verdict import Counterexample, Verdict

__all__ = [
    "CLAIM_BASED",
    "CheckContext",
    "Evaluation",
    "Outcome",
    "RunRecord",
    "SearchResult",
    "SearchStats",
    "check_points",
    "check_runs",
    "input_violation",
    "property_check",
    "search",
    "survey",
    "survey_items",
    "tight_rows",
    "verdict_meta",
    "verify",
]

CLAIM_BASED = frozenset({"convergence_by_T", "slack_sign", "settling_bound"})
"""Properties skipped for a method whose ``claims`` set does not name them."""


# -- evaluations and searches ------------------------------------------------------------
@dataclass
class Evaluation:
    """One example judged: the quantity, its threshold, where, and whether it fails.

    ``margin = threshold - value`` (``< 0`` usually means fails; ``failed`` decides).
    """

    failed: bool
    quantity: str
    value: float
    threshold: float
    state: FloatArray | None = None
    time: float | None = None
    parameters: dict[str, Any] = field(default_factory=dict)
    details: dict[str, Any] = field(default_factory=dict)
    kind: str = "state"

    @property
    def margin(self) -> float:
        return float(self.threshold - self.value)

    def counterexample(self, state_names: Sequence[str]) -> Counterexample:
        return Counterexample(
            kind=self.kind,
            quantity=self.quantity,
            value=float(self.value),
            threshold=float(self.threshold),
            state=None if self.state is None else [float(v) for v in np.asarray(self.state).ravel()],
            state_names=list(state_names),
            time=None if self.time is None else float(self.time),
            parameters=dict(self.parameters),
            details=dict(self.details),
        )

    def place(self) -> dict[str, Any]:
        """Where, for statistics (``worst``)."""
        return {
            "quantity": self.quantity,
            "value": self.value,
            "threshold": self.threshold,
            "state": None if self.state is None else np.asarray(self.state).tolist(),
            "time": self.time,
            "parameters": dict(self.parameters),
        }


@dataclass
class SearchStats:
    """Counts over evaluated examples (vacuous ones are counted apart)."""

    examples: int = 0
    vacuous: int = 0
    failures: int = 0
    worst: Evaluation | None = None

    def add(self, ev: Evaluation | None) -> None:
        if ev is None:
            self.vacuous += 1
            return
        self.examples += 1
        self.failures += int(ev.failed)
        if self.worst is None or _rank(ev) < _rank(self.worst):
            self.worst = ev

    @property
    def fraction_failed(self) -> float:
        return self.failures / self.examples if self.examples else float("nan")

    def to_dict(self) -> dict[str, Any]:
        return {
            "examples": self.examples,
            "vacuous": self.vacuous,
            "failures": self.failures,
            "fraction_failed": self.fraction_failed,
            "worst_margin": None if self.worst is None else self.worst.margin,
            "worst": None if self.worst is None else self.worst.place(),
        }


def _rank(ev: Evaluation) -> tuple[int, float]:
    m = ev.margin
    return (0 if ev.failed else 1, m if math.isfinite(m) else (-math.inf if ev.failed else math.inf))


@dataclass
class SearchResult:
    """A search's outcome: the shrunk failing evaluation (or None) and the counts."""

    found: Evaluation | None
    example: Any
    stats: SearchStats
    note: str = ""


class _Found(Exception):
    def __init__(self, example: Any, ev: Evaluation) -> None:
        super().__init__(ev.quantity)
        self.example = example
        self.ev = ev


def _hyp_settings(base: hyp_settings, max_examples: int, phases: Sequence[Phase]) -> hyp_settings:
    return hyp_settings(
        base,
        max_examples=max(1, int(max_examples)),
        database=None,
        derandomize=False,
        deadline=None,
        phases=tuple(phases),
        report_multiple_bugs=False,
        suppress_health_check=list(HealthCheck),
        print_blob=False,
        verbosity=Verbosity.quiet,
    )


@contextlib.contextmanager
def _reproducible() -> Iterator[None]:
    """Keep Hypothesis from drawing constants found in whatever local modules are imported.

    Hypothesis mixes literals from the project's own loaded modules into its
    draws; which modules are loaded differs between ``ptzcbf-bench verify``, pytest
    and a script, so the same seed would give different examples. Searches run
    without them (Hypothesis' built-in constants stay), so a seed reproduces
    anywhere. Degrades to a no-op on a Hypothesis without that feature.
    """
    try:
        from hypothesis.internal.conjecture import providers
        from hypothesis.internal.constants_ast import Constants

        original = providers._get_local_constants
        cache = providers.CONSTANTS_CACHE
    except (ImportError, AttributeError):  # pragma: no cover - other Hypothesis versions
        yield
        return
    empty = Constants()
    providers._get_local_constants = lambda: empty
    cache.cache.clear()
    try:
        yield
    finally:
        providers._get_local_constants = original
        cache.cache.clear()


def _target(ev: Evaluation) -> None:
    m = ev.margin
    if math.isfinite(m):
        target(float(np.clip(-m, -1e300, 1e300)), label=ev.quantity)


def search(
    strategy: st.SearchStrategy[Any],
    evaluate: Callable[[Any], Evaluation | None],
    *,
    settings: hyp_settings,
    seed: int,
    max_examples: int,
) -> SearchResult:
    """Look for a failing example and shrink it (Hypothesis, explicit seed, no database).

    ``evaluate(example)`` returns an :class:`Evaluation` (``None``: the example says
    nothing, e.g. the QP had no solution). Every call is counted in the stats,
    shrinking included. The shrunk example is the last failing call: Hypothesis
    replays the minimal example last.
    """
    stats = SearchStats()
    last: list[tuple[Any, Evaluation]] = []

    @_hyp_settings(settings, max_examples, (Phase.generate, Phase.target, Phase.shrink))
    @given(strategy)
    def inner(example: Any) -> None:
        ev = evaluate(example)
        stats.add(ev)
        if ev is None:
            return
        _target(ev)
        if ev.failed:
            last[:] = [(example, ev)]
            raise _Found(example, ev)

    inner = hypothesis_seed(seed)(inner)
    try:
        with _reproducible():
            inner()
    except _Found as found:
        return SearchResult(found.ev, found.example, stats)
    except Exception as exc:  # Flaky replays, Unsatisfiable: keep the last failure if any
        from hypothesis.errors import Flaky, Unsatisfiable

        if not isinstance(exc, Flaky | Unsatisfiable):
            raise
        if last:
            ex, ev = last[0]
            return SearchResult(ev, ex, stats, note=f"not shrunk ({type(exc).__name__})")
        return SearchResult(None, None, stats, note=f"no valid examples ({type(exc).__name__})")
    return SearchResult(None, None, stats)


def survey(
    strategy: st.SearchStrategy[Any],
    evaluate: Callable[[Any], Evaluation | None],
    *,
    settings: hyp_settings,
    seed: int,
    max_examples: int,
) -> SearchStats:
    """Evaluate ``max_examples`` examples without stopping at a failure (targeted at the worst)."""
    stats = SearchStats()

    @_hyp_settings(settings, max_examples, (Phase.generate, Phase.target))
    @given(strategy)
    def inner(example: Any) -> None:
        ev = evaluate(example)
        stats.add(ev)
        if ev is not None:
            _target(ev)

    inner = hypothesis_seed(seed)(inner)
    try:
        with _reproducible():
            inner()
    except Exception as exc:
        from hypothesis.errors import Unsatisfiable

        if not isinstance(exc, Unsatisfiable):
            raise
    return stats


def survey_items(items: Iterable[Any], evaluate: Callable[[Any], Evaluation | None]) -> SearchStats:
    """Evaluate a fixed list (e.g. the scenario's own sweep values)."""
    stats = SearchStats()
    for item in items:
        stats.add(evaluate(item))
    return stats


def check_points(
    ctx: CheckContext, strategy: st.SearchStrategy[Any], evaluate: Callable[[Any], Evaluation | None]
) -> tuple[Evaluation | None, dict[str, Any]]:
    """Survey ``budget("point")`` examples, then (if any failed) search and shrink.

    Returns the shrunk failing evaluation (None if none failed) and statistics.
    """
    n = ctx.budget("point")
    sv = survey(strategy, evaluate, settings=ctx.settings, seed=ctx.seed, max_examples=n)
    stats: dict[str, Any] = sv.to_dict()
    if not sv.failures:
        return None, stats
    res = search(strategy, evaluate, settings=ctx.settings, seed=ctx.seed, max_examples=n)
    stats["search_examples"] = res.stats.examples
    if res.note:
        stats["search_note"] = res.note
    return (res.found or sv.worst), stats


def check_runs(
    ctx: CheckContext, evaluate: Callable[[dict[str, float]], Evaluation | None], *, kind: str = "run"
) -> tuple[Evaluation | None, dict[str, Any]]:
    """Evaluate the scenario's own cases, then search (and shrink) over its parameter range.

    ``kind="multirun"`` (several runs per example) surveys only the sweep's ends.
    """
    limit = 2 if kind == "multirun" else ctx.survey_limit()
    sv = survey_items(ctx.sweep_overrides(limit), evaluate)
    res = search(ctx.run_strategy(), evaluate, settings=ctx.settings, seed=ctx.seed, max_examples=ctx.budget(kind))
    stats: dict[str, Any] = {"survey": sv.to_dict(), "search": res.stats.to_dict()}
    if res.note:
        stats["search_note"] = res.note
    stats["examples"] = sv.examples + res.stats.examples
    stats["failures"] = sv.failures
    stats["fraction_failed"] = sv.fraction_failed
    stats["worst_margin"] = min((w.margin for w in (sv.worst, res.stats.worst) if w is not None), default=None)
    found = res.found or (sv.worst if sv.failures else None)
    return found, stats


# -- small QP helpers ----------------------------------------------------------------------
def tight_rows(qp: QP, z: FloatArray, rtol: float = 1e-7) -> list[str]:
    """Names of the active (``b < inf``) rows that hold with equality at ``z``."""
    if not np.all(np.isfinite(z)):
        return []
    act = np.isfinite(qp.b)
    Az = qp.A @ z
    scale = 1.0 + np.maximum(np.abs(np.where(act, qp.b, 0.0)), np.abs(qp.A) @ np.abs(z))
    tight = act & (Az >= np.where(act, qp.b, np.inf) - rtol * scale)
    return [qp.row_names[i] for i in np.flatnonzero(tight)]


def input_violation(A_u: FloatArray, b_u: FloatArray, u: FloatArray) -> FloatArray:
    """``max_i (A_u u - b_u)_i / (1 + |b_u,i|)`` for ``u`` (..., m) -> (...)."""
    u = np.asarray(u, dtype=np.float64)
    r = (u @ A_u.T - b_u) / (1.0 + np.abs(b_u))
    return np.max(r, axis=-1)


# -- closed-loop runs ------------------------------------------------------------------------
@dataclass
class RunRecord:
    """One closed-loop run with what the checks need.

    Attributes
    ----------
    traj : Trajectory
    z : ndarray, shape (K+1, nz)
        Applied input and the solver's slacks per sample.
    qps : QPBatch
        The QP at every sample (rebuilt from the recorded states and times).
    rows_off : ndarray of bool, shape (K+1, nc)
        Rows the method switched off (``b = +inf``).
    residuals : ndarray, shape (K+1, 4)
        Scaled primal, dual, gap residuals and dual-sign violation of each solve.
    claimed, status : ndarray of str, shape (K+1,)
    """

    case: Case
    overrides: dict[str, float]
    method: Method
    traj: Trajectory
    z: FloatArray
    qps: QPBatch
    rows_off: np.ndarray
    residuals: FloatArray
    claimed: np.ndarray
    status: np.ndarray

    @property
    def h_s(self) -> FloatArray:
        return np.asarray(self.traj.records["h_s"], dtype=np.float64)

    @property
    def h_g(self) -> FloatArray:
        return np.asarray(self.traj.records["h_g"], dtype=np.float64)

    @property
    def parameters(self) -> dict[str, Any]:
        return {**self.overrides, "x0": self.case.x0.tolist()}

    def evaluation(
        self, k: int, *, failed: bool, quantity: str, value: float, threshold: float, **details: Any
    ) -> Evaluation:
        """An :class:`Evaluation` of this run, placed at sample ``k``."""
        return Evaluation(
            failed=failed,
            quantity=quantity,
            value=float(value),
            threshold=float(threshold),
            state=self.traj.x[k].copy(),
            time=float(self.traj.t[k]),
            parameters=self.parameters,
            details={"u": self.traj.u[k].tolist(), "status": str(self.status[k]), **details},
            kind="run",
        )


# -- the context ------------------------------------------------------------------------------
def default_seed(method: str, scenario: str, derandomize: bool) -> int:
    """A stable seed per (method, scenario) under ``derandomize``, else a random one."""
    if derandomize:
        return zlib.crc32(f"{method}|{scenario}".encode())
    return random.SystemRandom().getrandbits(32)


def _freeze(v: Any) -> Any:
    if isinstance(v, bool) or v is None or isinstance(v, str):
        return v
    if isinstance(v, int | float):
        return float(v)
    if isinstance(v, Mapping):
        return tuple(sorted((str(k), _freeze(x)) for k, x in v.items()))
    if isinstance(v, list | tuple) or hasattr(v, "tolist"):
        return tuple(_freeze(x) for x in (v.tolist() if hasattr(v, "tolist") else v))
    return repr(v)


def _key(d: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
    """A hashable key of a parameter mapping (lists, dicts and arrays included)."""
    return tuple(sorted((str(k), _freeze(v)) for k, v in d.items()))


class CheckContext:
    """One method on one scenario with one solver, with the caches the checks share.

    Parameters
    ----------
    method : str or Method subclass
        A registry name or the class itself (a user's own method).
    scenario : str or Scenario
    solver : str or SolverBackend subclass, default "quadprog"
    solver_profile : str, default "default"
    settings : hypothesis settings, profile name or None
        ``None``: the currently loaded Hypothesis profile.
    seed : int, optional
        Seed of every search; default :func:`default_seed`.
    reg : Registry, optional
    method_params : mapping, optional
        Extra method parameters (override the scenario's).
    """

    def __init__(
        self,
        method: str | type[Method],
        scenario: str | Scenario,
        *,
        solver: str | type[SolverBackend] = "quadprog",
        solver_profile: str = "default",
        settings: hyp_settings | str | None = None,
        seed: int | None = None,
        reg: Registry | None = None,
        method_params: Mapping[str, Any] | None = None,
    ) -> None:
        self.reg = reg or registry()
        if isinstance(method, str):
            self.method_cls = self.reg.method(method)
        elif isinstance(method, type) and issubclass(method, Method):
            self.method_cls = method
        else:
            raise InvalidArgument("method", method, "expected a registered method name or a Method subclass")
        if isinstance(scenario, str):
            self.scenario: Scenario = self.reg.scenario(scenario)
        elif isinstance(scenario, Scenario):
            self.scenario = scenario
        else:
            raise InvalidArgument("scenario", scenario, "expected a registered scenario name or a Scenario")
        if isinstance(solver, str):
            self.solver_cls = self.reg.solver(solver)
        elif isinstance(solver, type) and issubclass(solver, SolverBackend):
            self.solver_cls = solver
        else:
            raise InvalidArgument("solver", solver, "expected a registered solver name or a SolverBackend subclass")
        self.solver_profile = solver_profile
        if isinstance(settings, str):
            self.profile = settings
            self.settings = profile_settings(settings)
        elif settings is None:
            self.profile = str(getattr(hyp_settings, "_current_profile", None) or "default")
            self.settings = hyp_settings.default if hyp_settings.default is not None else hyp_settings()
        elif isinstance(settings, hyp_settings):
            self.profile = "custom"
            self.settings = settings
        else:
            raise InvalidArgument("settings", settings, "expected hypothesis settings, a profile name or None")
        self.method_name: str = self.method_cls.name
        self.scenario_name: str = self.scenario.name
        self.solver_name: str = self.solver_cls.name
        self.seed = (
            int(seed)
            if seed is not None
            else default_seed(self.method_name, self.scenario_name, bool(self.settings.derandomize))
        )
        self.method_params = dict(method_params or {})
        self._solver = self.new_solver()
        self._cases: dict[Any, Case] = {}
        self._methods: dict[Any, Method] = {}
        self._runs: dict[Any, RunRecord] = {}
        self._box: StateBox | None = None
        self._na: str | bool | None = False
        self.n_runs = 0

    # -- budgets -------------------------------------------------------------------------
    def budget(self, kind: str) -> int:
        """Examples for a search: ``point`` (QP solves), ``run`` (closed loops), ``multirun``."""
        n = int(self.settings.max_examples)
        if kind == "point":
            return n
        if kind == "run":
            return max(3, n // 8)
        if kind == "multirun":
            return max(2, n // 20)
        raise InvalidArgument("kind", kind, "expected 'point', 'run' or 'multirun'")

    def sweep_overrides(self, limit: int | None = None) -> list[dict[str, float]]:
        """The scenario's own cases as overrides (evenly thinned to ``limit`` if given)."""
        sc = self.scenario
        if sc.sweep is None or not sc.sweep_values:
            return [{}]
        vals = [float(v) for v in sc.sweep_values]
        if limit is not None and len(vals) > limit:
            idx = sorted({round(i * (len(vals) - 1) / (limit - 1)) for i in range(limit)})
            vals = [vals[i] for i in idx]
        return [{sc.sweep: v} for v in vals]

    def survey_limit(self) -> int:
        return max(20, int(self.settings.max_examples) // 2)

    # -- cases, methods, solves ------------------------------------------------------------
    def case(self, overrides: Mapping[str, Any] | None = None) -> Case:
        """The case with these overrides (the first case for ``{}``), cached."""
        key = _key(overrides or {})
        if key not in self._cases:
            self._cases[key] = self.scenario.cases(dict(overrides or {}))[0]
        return self._cases[key]

    def method_params_for(self, case: Case) -> dict[str, Any]:
        known = set(getattr(self.method_cls, "defaults", {}))
        params = {k: v for k, v in case.params_for(self.method_cls).items() if k in known}
        return {**params, **self.method_params}

    def method_for(self, case: Case) -> Method:
        key = (id(case.spec), id(case.system), _key(self.method_params_for(case)))
        if key not in self._methods:
            self._methods[key] = self.method_cls(case.system, case.spec, **self.method_params_for(case))
        return self._methods[key]

    def method(self, overrides: Mapping[str, Any] | None = None) -> Method:
        return self.method_for(self.case(overrides))

    def new_solver(self) -> SolverBackend:
        return self.solver_cls(profile=self.solver_profile)

    def solve(self, method: Method, x: FloatArray, t: float) -> tuple[QP, Solution]:
        """Build and solve the QP at ``(x, t)`` from a fresh solver state (deterministic)."""
        qp = method.build(np.asarray(x, dtype=np.float64), float(t))
        self._solver.reset()
        return qp, self._solver.solve(qp)

    @property
    def tolerance(self) -> Any:
        """The solver's independent-check :class:`~ptzcbf_bench.model.qp.Tolerance`."""
        return self._solver.tolerance

    @property
    def exact_solver(self) -> bool:
        return bool(getattr(self.solver_cls, "exact", False))

    @property
    def state_names(self) -> tuple[str, ...]:
        return tuple(self.case().system.state_names)

    @property
    def box(self) -> StateBox:
        """The sampling box (``system.state_bounds()`` or padded hull of the scenario's x0)."""
        if self._box is None:
            cases = [self.case(o) for o in self.sweep_overrides()]
            self._box = state_box(cases[0].system, cases)
        return self._box

    def not_applicable(self) -> str | None:
        """Why the method cannot run on this scenario (None if it can)."""
        if self._na is False:
            try:
                self.method()
                self._na = None
            except InvalidArgument as exc:
                self._na = f"method {self.method_name!r} cannot be built for scenario {self.scenario_name!r}: {exc}"
        return self._na  # type: ignore[return-value]

    def claims(self) -> frozenset[str] | None:
        c = getattr(self.method_cls, "claims", None)
        return None if c is None else frozenset(c)

    # -- runs --------------------------------------------------------------------------------
    def run(self, overrides: Mapping[str, Any] | None = None, *, dt: float | None = None) -> RunRecord:
        """The closed-loop run of a case (cached by overrides and ``dt``)."""
        ov = dict(overrides or {})
        full = dict(ov) if dt is None else {**ov, "dt": float(dt)}
        key = _key(full)
        if key in self._runs:
            return self._runs[key]
        case = self.case(full)
        method = self.method_for(case)
        ctrl = QPController(method, self.new_solver(), on_failure="hold", record_residuals=True)
        traj = run_case(case, self.method_name, self.solver_name, controller=ctrl)
        self.n_runs += 1
        rows = len(traj)
        m = method.system.m
        slack_names = method.var_names[m:]
        slacks = [np.asarray(traj.records[n], dtype=np.float64) for n in slack_names]
        z = np.column_stack([traj.u, *slacks]) if slacks else traj.u.copy()
        qps = method.build_batch(traj.x, traj.t)
        rec = RunRecord(
            case=case,
            overrides=ov,
            method=method,
            traj=traj,
            z=z,
            qps=qps,
            rows_off=~np.isfinite(qps.b),
            residuals=np.column_stack(
                [np.asarray(traj.records[k], dtype=np.float64) for k in RESIDUAL_RECORDS]
            ).reshape(rows, 4),
            claimed=np.asarray(traj.records["claimed"]),
            status=np.asarray(traj.records["status"]),
        )
        self._runs[key] = rec
        return rec

    def run_strategy(self) -> st.SearchStrategy[dict[str, float]]:
        from ptzcbf_bench.verify.strategies import scenario_params

        return scenario_params(self.scenario)

    def reproduce(self, key: str) -> str:
        return (
            f"ptzcbf-bench verify --method {self.method_name} --scenario {self.scenario_name} --property {key} "
            f"--solver {self.solver_name} --profile {self.profile} --seed {self.seed}"
        )


# -- the check decorator ----------------------------------------------------------------------
@dataclass
class Outcome:
    """What a property function returns; the decorator makes the :class:`Verdict`."""

    verdict: str
    counterexample: Evaluation | None = None
    cause: str = ""
    note: str = ""
    message: str = ""
    statistics: dict[str, Any] = field(default_factory=dict)


PropertyFn = Callable[..., Outcome]


def property_check(
    key: str,
    *,
    claim: str,
    reference: str,
    applies: Callable[[CheckContext], str | None] | None = None,
) -> Callable[[PropertyFn], Callable[..., Verdict]]:
    """Make ``fn(ctx, **options) -> Outcome`` a registered check returning a :class:`Verdict`.

    The check's signature::

        check(method, scenario, *, solver="quadprog", solver_profile="default",
              settings=None, seed=None, reg=None, context=None, **options) -> Verdict

    ``method``/``scenario`` are registry names or a Method subclass / Scenario;
    ``settings`` is Hypothesis settings or a profile name (``"ci"``); ``context`` a
    :class:`CheckContext` to share runs between checks. Unknown ``options`` raise
    :class:`InvalidArgument`; anything a check raises becomes an ``error`` verdict.
    """

    def deco(fn: PropertyFn) -> Callable[..., Verdict]:
        opts = [p for p in list(inspect.signature(fn).parameters.values())[1:]]
        known = {p.name for p in opts}

        @functools.wraps(fn)
        def check(
            method: str | type[Method],
            scenario: str | Scenario,
            *,
            solver: str | type[SolverBackend] = "quadprog",
            solver_profile: str = "default",
            settings: hyp_settings | str | None = None,
            seed: int | None = None,
            reg: Registry | None = None,
            context: CheckContext | None = None,
            **options: Any,
        ) -> Verdict:
            unknown = sorted(set(options) - known)
            if unknown:
                raise InvalidArgument(
                    unknown[0], options[unknown[0]], f"unknown option of {key!r}; known: {sorted(known)}"
                )
            t0 = time.perf_counter()
            ctx = context or CheckContext(
                method, scenario, solver=solver, solver_profile=solver_profile, settings=settings, seed=seed, reg=reg
            )
            base: dict[str, Any] = {
                "method": ctx.method_name,
                "scenario": ctx.scenario_name,
                "property": key,
                "claim": claim,
                "reference": reference,
                "solver": ctx.solver_name,
                "seed": ctx.seed,
                "reproduce": ctx.reproduce(key),
            }
            try:
                reason = ctx.not_applicable()
                claims = ctx.claims()
                if reason is None and claims is not None and key in CLAIM_BASED and key not in claims:
                    reason = f"method {ctx.method_name!r} does not claim {key!r} (claims: {sorted(claims)})"
                if reason is None and applies is not None:
                    reason = applies(ctx)
                out = Outcome("not_applicable", message=reason) if reason is not None else fn(ctx, **options)
            except Exception as exc:  # a check that raises is an error verdict, never a crash of the suite
                tb = traceback.format_exception(type(exc), exc, exc.__traceback__)
                out = Outcome(
                    "error", message=f"{type(exc).__name__}: {exc}", statistics={"traceback": "".join(tb[-6:])}
                )
            _summarize(out.statistics)
            ce = out.counterexample.counterexample(ctx.state_names) if out.counterexample is not None else None
            if out.verdict == "fails" and ce is None:
                out = Outcome("error", message="check reported 'fails' without a counterexample (a check defect)")
            return Verdict(
                **base,
                verdict=out.verdict,
                counterexample=ce if out.verdict == "fails" else None,
                cause=out.cause if out.verdict == "fails" else "",
                note=out.note,
                message=out.message,
                statistics=out.statistics,
                elapsed_s=time.perf_counter() - t0,
            )

        check.__doc__ = f"{reference}: {claim}.\n\n{fn.__doc__ or ''}"
        check.key = key  # type: ignore[attr-defined]
        check.claim = claim  # type: ignore[attr-defined]
        check.reference = reference  # type: ignore[attr-defined]
        check.options = tuple(sorted(known))  # type: ignore[attr-defined]
        return check

    return deco


def _summarize(stats: dict[str, Any]) -> None:
    """Top-level ``examples``, ``failures``, ``fraction_failed``, ``worst_margin`` over a check's stages."""
    stages = [stats[k] for k in ("points", "runs") if isinstance(stats.get(k), dict)]
    if "examples" in stats or not stages:
        return
    stats["examples"] = sum(int(st_.get("examples") or 0) for st_ in stages)
    stats["failures"] = sum(int(st_.get("failures") or 0) for st_ in stages)
    surveyed = sum(
        int((st_.get("survey") or st_).get("examples") or 0) if "survey" in st_ else int(st_.get("examples") or 0)
        for st_ in stages
    )
    stats["fraction_failed"] = stats["failures"] / surveyed if surveyed else float("nan")
    margins = [st_.get("worst_margin") for st_ in stages if st_.get("worst_margin") is not None]
    stats["worst_margin"] = min(margins) if margins else None


# -- the runner -------------------------------------------------------------------------------
def _names(reg: Registry, kind: str, given_: Sequence[Any] | None) -> list[Any]:
    if not given_:
        return reg.names(kind)
    out = []
    for g in given_:
        if isinstance(g, str):
            reg.get(kind, g)  # UnknownNameError lists what exists
        out.append(g)
    return out


def verify(
    methods: Sequence[str | type[Method]] | None = None,
    scenarios: Sequence[str | Scenario] | None = None,
    properties: Sequence[str] | None = None,
    *,
    solver: str = "quadprog",
    solver_profile: str = "default",
    settings: hyp_settings | str | None = "ci",
    seed: int | None = None,
    reg: Registry | None = None,
    on_verdict: Callable[[Verdict], None] | None = None,
    jobs: int = 1,
) -> list[Verdict]:
    """Run every property on every method x scenario; one :class:`Verdict` each.

    ``None`` selects every registered method / scenario / property. Runs are shared
    between the properties of one method x scenario. ``jobs > 1`` checks the method x
    scenario pairs in that many forked processes (where the platform can fork); the
    verdicts are the same and come back in the same order.

    Raises
    ------
    UnknownNameError
        For a name that is not registered (the message lists the registered ones).
    """
    reg = reg or registry()
    ms = _names(reg, "methods", methods)
    ss = _names(reg, "scenarios", scenarios)
    ps = _names(reg, "properties", properties)
    reg.solver(solver)
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise InvalidArgument("jobs", jobs, "expected a number of processes >= 1")
    pairs = [(m, s) for m in ms for s in ss]
    out: list[Verdict] = []
    kwargs = {"solver": solver, "solver_profile": solver_profile, "settings": settings, "seed": seed}
    import multiprocessing

    if jobs > 1 and len(pairs) > 1 and "fork" in multiprocessing.get_all_start_methods():
        import concurrent.futures

        global _FORKED
        _FORKED = (reg, ms, ss, ps, kwargs)  # read by the forked workers (nothing of it is pickled)
        try:
            ctx = multiprocessing.get_context("fork")
            with concurrent.futures.ProcessPoolExecutor(max_workers=min(jobs, len(pairs)), mp_context=ctx) as pool:
                for verdicts in pool.map(_verify_pair, range(len(pairs))):
                    for v in verdicts:
                        out.append(v)
                        if on_verdict is not None:
                            on_verdict(v)
        finally:
            _FORKED = None
        return out
    for m, s in pairs:
        for v in _check_pair(reg, m, s, ps, kwargs):
            out.append(v)
            if on_verdict is not None:
                on_verdict(v)
    return out


_FORKED: tuple[Any, ...] | None = None


def _check_pair(reg: Registry, m: Any, s: Any, ps: Sequence[str], kwargs: Mapping[str, Any]) -> list[Verdict]:
    """Every property of one method x scenario, sharing their runs."""
    ctx = CheckContext(m, s, reg=reg, **kwargs)
    return [reg.get("properties", p)(m, s, context=ctx) for p in ps]


def _verify_pair(i: int) -> list[Verdict]:
    """:func:`_check_pair` for pair ``i``, in a forked worker of :func:`verify`."""
    assert _FORKED is not None
    reg, ms, ss, ps, kwargs = _FORKED
    m, s = [(m, s) for m in ms for s in ss][i]
    return _check_pair(reg, m, s, ps, kwargs)


def verdict_meta(
    *,
    profile: str,
    settings: hyp_settings | None = None,
    solver: str = "quadprog",
    solver_profile: str = "default",
    command: str = "",
    elapsed_s: float | None = None,
    reg: Registry | None = None,
) -> dict[str, Any]:
    """The ``meta`` block of ``verdicts.json``: versions, profile, command, date."""
    import datetime
    import platform

    import hypothesis
    import scipy

    import ptzcbf_bench

    reg = reg or registry()
    solvers = {}
    for e in reg.entries("solvers"):
        try:
            av = e.obj.availability()
            solvers[e.name] = av.version if av.available else "unavailable"
        except PtzcbfError:
            solvers[e.name] = "unavailable"
    s = settings if settings is not None else profile_settings(profile)
    return {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": command,
        "profile": profile,
        "settings": {"max_examples": s.max_examples, "derandomize": s.derandomize},
        "solver": solver,
        "solver_profile": solver_profile,
        "versions": {
            "ptzcbf_bench": ptzcbf_bench.__version__,
            "python": platform.python_version(),
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "hypothesis": hypothesis.__version__,
            "solvers": solvers,
        },
        **({"elapsed_s": elapsed_s} if elapsed_s is not None else {}),
    }


def status_found(status: str) -> bool:
    return status == Status.OPTIMAL.value
