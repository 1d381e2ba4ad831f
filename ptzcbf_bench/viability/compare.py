"""Methods graded on the same ground: how much of the viable initial set each keeps safe.

Per method x scenario: starts drawn uniformly from the initial set, kept where the viability kernel labels
them ``avoidable``, run as one batch (the exact ``gi`` solver); reported: the share kept safe
(``max_t h_s <= tol``) with its Clopper-Pearson interval, and the share of runs with rejected QP answers.
Starts where safety is impossible are not in the sample, so they grade no method down.

With ``cost=True`` each method also runs the same starts without its safety row (:func:`without_safety`)
and the price of safety is ``J = integral_0^H max(h_g, 0) dt`` (left Riemann sum over ``t_k = k dt``):
``cost_ratio`` is the median over starts of ``J / J(without safety row)``, ``goal_time_ratio`` the median
ratio of the times to enter ``h_g <= 0.01`` (+inf for a start that enters only without the safety row).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.viability.kernel import AVOIDABLE, UNAVOIDABLE, UNDECIDED, ViabilitySettings, kernel_for_case

if TYPE_CHECKING:
    from ptzcbf_bench.model.method import Method

__all__ = [
    "NO_SAFETY_SUFFIX",
    "SEED_METHODS",
    "clopper_pearson",
    "compare_methods",
    "format_table",
    "h_g_integral",
    "safety_rows",
    "without_safety",
]

log = logging.getLogger(__name__)

MAX_LISTED = 200
"""At most this many unsafe starts are listed per method (``unsafe_starts``, for the slice's overlay)."""

SEED_METHODS = ("pt_zcbf", "clf_cbf", "fxt_clf_cbf", "ft_cbf")
"""The seed study's four methods (the default of ``ptzcbf-bench viability --compare``)."""


NO_SAFETY_SUFFIX = "_no_safety"
"""The registry name of :func:`without_safety`'s wrapper: the method's name and this suffix."""


def safety_rows(method: Any) -> tuple[str, ...]:
    """The rows of a built method that encode safety: declared ``CBF`` / ``HOCBF`` on ``h_s``, else ``safety``.

    Parameters
    ----------
    method : Method
        A built method (its ``row_names`` and :meth:`~ptzcbf_bench.model.method.Method.row_meanings`).

    Returns
    -------
    tuple of str
        Row names (empty when the method declares no safety row and has no row named ``safety``).
    """
    from ptzcbf_bench.model.rows import CBF, HOCBF, Switched, resolve_function

    rows: list[str] = []
    meanings = method.row_meanings()
    if meanings is not None and not isinstance(meanings, Switched):
        for name, row in meanings.items():
            if isinstance(row, CBF | HOCBF) and name in method.row_names:
                try:
                    fn = resolve_function(method.spec, row.function)
                except InvalidArgument:
                    continue
                if fn is method.spec.safe:
                    rows.append(name)
    if not rows and "safety" in method.row_names:
        rows.append("safety")
    return tuple(rows)


def without_safety(method_cls: type[Method], rows: Sequence[str] | None = None) -> type[Method]:
    """A subclass of ``method_cls`` whose safety rows are switched off (``b = +inf``) at every step.

    Parameters
    ----------
    method_cls : type
        A :class:`~ptzcbf_bench.model.method.Method` subclass.
    rows : sequence of str, optional
        The rows to drop (default: :func:`safety_rows` of each built instance).

    Returns
    -------
    type
        A method class named ``<name>`` + :data:`NO_SAFETY_SUFFIX`, with the same parameters, rows and
        cost; building it raises :class:`InvalidArgument` when there is no safety row to drop.
    """
    chosen = None if rows is None else tuple(rows)

    class NoSafety(method_cls):  # type: ignore[valid-type,misc]  # a class made at run time
        name = f"{method_cls.name}{NO_SAFETY_SUFFIX}"

        def __init__(self, *args: Any, **kwargs: Any) -> None:
            super().__init__(*args, **kwargs)
            dropped = chosen if chosen is not None else safety_rows(self)
            unknown = [r for r in dropped if r not in self.row_names]
            if not dropped or unknown:
                raise InvalidArgument(
                    "method", method_cls.name, f"no safety row to drop (rows {', '.join(self.row_names)})"
                )
            self.dropped_rows = tuple(dropped)
            self._dropped = np.array([self.row_names.index(r) for r in dropped], dtype=np.int64)

        def _build(self, x: Any, t: Any) -> tuple[Any, Any, Any]:
            q, A, b = super()._build(x, t)
            b = np.array(b, dtype=np.float64, copy=True)
            b[..., self._dropped] = np.inf
            return q, A, b

    NoSafety.__name__ = NoSafety.__qualname__ = f"NoSafety_{method_cls.__name__}"
    NoSafety.__doc__ = f"``{method_cls.name}`` with its safety row(s) switched off (b = +inf): a cost baseline."
    return NoSafety


def h_g_integral(trajectory: Any, spec: Any, dt: float) -> float:
    """``sum_k max(h_g(x_k), 0) dt`` over the samples but the last (h_g's record, else ``spec.goal``; units h_g s)."""
    hg = trajectory.records.get("h_g") if isinstance(getattr(trajectory, "records", None), dict) else None
    if hg is None:
        hg = spec.goal.value(np.asarray(trajectory.x, dtype=np.float64))
    hg = np.asarray(hg, dtype=np.float64).reshape(-1)[:-1]
    hg = hg[np.isfinite(hg)]
    return float(np.sum(np.maximum(hg, 0.0)) * dt)


def clopper_pearson(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """The two-sided Clopper-Pearson interval of a binomial share ``k / n`` at ``level``."""
    from scipy.stats import beta

    if n <= 0:
        return (float("nan"), float("nan"))
    a = 1.0 - level
    lo = 0.0 if k == 0 else float(beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a / 2, k + 1, n - k))
    return lo, hi


def _draws(scenario: Any, overrides: Mapping[str, Any], samples: int, seed: int) -> list[dict[str, Any]]:
    """``samples`` starts from the scenario's initial set (its own cases when it declares none)."""
    if scenario.initial_set is None:
        return [{"x0": tuple(float(v) for v in c.x0)} for c in scenario.cases(dict(overrides))]
    return scenario.sample_initial(np.random.default_rng(seed), samples, dict(overrides))


def _batch_args(points: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """``x0_sweep`` and/or ``param_sweep`` for the batch (a set moving both x0 and parameters is refused)."""
    X0 = np.array([p["x0"] for p in points], dtype=np.float64)
    params = sorted({k for p in points for k in p if k != "x0"})
    moving = [k for k in params if len({p.get(k) for p in points}) > 1]
    x0_moves = bool(len(X0) > 1 and np.ptp(X0, axis=0).max() > 0)
    if moving and x0_moves:
        raise InvalidArgument("initial_set", moving, "a batch sweeps x0 or scenario parameters, not both at once")
    if moving:
        return {"param_sweep": {k: np.array([p[k] for p in points], dtype=np.float64) for k in moving}}
    return {"x0_sweep": X0}


def compare_methods(
    scenario_name: str,
    methods: Sequence[str] = SEED_METHODS,
    *,
    overrides: Mapping[str, Any] | None = None,
    samples: int = 200,
    seed: int = 0,
    tol: float = 1e-6,
    settings: ViabilitySettings | None = None,
    box: Mapping[str, tuple[float, float]] | None = None,
    reg: Any = None,
    progress: Callable[[str], None] | None = None,
    cost: bool = False,
    engine: str = "auto",
) -> dict[str, Any]:
    """Each method's share of viable starts kept safe on ``scenario_name`` (see the module's docstring).

    Parameters
    ----------
    scenario_name : str
        A registered scenario.
    methods : sequence of str
        Registry names; a method that cannot be built for the scenario gets ``not_applicable``.
    overrides : mapping, optional
        Scenario parameters (as ``--set``).
    samples : int
        Starts drawn from the initial set (before keeping the avoidable ones).
    seed : int
        The draw's seed.
    tol : float
        ``max_t h_s <= tol`` is kept safe (units of h_s).
    settings, box
        The kernel's (:func:`~ptzcbf_bench.viability.kernel_for_case`; computed if not cached).
    progress : callable, optional
        Called with a line of text after each stage.
    cost : bool
        Also report the conservativeness cost (``cost`` per method; about twice the simulation time).
    engine : str
        The batch engine (:func:`~ptzcbf_bench.engine.batch.simulate_batch`): ``"auto"`` (compiled where it
        applies) or ``"numpy"`` (no compilation: cheaper for a few hundred starts).

    Returns
    -------
    dict
        ``scenario``, ``kernel`` (key, share of S_s viable), ``starts`` (drawn, per label), ``methods``: per method
        ``viable_starts``, ``kept_safe``, ``share_kept_safe``, ``ci95``, ``share_failed_steps``, ``share_unsafe``,
        ``worst_max_h_s`` and ``median_max_h_s`` (units of h_s), ``unsafe_starts`` (at most :data:`MAX_LISTED`),
        ``engine``, ``wall_s`` and, with ``cost``, ``cost``: ``safety_rows``, ``h_g_integral`` and
        ``h_g_integral_without`` (medians), ``cost_ratio``, ``cost_ratio_of_sums``, ``goal_reached`` and
        ``goal_reached_without`` (shares entering ``h_g <= 0.01``), ``goal_time_s``, ``goal_time_without_s``
        (medians over the starts that enter), ``goal_time_ratio``; or ``{"not_applicable": why}``.
    """
    from ptzcbf_bench.model.registry import registry

    reg = reg or registry()
    scenario = reg.scenario(scenario_name)
    overrides = dict(overrides or {})
    case = scenario.cases(overrides)[0]
    kernel = kernel_for_case(case, settings, box=box)
    assert kernel is not None
    points = _draws(scenario, overrides, samples, seed)
    labels = kernel.labels(np.array([p["x0"] for p in points], dtype=np.float64))
    viable = [p for p, lab in zip(points, labels) if lab == AVOIDABLE]
    out: dict[str, Any] = {
        "scenario": scenario_name,
        "kernel": {"key": kernel.key, "share_of_safe_set": kernel.viable_share()},
        "starts": {
            "drawn": len(points),
            AVOIDABLE: len(viable),
            UNDECIDED: int(np.sum(labels == UNDECIDED)),
            UNAVOIDABLE: int(np.sum(labels == UNAVOIDABLE)),
            "seed": seed,
        },
        "tol": tol,
        "methods": {},
    }
    if progress:
        progress(f"{scenario_name}: {len(viable)} of {len(points)} starts avoidable (viable with margin)")
    if not viable:
        return out
    study = _Study(scenario_name, overrides, reg, _batch_args(viable), engine)
    for name in methods:
        t0 = time.perf_counter()
        try:
            frame, J = study.run(name, keep=cost)
        except InvalidArgument as exc:
            out["methods"][name] = {"not_applicable": str(exc)}
            continue
        n = len(frame)
        safe = np.asarray(frame["max_h_s"], dtype=np.float64) <= tol
        k = int(safe.sum())
        out["methods"][name] = {
            "viable_starts": n,
            "kept_safe": k,
            "share_kept_safe": k / n,
            "ci95": list(clopper_pearson(k, n)),
            "share_failed_steps": float(np.mean(np.asarray(frame["n_failures"]) > 0)),
            "share_unsafe": 1.0 - k / n,
            "worst_max_h_s": float(np.max(frame["max_h_s"])),
            "median_max_h_s": float(np.median(frame["max_h_s"])),
            "unsafe_starts": [list(map(float, p["x0"])) for p, ok in zip(viable, safe) if not ok][:MAX_LISTED],
            "engine": str(frame.attrs.get("engine", "")),
        }
        if cost:
            out["methods"][name]["cost"] = study.cost(name, frame, J)
        out["methods"][name]["wall_s"] = round(time.perf_counter() - t0, 2)
        if progress:
            progress(f"{scenario_name} / {name}: {k}/{n} viable starts kept safe ({time.perf_counter() - t0:.1f} s)")
    return out


def _median(values: np.ndarray) -> float:
    finite = values[np.isfinite(values)]
    return float(np.median(finite)) if finite.size else float("nan")


@dataclass(frozen=True)
class _Study:
    """One scenario's viable starts (``batch``: the batch's sweep arguments), run method by method."""

    scenario_name: str
    overrides: Mapping[str, Any]
    reg: Any
    batch: Mapping[str, Any]
    engine: str

    def run(self, name: str, *, keep: bool) -> tuple[Any, np.ndarray | None]:
        """One method's batch over the starts: its metrics frame and (``keep``) each start's ``h_g`` integral."""
        from ptzcbf_bench.engine.batch import run_scenario_batch
        from ptzcbf_bench.engine.batch.scenario import prepare_scenario_batch

        where = (self.scenario_name, name, self.overrides)
        if not keep:
            return run_scenario_batch(*where, reg=self.reg, engine=self.engine, **self.batch), None
        setup = prepare_scenario_batch(*where, reg=self.reg, **self.batch)
        B = len(setup.X0)
        res = setup.run(keep=np.arange(B), engine=self.engine)
        frame = res.metrics
        for key in ("engine", "path", "wall_s"):
            if key in res.meta:
                frame.attrs[key] = res.meta[key]
        J = np.array([h_g_integral(res.kept[i], setup.method.spec, setup.dt) for i in range(B)])
        return frame, J

    def cost(self, name: str, frame: Any, J: np.ndarray | None) -> dict[str, Any]:
        """The conservativeness cost of ``name``'s safety row: the same starts run by :func:`without_safety`."""
        assert J is not None
        reg = self.reg
        wrapper = without_safety(reg.method(name))
        taken = reg.entries("methods")
        previous = next((e for e in taken if e.name == wrapper.name), None)  # a user's own registration, restored
        reg.register("methods", wrapper.name, wrapper, source="ptzcbf_bench.viability.compare", replace=True)
        try:
            bare, J0 = self.run(wrapper.name, keep=True)
        except InvalidArgument as exc:
            return {"not_applicable": str(exc)}
        finally:
            reg.unregister("methods", wrapper.name)
            if previous is not None:
                reg.register("methods", previous.name, previous.obj, source=previous.source, replace=True)
        assert J0 is not None
        rows = safety_rows(self.built(name))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(J0 > 0, J / J0, np.where(J > 0, np.inf, 1.0))
        te = np.asarray(frame["goal_entry_time_s"], dtype=np.float64)
        te0 = np.asarray(bare["goal_entry_time_s"], dtype=np.float64)
        both = np.isfinite(te0) & (te0 > 0)  # a start that enters the band without safety (never: +inf with it)
        t_ratio = np.where(np.isfinite(te[both]), te[both], np.inf) / te0[both]
        return {
            "safety_rows": list(rows),
            "definition": "J = integral_0^H max(h_g, 0) dt; "
            "cost_ratio = median over starts of J / J(without safety row)",
            "h_g_integral": _median(J),
            "h_g_integral_without": _median(J0),
            "cost_ratio": float(np.median(ratio)),
            "cost_ratio_of_sums": float(J.sum() / J0.sum()) if J0.sum() > 0 else float("nan"),
            "goal_reached": float(np.mean(np.isfinite(te))),
            "goal_reached_without": float(np.mean(np.isfinite(te0))),
            "goal_time_s": _median(te),
            "goal_time_without_s": _median(te0),
            "goal_time_ratio": float(np.median(t_ratio)) if t_ratio.size else float("nan"),
            "max_h_s_without": float(np.max(bare["max_h_s"])),
        }

    def built(self, name: str) -> Any:
        """``name`` built on the scenario's first case (with the scenario's parameters for it)."""
        case = self.reg.scenario(self.scenario_name).cases(dict(self.overrides))[0]
        cls = self.reg.method(name)
        params = {k: v for k, v in case.params_for(cls).items() if k in getattr(cls, "defaults", {})}
        return cls(case.system, case.spec, **params)


def format_table(results: Sequence[Mapping[str, Any]]) -> str:
    """A Markdown table of :func:`compare_methods` results (one row per scenario x method; cost columns with cost)."""
    costs = any("cost" in m for res in results for m in res["methods"].values())
    head = (
        "| scenario | method | viable starts | kept safe | share kept safe (95 % CI) | max h_s: median, worst | "
        "runs with rejected QP answers | S_s viable |"
    )
    rule = "|---|---|---|---|---|---|---|---|"
    if costs:
        head += " cost ratio (h_g integral, vs no safety row) | time-to-goal ratio |"
        rule += "---|---|"
    rows = [head + "\n" + rule]
    for res in results:
        share = res["kernel"]["share_of_safe_set"]["viable"]
        for name, m in res["methods"].items():
            if "not_applicable" in m:
                rows.append(f"| {res['scenario']} | {name} | not applicable | | | | | {share:.1%} |" + " | |" * costs)
                continue
            lo, hi = m["ci95"]
            line = (
                f"| {res['scenario']} | {name} | {m['viable_starts']} | {m['kept_safe']} | "
                f"{m['share_kept_safe']:.1%} ({lo:.1%} .. {hi:.1%}) | {m['median_max_h_s']:.3g}, "
                f"{m['worst_max_h_s']:.3g} | {m['share_failed_steps']:.1%} | {share:.1%} |"
            )
            if costs:
                c = m.get("cost") or {}
                line += (
                    " not applicable | |"
                    if "not_applicable" in c or not c
                    else f" {c['cost_ratio']:.3g} | {c['goal_time_ratio']:.3g} |"
                )
            rows.append(line)
    return "\n".join(rows)
