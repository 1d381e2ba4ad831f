"""Hypothesis strategies for property checks: states, times, parameters, disturbances.

Every strategy derives its sampling box from the objects the spec defines (a system, a set function,
a scenario), so a check needs no hand-written bounds. Re-exports :mod:`ptzcbf_bench.verify.boxes`
(the box, the boundary projection) and :mod:`ptzcbf_bench.verify.profiles` (the Hypothesis profiles).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.scenario import Case, Scenario
from ptzcbf_bench.model.spec import SetFunction
from ptzcbf_bench.verify.boxes import BOUNDARY_TOL, StateBox, boundary_point, derive_box, state_box
from ptzcbf_bench.verify.profiles import PROFILES, profile_settings, register_profiles

__all__ = [
    "BOUNDARY_TOL",
    "PROFILES",
    "BoundedDisturbance",
    "StateBox",
    "boundary_point",
    "case_states",
    "derive_box",
    "disturbances",
    "profile_settings",
    "register_profiles",
    "safe_states",
    "scenario_params",
    "state_box",
    "states_in",
    "states_near_boundary",
    "states_on_boundary",
    "times",
    "times_near",
    "unit_vectors",
]


def _h(fn: SetFunction, x: FloatArray) -> float:
    return float(fn.value(x))


def box_states(box: StateBox) -> st.SearchStrategy[FloatArray]:
    """Uniform-ish floats in the box (shrinking towards ``lower``)."""
    coords = [
        st.floats(float(lo), float(hi), allow_nan=False, allow_infinity=False) for lo, hi in zip(box.lower, box.upper)
    ]
    return st.tuples(*coords).map(lambda t: np.array(t, dtype=np.float64))


def unit_vectors(n: int) -> st.SearchStrategy[FloatArray]:
    """Unit vectors in R^n."""
    comp = st.floats(-1.0, 1.0, allow_nan=False)

    def norm(t: tuple[float, ...]) -> FloatArray:
        v = np.array(t, dtype=np.float64)
        return v / np.linalg.norm(v)

    return st.tuples(*[comp] * n).filter(lambda t: float(np.linalg.norm(t)) > 1e-3).map(norm)


@st.composite
def states_on_boundary(draw: Any, fn: SetFunction, box: StateBox, tol: float = BOUNDARY_TOL) -> FloatArray:
    """States with ``|h(x)| <= tol`` (mostly ``h == 0`` exactly), found from box states."""
    x = draw(box_states(box))
    d = draw(unit_vectors(box.n))
    y = boundary_point(fn, x, direction=d, box=box, tol=tol)
    assume(y is not None)
    assert y is not None
    return y


@st.composite
def states_near_boundary(
    draw: Any, fn: SetFunction, box: StateBox, side: str = "both", max_rel: float = 1e-2
) -> FloatArray:
    """States at distance ``10^-9 .. max_rel`` (times the box scale) from ``{h = 0}``.

    ``side``: ``"inside"`` (``h < 0``), ``"outside"`` (``h > 0``) or ``"both"``.
    """
    if side not in ("inside", "outside", "both"):
        raise InvalidArgument("side", side, "expected 'inside', 'outside' or 'both'")
    y = draw(states_on_boundary(fn, box))
    expo = draw(st.floats(-9.0, math.log10(max_rel)))
    sign = {"inside": -1.0, "outside": 1.0}.get(side) or draw(st.sampled_from([-1.0, 1.0]))
    g = np.asarray(fn.grad(y), dtype=np.float64)
    gn = float(np.linalg.norm(g))
    assume(gn > 0)
    x = y + sign * (10.0**expo) * box.scale * g / gn
    h = _h(fn, x)
    assume((h < 0) if sign < 0 else (h > 0))
    return x


@st.composite
def states_in(draw: Any, fn: SetFunction, box: StateBox, strict: bool = False) -> FloatArray:
    """States with ``h(x) <= 0`` (``< 0`` if ``strict``): box states, else moved inside.

    A box state outside the set is moved to the boundary along the gradient and
    then a drawn depth inside.
    """
    x = draw(box_states(box))
    h = _h(fn, x)
    if h < 0 or (h == 0 and not strict):
        return x
    y = boundary_point(fn, x, box=box)
    assume(y is not None)
    assert y is not None
    g = np.asarray(fn.grad(y), dtype=np.float64)
    gn = float(np.linalg.norm(g))
    assume(gn > 0)
    depth = draw(st.floats(1e-6, 0.5)) * box.scale
    x = y - depth * g / gn
    h = _h(fn, x)
    assume(h < 0 or (h == 0 and not strict))
    return x


def safe_states(fn: SetFunction, box: StateBox, *, include_outside: bool = False) -> st.SearchStrategy[FloatArray]:
    """Mixture: inside ``{h <= 0}``, just inside, exactly on the boundary (and, optionally, outside)."""
    parts = [states_in(fn, box), states_near_boundary(fn, box, side="inside"), states_on_boundary(fn, box)]
    if include_outside:
        parts += [states_near_boundary(fn, box, side="outside"), box_states(box)]
    return st.one_of(*parts)


def times_near(T: float, *, tiny_min: float = 1e-12, tiny_max: float = 1e-2) -> st.SearchStrategy[float]:
    """Times around ``T``: exactly ``T``, its neighbouring floats, and ``T -/+ tiny``.

    ``tiny`` is log-uniform in ``[tiny_min, tiny_max] * T``; times stay ``>= 0``.
    """
    T = float(T)
    tiny = st.floats(math.log10(tiny_min), math.log10(tiny_max)).map(lambda e: (10.0**e) * T)
    return st.one_of(
        st.just(T),
        st.just(math.nextafter(T, -math.inf)),
        st.just(math.nextafter(T, math.inf)),
        tiny.map(lambda d: max(0.0, T - d)),
        tiny.map(lambda d: T + d),
    )


def times(T: float, horizon: float, *, near_T: bool = True) -> st.SearchStrategy[float]:
    """Times in ``[0, horizon]`` and (``near_T``) around the prescribed time ``T``."""
    base = st.floats(0.0, float(max(horizon, T)), allow_nan=False)
    return st.one_of(base, times_near(T)) if near_T else base


def scenario_params(
    scenario: Scenario, bounds: Mapping[str, tuple[float, float]] | None = None
) -> st.SearchStrategy[dict[str, Any]]:
    """Overrides of a scenario's runs: its initial set (or its sweep's range), plus ``bounds``.

    With :attr:`Scenario.initial_set` declared, a draw is either one of the swept grid's
    values (``{sweep: v}``: the scenario's own cases, kept as explicit examples) or a point
    of the whole set: ``{"x0": (n floats), <param>: value ...}`` with the box states and the
    parameter ranges drawn and the point filtered to the set (rows, ``h_s(x0) <= 0``).
    Without a declared set: the swept parameter takes one of the scenario's own values or
    any float between the smallest and largest (shrinking towards the first listed value);
    a scenario without a sweep gives ``{}`` (its one case). ``bounds`` adds parameter
    ranges either way (keys must be parameters of the scenario).
    """
    vals = [float(v) for v in scenario.sweep_values] if scenario.sweep is not None else []
    extra = _bound_strategies(scenario, bounds)
    if scenario.initial_set is None:
        return _sweep_params(scenario, bounds)
    iset = scenario.initial_set
    _, box = iset.space(scenario)
    coords = st.tuples(*[st.just(float(a)) if a == b else st.floats(float(a), float(b)) for a, b in box])

    def to_point(values: tuple[float, ...]) -> dict[str, Any]:
        return iset.points(scenario, [values])[0]

    drawn = _with_extra(coords.map(to_point).filter(lambda p: bool(iset.contains(scenario, [p])[0])), extra)
    if not vals:
        return drawn
    return st.one_of(_with_extra(st.sampled_from([{str(scenario.sweep): v} for v in vals]), extra), drawn)


def _bound_strategies(
    scenario: Scenario, bounds: Mapping[str, tuple[float, float]] | None
) -> dict[str, st.SearchStrategy[float]]:
    """A float strategy per parameter range of ``bounds`` (keys must be parameters of ``scenario``)."""
    out: dict[str, st.SearchStrategy[float]] = {}
    for key, (lo, hi) in (bounds or {}).items():
        if key not in scenario.defaults:
            raise InvalidArgument(key, (lo, hi), f"not a parameter of scenario {scenario.name!r}")
        out[key] = st.floats(float(lo), float(hi), allow_nan=False)
    return out


def _with_extra(
    base: st.SearchStrategy[dict[str, Any]], extra: dict[str, st.SearchStrategy[float]]
) -> st.SearchStrategy[dict[str, Any]]:
    """``base``'s dictionaries with the ``extra`` parameters drawn into them."""
    if not extra:
        return base
    return st.tuples(base, st.fixed_dictionaries(extra)).map(lambda pe: {**pe[0], **pe[1]})


def _sweep_params(
    scenario: Scenario, bounds: Mapping[str, tuple[float, float]] | None = None
) -> st.SearchStrategy[dict[str, Any]]:
    """The swept parameter over its range (its values or any float between), plus ``bounds``."""
    parts: dict[str, st.SearchStrategy[float]] = {}
    if scenario.sweep is not None and scenario.sweep_values:
        vals = [float(v) for v in scenario.sweep_values]
        lo, hi = min(vals), max(vals)
        parts[scenario.sweep] = (
            st.sampled_from(vals) if lo == hi else st.one_of(st.sampled_from(vals), st.floats(lo, hi))
        )
    parts.update(_bound_strategies(scenario, bounds))
    return st.fixed_dictionaries(parts) if parts else st.just({})


@st.composite
def case_states(
    draw: Any,
    scenario: Scenario,
    *,
    where: str = "safe",
    case_of: Callable[[dict[str, float]], Case] | None = None,
    box: StateBox | None = None,
    with_time: bool = True,
) -> tuple[dict[str, float], FloatArray, float]:
    """``(overrides, x, t)``: a case of the scenario, a state of it and a time.

    ``where``: ``"safe"`` (:func:`safe_states` of ``h_s``), ``"interior"`` (``h_s < 0``),
    ``"boundary"`` (``h_s = 0``), ``"anywhere"`` (safe states, near-outside and the box).
    The case is chosen by the swept parameter over its range (never an ``x0`` override:
    the state is drawn here).
    """
    overrides = draw(_sweep_params(scenario))
    case = case_of(overrides) if case_of is not None else scenario.cases(overrides)[0]
    b = box or state_box(case.system, [case])
    fn = case.spec.safe
    if where == "safe":
        x = draw(safe_states(fn, b))
    elif where == "interior":
        x = draw(states_in(fn, b, strict=True))
    elif where == "boundary":
        x = draw(states_on_boundary(fn, b))
    elif where == "anywhere":
        x = draw(safe_states(fn, b, include_outside=True))
    else:
        raise InvalidArgument("where", where, "expected 'safe', 'interior', 'boundary' or 'anywhere'")
    t = draw(times(case.spec.T, case.horizon)) if with_time else 0.0
    return overrides, x, t


@dataclass(frozen=True)
class BoundedDisturbance:
    """``d(t, x) = amplitude * sin(omega t + phase)`` (``omega = 0``: constant ``amplitude sin(phase)``)."""

    amplitude: tuple[float, ...]
    omega: float = 0.0
    phase: float = math.pi / 2

    def __call__(self, t: float, x: FloatArray) -> FloatArray:
        a = np.asarray(self.amplitude, dtype=np.float64)
        return np.broadcast_to(a * math.sin(self.omega * t + self.phase), np.shape(x)).copy()

    def bound(self) -> FloatArray:
        return np.abs(np.asarray(self.amplitude, dtype=np.float64))


def disturbances(
    bound: Sequence[float] | FloatArray, *, max_omega: float = 10.0
) -> st.SearchStrategy[BoundedDisturbance]:
    """Disturbances with ``|d_i(t, x)| <= bound_i``: constant or sinusoidal in time.

    ``bound`` (n,): per-state bound (0 where the plant is not disturbed).
    """
    b = np.asarray(bound, dtype=np.float64)
    if b.ndim != 1 or np.any(b < 0) or not np.all(np.isfinite(b)):
        raise InvalidArgument("bound", bound, "expected finite non-negative per-state bounds, shape (n,)")
    amp = st.tuples(*[st.floats(-float(v), float(v)) if v > 0 else st.just(0.0) for v in b])
    const = amp.map(lambda a: BoundedDisturbance(tuple(a)))
    wave = st.builds(BoundedDisturbance, amp, st.floats(0.0, float(max_omega)), st.floats(0.0, 2 * math.pi))
    return st.one_of(const, wave)
