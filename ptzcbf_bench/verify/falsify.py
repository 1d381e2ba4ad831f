"""Falsification by optimisation: minimise a property's margin over a scenario's initial set.

A robustness-guided search (scipy's differential evolution by default) minimises a *margin*, negative
exactly at a counterexample (e.g. ``tol - max_t h_s`` for forward invariance), over the initial states
and parameter ranges of :attr:`Scenario.initial_set`. A margin function maps a list of points (override
mappings, ``{"x0": (...), "C_delta": 12.5}``) to one margin each, so a population is simulated at once
(:func:`batch_margin`).

The budget counts simulations; candidates outside the set are not simulated and lose every comparison.
The simulations to the first counterexample count members of a population in order: what a sequential
run of the same optimiser would need, since a population's trials do not depend on its margins.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.scenario import InitialSet, Scenario
from ptzcbf_bench.verify.boxes import box_vertices
from ptzcbf_bench.verify.falsify_margins import (
    OUTSIDE,
    MarginFn,
    batch_margin,
    evaluation_margin,
    forward_invariance_margin,
    per_run_margin,
)

__all__ = [
    "OPTIMIZERS",
    "FalsifyEvaluation",
    "FalsifyResult",
    "MarginFn",
    "batch_margin",
    "evaluation_margin",
    "falsify",
    "forward_invariance_margin",
    "per_run_margin",
]

OPTIMIZERS = ("differential_evolution", "dual_annealing", "uniform_random")


@dataclass(frozen=True)
class FalsifyEvaluation:
    """One simulation of the search: its 1-based ``index``, the ``point`` and its ``margin``."""

    index: int
    point: dict[str, Any]
    margin: float


@dataclass
class FalsifyResult:
    """What :func:`falsify` found.

    Attributes
    ----------
    evaluations : list of FalsifyEvaluation
        Every simulation, in evaluation order.
    best_point : dict or None
        The override mapping of the smallest margin (None when nothing was simulated).
    best_margin : float
        The smallest margin (``inf`` when nothing was simulated); ``< threshold`` = falsified.
    first_counterexample : int or None
        Simulations up to and including the first with margin ``< threshold`` (1-based), or None.
    simulations : int
        Simulations run (``<= budget``; a batch runs a whole population).
    rejected : int
        Candidates outside the initial set (not simulated, not counted in the budget).
    design : str
        What ran, in words: the vertex stage (how many of the box's ``2**d`` vertices, where)
        and the optimiser's start (:func:`falsify`, ``vertices``).
    """

    evaluations: list[FalsifyEvaluation]
    best_point: dict[str, Any] | None
    best_margin: float
    first_counterexample: int | None
    simulations: int
    budget: int
    optimizer: str
    seed: int
    threshold: float = 0.0
    rejected: int = 0
    restarts: int = 0
    names: list[str] = field(default_factory=list)
    design: str = ""

    @property
    def falsified(self) -> bool:
        """Whether some simulation had margin ``< threshold``."""
        return self.first_counterexample is not None

    def counterexamples(self) -> list[FalsifyEvaluation]:
        """Every evaluation with margin ``< threshold``, in order."""
        return [e for e in self.evaluations if e.margin < self.threshold]

    def summary(self) -> str:
        """One line: ``"falsified after 37 simulations (margin -0.21)"`` or ``"no counterexample in 300 ..."``."""
        if self.falsified:
            return f"falsified after {self.first_counterexample} simulations (best margin {self.best_margin:.4g})"
        return f"no counterexample in {self.simulations} simulations (best margin {self.best_margin:.4g})"

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly fields (evaluations as ``[index, margin, point]`` lists)."""
        return {
            "optimizer": self.optimizer,
            "seed": self.seed,
            "budget": self.budget,
            "simulations": self.simulations,
            "rejected": self.rejected,
            "restarts": self.restarts,
            "threshold": self.threshold,
            "falsified": self.falsified,
            "first_counterexample": self.first_counterexample,
            "best_margin": self.best_margin,
            "best_point": _jsonable(self.best_point),
            "coordinates": list(self.names),
            "design": self.design,
            "evaluations": [[e.index, e.margin, _jsonable(e.point)] for e in self.evaluations],
        }


def _jsonable(point: Mapping[str, Any] | None) -> dict[str, Any] | None:
    if point is None:
        return None
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in point.items()}


class _Stop(Exception):
    """Budget spent or counterexample found: leave the optimiser."""


class _Evaluator:
    """Counts, filters to the set, simulates through ``margin`` and records (the optimisers' objective)."""

    def __init__(
        self,
        scenario: Scenario,
        iset: InitialSet,
        margin: MarginFn,
        overrides: Mapping[str, Any] | None,
        budget: int,
        threshold: float,
        stop_at_first: bool,
    ) -> None:
        self.scenario, self.iset, self.margin, self.overrides = scenario, iset, margin, dict(overrides or {})
        self.budget, self.threshold, self.stop_at_first = budget, threshold, stop_at_first
        self.names, bounds = iset.space(scenario, self.overrides)
        self.full = bounds[:, 0].copy()
        self.free = np.flatnonzero(bounds[:, 1] > bounds[:, 0])
        self.bounds = bounds[self.free]
        self.evaluations: list[FalsifyEvaluation] = []
        self.rejected = 0
        self.first: int | None = None
        self.error: Exception | None = None
        self.memo: dict[bytes, float] | None = None  # margins of evaluated rows (the vertex stage's), by value

    def points(self, V: FloatArray) -> list[dict[str, Any]]:
        full = np.tile(self.full, (V.shape[0], 1))
        full[:, self.free] = V
        return self.iset.points(self.scenario, full, self.overrides)

    def evaluate_points(self, pts: Sequence[Mapping[str, Any]]) -> FloatArray:
        """Margins of override mappings (``OUTSIDE`` for those outside the set); raises _Stop when done."""
        out = np.full(len(pts), OUTSIDE)
        inside = np.flatnonzero(self.iset.contains(self.scenario, pts))
        self.rejected += len(pts) - inside.size
        run = inside[: max(self.budget - len(self.evaluations), 0)]
        if run.size:
            try:  # the optimisers turn errors of the objective into their own: keep ours
                got = np.asarray(self.margin([pts[i] for i in run]), dtype=np.float64).reshape(-1)
                if got.shape != (run.size,):
                    raise InvalidArgument("margin", got.shape, f"expected {run.size} margins, one per point")
            except Exception as exc:  # re-raised by falsify once the optimiser is left
                self.error = exc
                raise _Stop from exc
            got = np.where(np.isnan(got), -math.inf, got)  # no finite margin: invariance not shown
            for i, m in zip(run, got):
                self.evaluations.append(FalsifyEvaluation(len(self.evaluations) + 1, dict(pts[i]), float(m)))
                if m < self.threshold and self.first is None:
                    self.first = len(self.evaluations)
            out[run] = np.where(np.isfinite(got), got, -OUTSIDE)
        spent = len(self.evaluations) >= self.budget or self.rejected > 100 * self.budget + 1000
        if spent or (self.stop_at_first and self.first is not None):
            raise _Stop
        return out

    def __call__(self, V: FloatArray) -> FloatArray:
        V = np.atleast_2d(V)
        if self.memo is None:
            return self.evaluate_points(self.points(V))
        keys = [np.ascontiguousarray(v, dtype=np.float64).tobytes() for v in V]
        todo = [i for i, k in enumerate(keys) if k not in self.memo]
        out = np.array([self.memo.get(k, OUTSIDE) for k in keys])
        if todo:
            out[todo] = self.evaluate_points(self.points(V[todo]))
        return out

    def remember(self, V: FloatArray) -> FloatArray:
        """Evaluate rows ``V`` and keep their margins: an optimiser's population holding them again re-uses them."""
        got = self.evaluate_points(self.points(V))
        self.memo = self.memo or {}
        for v, m in zip(V, got):
            self.memo[np.ascontiguousarray(v, dtype=np.float64).tobytes()] = float(m)
        return got


def falsify(
    scenario: Scenario,
    margin: MarginFn,
    *,
    budget: int = 300,
    seed: int = 0,
    optimizer: str = "differential_evolution",
    overrides: Mapping[str, Any] | None = None,
    seeds: Sequence[Mapping[str, Any]] = (),
    population: int | None = None,
    threshold: float = 0.0,
    stop_at_first: bool = True,
    options: Mapping[str, Any] | None = None,
    vertices: bool = True,
    vertex_budget: int | None = None,
) -> FalsifyResult:
    """Search the scenario's initial set for a point whose margin is ``< threshold``.

    Parameters
    ----------
    scenario : Scenario
        Must declare :attr:`Scenario.initial_set` (box states and parameter ranges are searched).
    margin : MarginFn
        ``points -> margins`` (:func:`batch_margin`, :func:`per_run_margin` or your own).
    budget : int
        Most simulations (points simulated) the search may use.
    seed : int
        Seeds the optimiser (the same seed gives the same search).
    optimizer : str
        ``"differential_evolution"`` (populations evaluated as one batch; restarted with a new
        seed if it converges before the budget is spent), ``"dual_annealing"`` (one point at a
        time) or ``"uniform_random"`` (uniform draws from the set's box, in batches).
    overrides : mapping, optional
        Scenario parameters fixed for every run (as ``--set``).
    seeds : sequence of mappings
        Points simulated first (e.g. the swept grid), in the first population.
    population : int, optional
        Members per differential-evolution generation (default ``max(8, 3 d)`` for ``d``
        free coordinates, at most ``budget // 4``); also the batch size of ``uniform_random``.
    threshold : float
        Margins below it are counterexamples.
    stop_at_first : bool
        Stop at the first counterexample (else spend the whole budget minimising).
    vertices : bool
        Corners first (in systems monotone in their initial state the extreme behaviour sits at a
        vertex). Differential evolution only: the ``2**d`` vertices are its first population's members
        where they fit; else up to ``vertex_budget`` of them (:func:`vertex_sample`) are simulated first
        as one batch and its Latin hypercube start holds the best half. :attr:`FalsifyResult.design`
        says which ran.
    vertex_budget : int, optional
        Most vertices simulated by the vertex stage (default ``budget // 4``, at least 1).
    options : mapping, optional
        Keyword arguments passed to the scipy optimiser (e.g. ``{"strategy": "rand1bin",
        "mutation": (0.5, 1.0), "recombination": 0.7}`` for differential evolution).

    Returns
    -------
    FalsifyResult
    """
    if optimizer not in OPTIMIZERS:
        raise InvalidArgument("optimizer", optimizer, f"expected one of {', '.join(OPTIMIZERS)}")
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise InvalidArgument("budget", budget, "expected a positive number of simulations")
    if scenario.initial_set is None:
        raise InvalidArgument("scenario", scenario.name, "declares no initial set to search")
    ev = _Evaluator(scenario, scenario.initial_set, margin, overrides, budget, threshold, stop_at_first)
    d = ev.free.size
    pop = population if population is not None else max(5, min(max(8, 3 * d), budget // 4))
    n_pop = max(pop, 5)
    restarts = 0
    cap = max(1, budget // 4 if vertex_budget is None else int(vertex_budget))
    in_population = vertices and optimizer == "differential_evolution" and 0 < 2**d <= n_pop - 1
    design = _design(optimizer, d, n_pop, vertices, in_population, cap)
    start: FloatArray | None = None
    try:
        if seeds:
            ev.evaluate_points([{**dict(overrides or {}), **dict(p)} for p in seeds])
        if d == 0:
            ev.evaluate_points(ev.points(np.zeros((1, 0))))
        if d and vertices and optimizer == "differential_evolution" and not in_population:  # the vertex stage
            V = vertex_sample(ev.bounds[:, 0], ev.bounds[:, 1], cap, seed)
            got = ev.remember(V)
            keep = np.argsort(got, kind="stable")[: max(1, (n_pop - 1) // 2)]
            start = V[np.sort(keep)]
        while d and len(ev.evaluations) < budget:
            first = restarts == 0 and vertices
            _run_optimizer(optimizer, ev, seed + 7919 * restarts, n_pop, dict(options or {}), first, start)
            restarts += 1
    except _Stop:
        pass
    if ev.error is not None:
        raise ev.error
    best = min(ev.evaluations, key=lambda e: e.margin, default=None)
    return FalsifyResult(
        evaluations=ev.evaluations,
        best_point=None if best is None else best.point,
        best_margin=math.inf if best is None else best.margin,
        first_counterexample=ev.first,
        simulations=len(ev.evaluations),
        budget=budget,
        optimizer=optimizer,
        seed=seed,
        threshold=threshold,
        rejected=ev.rejected,
        restarts=restarts,
        names=[ev.names[i] for i in ev.free],
        design=design,
    )


def vertex_sample(lo: FloatArray, hi: FloatArray, most: int, seed: int) -> FloatArray:
    """The ``2**d`` vertices of the box ``[lo, hi]`` when ``2**d <= most``, else ``most`` of them.

    The sample is seeded and holds the all-low and the all-high vertex first; the others are drawn
    without replacement.
    """
    d = lo.size
    if d == 0:
        return np.zeros((0, 0))
    if d < 63 and 2**d <= most:
        return box_vertices(lo, hi, 2**d)
    rng = np.random.default_rng(seed)
    rows = [np.zeros(d, dtype=bool), np.ones(d, dtype=bool)][: max(1, most)]
    seen = {r.tobytes() for r in rows}
    while len(rows) < most:
        bits = rng.integers(0, 2, size=d).astype(bool)
        if bits.tobytes() not in seen:
            seen.add(bits.tobytes())
            rows.append(bits)
    return np.where(np.array(rows), hi, lo)


def _design(optimizer: str, d: int, pop: int, vertices: bool, in_population: bool, cap: int) -> str:
    """:attr:`FalsifyResult.design`: what :func:`falsify` runs, in words."""
    if d == 0:
        return "no free coordinate: the one point of the set"
    opt = {
        "differential_evolution": f"differential evolution (population {pop}",
        "dual_annealing": "dual annealing (one point at a time",
        "uniform_random": f"uniform random draws (batches of {pop}",
    }[optimizer]
    n_v = 2**d if d < 63 else float("inf")
    if not vertices or optimizer != "differential_evolution":
        start = ", Latin hypercube start)" if optimizer == "differential_evolution" else ")"
        return f"no vertex stage; {opt}{start}"
    if in_population:
        return f"the {n_v} vertices of the {d}-D box in the first population of {opt}, the rest Latin hypercube)"
    k = n_v if n_v <= cap else cap
    which = f"all {k}" if k == n_v else f"{k} of the {n_v} (a seeded sample with the all-low and all-high ones)"
    start = f", Latin hypercube start holding the best {max(1, (pop - 1) // 2)} vertices)"
    return f"vertices of the {d}-D box first: {which}, as one batch; then {opt}{start}"


def _run_optimizer(
    optimizer: str,
    ev: _Evaluator,
    seed: int,
    pop: int,
    options: dict[str, Any],
    vertices: bool,
    start: FloatArray | None = None,
) -> None:
    """One optimiser run over the free coordinates (returns when it converges; _Stop ends it early).

    ``vertices``: differential evolution's first population holds the box's vertices where they fit,
    or ``start`` (the vertex stage's best, already simulated) when given.
    """
    from scipy import optimize
    from scipy.stats import qmc

    bounds = [(float(a), float(b)) for a, b in ev.bounds]
    lo, hi = ev.bounds[:, 0], ev.bounds[:, 1]
    if optimizer == "differential_evolution":
        n = max(pop, 5)
        if not vertices:
            corners = np.zeros((0, lo.size))
        elif start is not None:
            corners = start[: n - 1]
        else:
            corners = box_vertices(lo, hi, n - 1)
        init = np.vstack(
            [corners, qmc.scale(qmc.LatinHypercube(d=len(bounds), seed=seed).random(n - len(corners)), lo, hi)]
        )
        optimize.differential_evolution(
            lambda V: ev(np.asarray(V).T),
            bounds,
            init=init,
            maxiter=10_000,
            tol=0.0,
            atol=0.0,
            polish=False,
            vectorized=True,
            updating="deferred",
            rng=np.random.default_rng(seed),
            **options,
        )
    elif optimizer == "dual_annealing":
        optimize.dual_annealing(
            lambda x: float(ev(np.asarray(x)[None, :])[0]),
            bounds,
            maxfun=10_000_000,
            rng=np.random.default_rng(seed),
            **options,
        )
    else:
        rng = np.random.default_rng(seed)
        while True:
            ev(rng.uniform(lo, hi, size=(pop, len(bounds))))
