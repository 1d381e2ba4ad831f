"""Hypothesis strategies for property checks: states, times, parameters, disturbances.

Every strategy takes the objects the spec already defines (a system, a set
function, a scenario) and derives its sampling box from them, so a check needs
no hand-written bounds:

- :func:`state_box` — the box states are drawn from: the system's optional
  :meth:`~ptzcbf_bench.ControlAffineSystem.state_bounds`, else the hull of the
  scenario's initial states, padded (see :func:`derive_box`);
- :func:`states_in`, :func:`states_on_boundary`, :func:`states_near_boundary`,
  :func:`safe_states` — states in ``{h <= 0}``, exactly on ``{h = 0}`` (``|h| <= 1e-9``,
  by a 1-D root solve along the gradient or a line through the box, then polished
  to ``h == 0`` where floating point allows) and near it on either side;
- :func:`times` and :func:`times_near` — times in ``[0, horizon]`` and around a
  prescribed time ``T``: ``T - tiny``, ``T``, ``T + tiny`` and the neighbouring floats;
- :func:`scenario_params` — the scenario's swept parameter over its range;
- :func:`case_states` — a case of a scenario and a state of it (for the checks);
- :func:`disturbances` — bounded disturbances ``d(t, x)``, ``|d_i| <= bound_i``.

It also holds the Hypothesis profiles (``ci``, ``dev``, ``thorough``) that the
pytest plugin and ``ptzcbf-bench verify`` share.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from hypothesis import HealthCheck, assume
from hypothesis import settings as hyp_settings
from hypothesis import strategies as st

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.scenario import Case, Scenario
from ptzcbf_bench.model.spec import SetFunction
from ptzcbf_bench.model.system import ControlAffineSystem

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

BOUNDARY_TOL = 1e-9
"""``|h(x)|`` of every state :func:`states_on_boundary` yields."""

# -- profiles -------------------------------------------------------------------------
PROFILES: dict[str, dict[str, Any]] = {
    # deterministic and bounded: what CI runs (and `ptzcbf-bench verify` by default)
    "ci": {
        "derandomize": True,
        "max_examples": 40,
        "deadline": None,
        "print_blob": True,
        "suppress_health_check": [HealthCheck.too_slow],
    },
    # the local default: a little more, random
    "dev": {"max_examples": 80, "deadline": None},
    # a deep local check: HYPOTHESIS_PROFILE=thorough / --profile thorough
    "thorough": {"max_examples": 1000, "deadline": None, "suppress_health_check": [HealthCheck.too_slow]},
}


def register_profiles(*, replace: bool = False) -> None:
    """Register :data:`PROFILES` with Hypothesis.

    A profile of the same name that someone else registered is kept unless
    ``replace``; Hypothesis' own built-in ``ci`` (100 examples) is always replaced.
    """
    import hypothesis._settings as hyp_internal

    builtin_ci = getattr(hyp_internal, "CI", None)
    for name, kwargs in PROFILES.items():
        if not replace:
            try:
                existing = hyp_settings.get_profile(name)
            except Exception:  # hypothesis.errors.InvalidArgument: not registered yet
                existing = None
            if existing is not None and existing is not builtin_ci:
                continue
        hyp_settings.register_profile(name, **kwargs)


def profile_settings(name: str) -> hyp_settings:
    """The settings of a registered profile (ours are registered on first use)."""
    register_profiles()
    try:
        return hyp_settings.get_profile(name)
    except Exception:
        raise InvalidArgument(
            "profile", name, f"unknown Hypothesis profile; known include {sorted(PROFILES)}"
        ) from None


# -- the sampling box -----------------------------------------------------------------
@dataclass(frozen=True)
class StateBox:
    """An axis-aligned box of states, ``lower <= x <= upper`` (each (n,))."""

    lower: FloatArray
    upper: FloatArray
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        lo = np.asarray(self.lower, dtype=np.float64)
        hi = np.asarray(self.upper, dtype=np.float64)
        if lo.shape != hi.shape or lo.ndim != 1 or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise InvalidArgument("state box", (self.lower, self.upper), "expected two finite (n,) arrays")
        if np.any(lo > hi):
            raise InvalidArgument("state box", (lo.tolist(), hi.tolist()), "lower > upper")
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    @property
    def n(self) -> int:
        return int(self.lower.shape[0])

    @property
    def span(self) -> FloatArray:
        return self.upper - self.lower

    @property
    def scale(self) -> float:
        """A length scale: the box diagonal (at least 1)."""
        return max(1.0, float(np.linalg.norm(self.span)))

    def contains(self, x: FloatArray, rtol: float = 1e-12) -> bool:
        slack = rtol * (1.0 + np.abs(self.span))
        return bool(np.all(x >= self.lower - slack) and np.all(x <= self.upper + slack))

    def exit_distance(self, x: FloatArray, d: FloatArray) -> float:
        """Largest ``s >= 0`` with ``x + s d`` in the box (inf if unbounded along ``d``)."""
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            up = np.where(d > 0, (self.upper - x) / d, np.inf)
            dn = np.where(d < 0, (self.lower - x) / d, np.inf)
        return float(max(0.0, min(np.min(up), np.min(dn))))

    def to_dict(self) -> dict[str, Any]:
        return {"lower": self.lower.tolist(), "upper": self.upper.tolist(), "names": list(self.names)}


def derive_box(x0s: Sequence[FloatArray], names: tuple[str, ...] = ()) -> StateBox:
    """A box around initial states: their hull, padded per coordinate.

    Each coordinate ``i`` gets ``[lo_i - p_i, hi_i + p_i]`` with
    ``p_i = max(hi_i - lo_i, |(lo_i + hi_i)/2|, 1)``, clipped at 0 when every
    ``x0_i`` has one strict sign (speeds and gaps stay non-negative). For the seed's ACC
    (``v_f0`` in 14..30, ``v_l0 = 10``, ``D0 = 150``) this gives
    ``[0, 52] x [0, 20] x [0, 300]``, which contains the boundary ``D = tau_d v_f``.
    """
    X = np.atleast_2d(np.asarray(x0s, dtype=np.float64))
    lo, hi = X.min(axis=0), X.max(axis=0)
    pad = np.maximum.reduce([hi - lo, np.abs(0.5 * (lo + hi)), np.ones_like(lo)])
    lower, upper = lo - pad, hi + pad
    lower = np.where(lo > 0, np.maximum(lower, 0.0), lower)
    upper = np.where(hi < 0, np.minimum(upper, 0.0), upper)
    return StateBox(lower, upper, names)


def state_box(system: ControlAffineSystem, cases: Sequence[Case] | None = None) -> StateBox:
    """The sampling box: ``system.state_bounds()`` if given, else :func:`derive_box` of the cases' x0."""
    hook = getattr(system, "state_bounds", None)
    bounds = hook() if callable(hook) else None
    if bounds is not None:
        lo, hi = bounds
        return StateBox(np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64), system.state_names)
    if not cases:
        raise InvalidArgument("cases", cases, f"system {system.name!r} has no state_bounds(); give cases with x0")
    return derive_box([c.x0 for c in cases], system.state_names)


# -- boundary projection --------------------------------------------------------------
def _h(fn: SetFunction, x: FloatArray) -> float:
    return float(fn.value(x))


def _line_root(fn: SetFunction, x: FloatArray, d: FloatArray, s_max: float) -> float | None:
    """Smallest-|s| root of ``h(x + s d)`` with ``|s| <= s_max`` (a bracket, then brentq)."""
    from scipy.optimize import brentq

    h0 = _h(fn, x)
    if h0 == 0.0:
        return 0.0
    if not (s_max > 0 and math.isfinite(h0)):
        return None
    best: float | None = None
    for sign in (1.0, -1.0):
        prev_s, prev_h = 0.0, h0
        for i in range(31):  # a geometric grid s_max 2^-30 .. s_max, then brentq in the bracket
            s = s_max * 2.0 ** (i - 30)
            if not s > prev_s:
                continue
            hs = _h(fn, x + sign * s * d)
            if not math.isfinite(hs):
                break
            if hs == 0.0 or (hs > 0) != (prev_h > 0):
                if hs == 0.0:
                    root = s
                else:
                    root = brentq(
                        lambda r, sg=sign: _h(fn, x + sg * r * d), prev_s, s, xtol=1e-15, rtol=1e-15, maxiter=200
                    )
                if best is None or root < abs(best):
                    best = sign * root
                break
            prev_s, prev_h = s, hs
    return best


def _polish(fn: SetFunction, x: FloatArray, tol: float) -> FloatArray | None:
    """Walk the coordinate with the largest gradient by single floats towards ``h == 0``."""
    g = np.asarray(fn.grad(x), dtype=np.float64)
    best, best_h = x.copy(), abs(_h(fn, x))
    if best_h == 0.0:
        return best
    order = np.argsort(-np.abs(g))
    for j in order[: min(2, len(order))]:
        if g[j] == 0:
            continue
        y = best.copy()
        for _ in range(64):
            h = _h(fn, y)
            if h == 0.0:
                return y
            if abs(h) < best_h:
                best, best_h = y.copy(), abs(h)
            toward = -math.inf if (h > 0) == (g[j] > 0) else math.inf
            y[j] = math.nextafter(y[j], toward)
            h_new = _h(fn, y)
            if h_new != 0.0 and (h_new > 0) != (h > 0):  # stepped over zero: keep the smaller side
                if abs(h_new) < best_h:
                    best, best_h = y.copy(), abs(h_new)
                break
    return best if best_h <= tol else None


def boundary_point(
    fn: SetFunction,
    x: FloatArray,
    *,
    direction: FloatArray | None = None,
    box: StateBox | None = None,
    tol: float = BOUNDARY_TOL,
) -> FloatArray | None:
    """A point with ``|h| <= tol`` on the line through ``x`` (``h == 0`` where floats allow).

    Parameters
    ----------
    fn : SetFunction
    x : ndarray, shape (n,)
    direction : ndarray, shape (n,), optional
        Line direction; default the gradient at ``x`` (projection along the gradient).
    box : StateBox, optional
        Look for the root inside the box first (along ``direction``, then the
        gradient, then each coordinate axis); fall back to the gradient line.
    tol : float
        Largest accepted ``|h|``.

    Returns
    -------
    ndarray (n,) or None
        None when no root was found or it could not be polished to ``tol``.
    """
    x = np.asarray(x, dtype=np.float64)
    g = np.asarray(fn.grad(x), dtype=np.float64)
    gn = float(np.linalg.norm(g))
    lines: list[FloatArray] = []
    if direction is not None and np.linalg.norm(direction) > 0:
        lines.append(np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction))
    if gn > 0:
        lines.append(g / gn)
    if box is not None:
        lines.extend(np.eye(x.shape[0])[np.argsort(-np.abs(g))])
    scale = box.scale if box is not None else max(1.0, float(np.linalg.norm(x)))
    fallback: FloatArray | None = None
    for d in lines:
        s_max = max(box.exit_distance(x, d), box.exit_distance(x, -d)) if box is not None else 1e3 * scale
        s = _line_root(fn, x, d, s_max)
        if s is None:
            continue
        y = _polish(fn, x + s * d, tol)
        if y is None:
            continue
        if box is None or box.contains(y, rtol=1e-9):
            return y
        if fallback is None:
            fallback = y
    if fallback is None and gn > 0:  # the gradient line without the box limit
        s = _line_root(fn, x, g / gn, 1e3 * scale)
        if s is not None:
            fallback = _polish(fn, x + s * g / gn, tol)
    return fallback


# -- state strategies -----------------------------------------------------------------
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


# -- times ----------------------------------------------------------------------------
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


# -- scenario parameters --------------------------------------------------------------
def scenario_params(
    scenario: Scenario, bounds: Mapping[str, tuple[float, float]] | None = None
) -> st.SearchStrategy[dict[str, float]]:
    """Overrides of the scenario's parameters: its sweep over its range, plus ``bounds``.

    The swept parameter takes one of the scenario's own values or any float
    between the smallest and largest (shrinking towards the first listed value);
    a scenario without a sweep gives ``{}`` (its one case).
    """
    parts: dict[str, st.SearchStrategy[float]] = {}
    if scenario.sweep is not None and scenario.sweep_values:
        vals = [float(v) for v in scenario.sweep_values]
        lo, hi = min(vals), max(vals)
        parts[scenario.sweep] = (
            st.sampled_from(vals) if lo == hi else st.one_of(st.sampled_from(vals), st.floats(lo, hi))
        )
    for key, (lo, hi) in (bounds or {}).items():
        if key not in scenario.defaults:
            raise InvalidArgument(key, (lo, hi), f"not a parameter of scenario {scenario.name!r}")
        parts[key] = st.floats(float(lo), float(hi), allow_nan=False)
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
    """
    overrides = draw(scenario_params(scenario))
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


# -- disturbances ---------------------------------------------------------------------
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
