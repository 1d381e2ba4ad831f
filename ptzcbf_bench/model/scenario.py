"""Scenarios: data plus a factory; ``defaults`` are what ``--set KEY=VALUE`` may change, the factory
turns one full parameter set into a :class:`Case` (system, spec, method parameters, x0, dt, horizon).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.spec import Spec
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = [
    "Case",
    "InitialSet",
    "Scenario",
    "method_lineage",
    "number_param",
    "parse_options",
    "parse_set",
]

Disturbance = Callable[[float, FloatArray], FloatArray]
ParamValue = float | None


@dataclass
class Case:
    """One closed-loop run's full setup.

    Attributes
    ----------
    x0 : ndarray, shape (n,)
    dt, horizon : float
        Step and horizon, seconds; the run has ``round(horizon/dt)`` steps.
    disturbance : callable or None
        ``d(t, x)`` (n,) added to the plant only (the controller does not know it).
    method_params : dict
        Per method name (``"pt_zcbf"``) the parameters this scenario sets; the
        key ``"*"`` holds those shared by every method (e.g. the input weight).
    validity : dict of str to (float, float)
        Per state name, the closed interval where the model is valid (the scenario's
        :attr:`Scenario.validity`); empty when the scenario declares none.
    """

    scenario: str
    label: str
    params: dict[str, ParamValue]
    system: ControlAffineSystem
    spec: Spec
    x0: FloatArray
    dt: float
    horizon: float
    disturbance: Disturbance | None = None
    method_params: dict[str, dict[str, Any]] = field(default_factory=dict)
    validity: dict[str, tuple[float, float]] = field(default_factory=dict)

    def params_for(self, method: str | type) -> dict[str, Any]:
        """The scenario's parameters for ``method``: the shared ones (``"*"``), then its own.

        ``method`` is a registry name or a method class; for a class, those of every name along its bases
        apply too, base first (a subclass of ``pt_zcbf`` gets ``pt_zcbf``'s, then its own).
        """
        out = dict(self.method_params.get("*", {}))
        for name in [method] if isinstance(method, str) else method_lineage(method):
            out.update(self.method_params.get(name, {}))
        return out


def method_lineage(cls: type) -> list[str]:
    """The ``name`` each class along ``cls``'s MRO defines itself, base-most first (``["pt_zcbf", "mine"]``)."""
    names = (c.__dict__.get("name") for c in reversed(cls.__mro__))
    return list(dict.fromkeys(name for name in names if isinstance(name, str)))


Bounds = Mapping[str, tuple[float, float]]


def _interval(where: str, key: str, pair: Any, *, allow_inf: bool = False) -> tuple[float, float]:
    """``(lo, hi)`` as floats with ``lo <= hi`` (finite unless ``allow_inf``); InvalidArgument otherwise."""
    try:
        lo, hi = (float(v) for v in pair)
    except (TypeError, ValueError):
        raise InvalidArgument(f"{where}[{key!r}]", pair, "expected a pair (lo, hi) of numbers") from None
    if np.isnan(lo) or np.isnan(hi) or (not allow_inf and not (np.isfinite(lo) and np.isfinite(hi))):
        raise InvalidArgument(f"{where}[{key!r}]", pair, "expected finite numbers")
    if lo > hi:
        raise InvalidArgument(f"{where}[{key!r}]", pair, "expected lo <= hi")
    return lo, hi


@dataclass(frozen=True)
class InitialSet:
    """The set a scenario's runs start from: a box, optional polytope rows, parameter ranges, within S_s.

    A point of the set is an override mapping as :meth:`Scenario.cases` takes it (``{"x0": (...), "C_delta":
    12.5}``); states the box does not name stay at the case's ``x0``, other parameters at their values.

    Parameters
    ----------
    box : mapping of str to (float, float)
        Per state name, ``lo <= x_i <= hi`` (units of the state).
    A, b : sequences, shapes (r, n) and (r,)
        Polytope rows ``A x0 <= b`` over the whole state vector (may be empty).
    params : mapping of str to (float, float)
        Ranges of scalar scenario parameters (e.g. ``{"C_delta": (0.0, 40.0)}``, kg/s).
    safe : bool
        Intersect with the safe set: only ``h_s(x0) <= 0`` (the case's ``h_s``) belongs.
    """

    box: Bounds = field(default_factory=dict)
    A: tuple[tuple[float, ...], ...] = ()
    b: tuple[float, ...] = ()
    params: Bounds = field(default_factory=dict)
    safe: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "box", {str(k): _interval("box", k, v) for k, v in dict(self.box).items()})
        object.__setattr__(self, "params", {str(k): _interval("params", k, v) for k, v in dict(self.params).items()})
        A = np.asarray(self.A, dtype=np.float64).reshape(len(self.A), -1) if len(self.A) else np.zeros((0, 0))
        b = np.asarray(self.b, dtype=np.float64).reshape(-1)
        if A.shape[0] != b.shape[0] or not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise InvalidArgument("A, b", (self.A, self.b), "expected finite rows A (r, n) and b (r,) of equal count")
        object.__setattr__(self, "A", tuple(tuple(float(v) for v in row) for row in A))
        object.__setattr__(self, "b", tuple(float(v) for v in b))

    def check(self, state_names: Sequence[str], parameters: Sequence[str], where: str = "initial_set") -> None:
        """Raise InvalidArgument unless every box state, every row and every range fits the scenario."""
        for key in self.box:
            if key not in state_names:
                raise InvalidArgument(f"{where}.box", key, f"not a state; states: {', '.join(state_names)}")
        for key in self.params:
            if key not in parameters or key in ("dt", "horizon"):
                raise InvalidArgument(f"{where}.params", key, "not a scalar parameter of the scenario")
        if any(len(row) != len(state_names) for row in self.A):
            raise InvalidArgument(f"{where}.A", self.A, f"expected rows of {len(state_names)} entries")

    def space(self, scenario: Scenario, overrides: Mapping[str, Any] | None = None) -> tuple[list[str], FloatArray]:
        """The free coordinates of the set: ``(names, bounds)``, bounds of shape (d, 2).

        ``names``: ``"x0.<state>"`` for box states (in state order), then parameter names (``lo == hi`` kept).
        """
        case = scenario.cases(_without_x0(overrides))[0]
        states = [s for s in case.system.state_names if s in self.box]
        names = [f"x0.{s}" for s in states] + list(self.params)
        bounds = [self.box[s] for s in states] + list(self.params.values())
        return names, np.asarray(bounds, dtype=np.float64).reshape(-1, 2)

    def points(
        self, scenario: Scenario, values: Any, overrides: Mapping[str, Any] | None = None
    ) -> list[dict[str, Any]]:
        """Override mappings of the coordinate rows ``values`` (S, d) (the order of :meth:`space`)."""
        case = scenario.cases(_without_x0(overrides))[0]
        names = case.system.state_names
        cols = [i for i, s in enumerate(names) if s in self.box]
        V = np.atleast_2d(np.asarray(values, dtype=np.float64))
        given = dict(overrides or {})
        X0 = np.tile(np.asarray(given.get("x0", case.x0), dtype=np.float64), (len(V), 1))
        X0[:, cols] = V[:, : len(cols)]
        return [
            {**given, "x0": tuple(float(v) for v in x0), **{k: float(v) for k, v in zip(self.params, row[len(cols) :])}}
            for x0, row in zip(X0, V)
        ]

    def contains(self, scenario: Scenario, points: Sequence[Mapping[str, Any]], tol: float = 0.0) -> np.ndarray:
        """Membership of each override mapping, shape (S,) bool: box, rows, ranges and ``h_s(x0) <= 0``.

        ``tol`` loosens every inequality (units of each); a case is built per distinct parameter set.
        """
        out = np.zeros(len(points), dtype=bool)
        groups: dict[tuple[tuple[str, Any], ...], list[int]] = {}
        for i, p in enumerate(points):
            if all(self.params[k][0] - tol <= float(p.get(k, np.nan)) <= self.params[k][1] + tol for k in self.params):
                groups.setdefault(tuple(sorted((k, v) for k, v in p.items() if k != "x0")), []).append(i)
        for key, idx in groups.items():
            case = scenario.cases(dict(key))[0]
            X = np.array([points[i].get("x0", case.x0) for i in idx], dtype=np.float64).reshape(len(idx), -1)
            ok = np.all(np.isfinite(X), axis=1)
            for j, s in enumerate(case.system.state_names):
                if s in self.box:
                    ok &= (X[:, j] >= self.box[s][0] - tol) & (X[:, j] <= self.box[s][1] + tol)
            if self.A:
                ok &= np.all(np.asarray(self.b) + tol >= X @ np.asarray(self.A).T, axis=1)
            if self.safe:
                ok &= np.asarray(case.spec.safe.value(X), dtype=np.float64).reshape(-1) <= tol
            out[idx] = ok
        return out

    def sample(
        self,
        rng: np.random.Generator,
        n: int,
        scenario: Scenario,
        overrides: Mapping[str, Any] | None = None,
        *,
        max_draws: int | None = None,
    ) -> list[dict[str, Any]]:
        """``n`` points drawn uniformly from the set (rejection from its box), as override mappings.

        Raises InvalidArgument when fewer than ``n`` of ``max_draws`` (default ``100 n + 1000``) fall in it.
        """
        _, bounds = self.space(scenario, overrides)
        limit = max_draws if max_draws is not None else 100 * n + 1000
        out: list[dict[str, Any]] = []
        drawn = 0
        while len(out) < n and drawn < limit:
            k = min(max(2 * (n - len(out)), 16), limit - drawn)
            V = rng.uniform(bounds[:, 0], bounds[:, 1], size=(k, bounds.shape[0]))
            pts = self.points(scenario, V, overrides)
            out += [p for p, ok in zip(pts, self.contains(scenario, pts)) if ok]
            drawn += k
        if len(out) < n:
            raise InvalidArgument("initial_set", self, f"only {len(out)} of {drawn} draws fell in the set")
        return out[:n]


def _without_x0(overrides: Mapping[str, Any] | None) -> dict[str, Any]:
    return {k: v for k, v in dict(overrides or {}).items() if k != "x0"}


def _check_x0(value: Any) -> tuple[float, ...]:
    """The override ``x0`` as floats: a 1-D sequence of finite numbers (length checked per case)."""
    reason = "expected a sequence of numbers (the initial state, shape (n,))"
    if isinstance(value, str | bytes) or np.ndim(value) != 1:
        raise InvalidArgument("x0", value, reason)
    try:
        x0 = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise InvalidArgument("x0", value, reason) from None
    if not all(np.isfinite(x0)):
        raise InvalidArgument("x0", value, "expected finite numbers")
    return x0


CaseFactory = Callable[[dict[str, ParamValue]], dict[str, Any]]


@dataclass(frozen=True)
class Scenario:
    """A named, registered family of cases.

    Parameters
    ----------
    name : str
    description : str
    system : str
        Registry name of the system.
    defaults : mapping of str to float or None
        Every parameter ``--set`` may change, with its default (must include
        ``dt`` and ``horizon``).
    factory : callable
        ``params -> dict(system=..., spec=..., x0=..., disturbance=..., method_params=...)``.
    sweep : str or None
        The parameter swept by default, with ``sweep_values``.
    label : callable, optional
        ``params -> str`` naming one case (default ``"sweep=value"``).
    initial_set : InitialSet or None
        Where runs may start (box, rows, parameter ranges, within S_s); ``None``: only the
        cases' own ``x0`` (and the sweep).
    validity : mapping of str to (float, float)
        Per state name, where the model is valid (``{"D": (0.0, inf)}``); copied to each case.
    """

    name: str
    description: str
    system: str
    defaults: Mapping[str, ParamValue]
    factory: CaseFactory
    sweep: str | None = None
    sweep_values: Sequence[float] = ()
    reference: str = ""
    initial_set: InitialSet | None = None
    validity: Mapping[str, tuple[float, float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for key in ("dt", "horizon"):
            if key not in self.defaults:
                raise InvalidArgument("defaults", dict(self.defaults), f"scenario {self.name!r} lacks {key!r}")
        if self.sweep is not None and self.sweep not in self.defaults:
            raise InvalidArgument("sweep", self.sweep, f"not a parameter of scenario {self.name!r}")
        valid = {str(k): _interval("validity", k, v, allow_inf=True) for k, v in dict(self.validity).items()}
        object.__setattr__(self, "validity", valid)
        if self.initial_set is not None:
            for key in self.initial_set.params:
                if key not in self.defaults or key in ("dt", "horizon"):
                    raise InvalidArgument("initial_set.params", key, f"not a parameter of scenario {self.name!r}")

    def _declared_initial_set(self) -> InitialSet:
        if self.initial_set is None:
            raise InvalidArgument("initial_set", None, f"scenario {self.name!r} declares no initial set")
        return self.initial_set

    def sample_initial(
        self, rng: np.random.Generator, n: int, overrides: Mapping[str, Any] | None = None
    ) -> list[dict[str, Any]]:
        """``n`` override mappings drawn uniformly from :attr:`initial_set` (see :meth:`InitialSet.sample`)."""
        return self._declared_initial_set().sample(rng, n, self, overrides)

    def in_initial_set(self, points: Sequence[Mapping[str, Any]], tol: float = 0.0) -> np.ndarray:
        """Membership (S,) bool of override mappings in :attr:`initial_set` (see :meth:`InitialSet.contains`)."""
        return self._declared_initial_set().contains(self, points, tol)

    @property
    def parameters(self) -> list[str]:
        """Names ``--set`` accepts."""
        return sorted(self.defaults)

    def resolve(self, overrides: Mapping[str, Any] | None = None) -> list[dict[str, ParamValue]]:
        """Full parameter sets, one per case: defaults, the sweep, then ``overrides``.

        Overriding the swept parameter runs that single value. ``"x0"`` (n finite floats) is validated
        here, applied by :meth:`cases`, and not part of the returned sets.
        """
        overrides = dict(overrides or {})
        if "x0" in overrides:
            _check_x0(overrides.pop("x0"))
        for key, value in overrides.items():
            if key not in self.defaults:
                raise InvalidArgument(
                    key, value, f"unknown parameter of scenario {self.name!r}; known: {', '.join(self.parameters)}"
                )
            if value is not None and not isinstance(value, int | float):
                raise InvalidArgument(key, value, "expected a number or None")
            if value is not None and not np.isfinite(value):
                raise InvalidArgument(key, value, "expected a finite number")
        base = {**self.defaults, **overrides}
        from ptzcbf_bench.model.kernels import n_steps

        try:
            n_steps(base["dt"], base["horizon"])  # both > 0 and horizon a whole multiple of dt
        except OverflowError:  # horizon / dt overflows a float
            raise InvalidArgument("dt", base["dt"], f"too small for horizon={base['horizon']!r}") from None
        if self.sweep is None or self.sweep in overrides or not self.sweep_values:
            return [base]
        return [{**base, self.sweep: float(v)} for v in self.sweep_values]

    def cases(self, overrides: Mapping[str, Any] | None = None) -> list[Case]:
        """Build every case (see :meth:`resolve`); an ``"x0"`` override replaces each case's ``x0``.

        Raises InvalidArgument when ``x0`` is not a sequence of ``n`` finite numbers.
        """
        x0 = _check_x0(overrides["x0"]) if overrides and "x0" in overrides else None
        out = []
        for params in self.resolve(overrides):
            try:
                parts = dict(self.factory(params))
            except (OverflowError, ZeroDivisionError, FloatingPointError) as exc:  # e.g. M = 1e300 squared
                given = {k: v for k, v in dict(overrides or {}).items() if k != "x0"}
                raise InvalidArgument(
                    "parameters",
                    given or params,
                    f"scenario {self.name!r} cannot be built with them ({type(exc).__name__}: {exc}); "
                    "give values of a physical size",
                ) from exc
            label = (
                f"{self.sweep}={params[self.sweep]:g}" if self.sweep and params[self.sweep] is not None else self.name
            )
            if x0 is not None:
                n = len(parts["system"].state_names)
                if len(x0) != n:
                    raise InvalidArgument(
                        "x0", list(x0), f"expected {n} numbers (the state of {parts['system'].name!r})"
                    )
                parts["x0"] = np.array(x0, dtype=np.float64)
                label += " x0=(" + ", ".join(f"{v:g}" for v in x0) + ")"
            parts.setdefault("validity", dict(self.validity))
            out.append(
                Case(
                    scenario=self.name,
                    label=label,
                    params=params,
                    dt=float(params["dt"]),  # type: ignore[arg-type]
                    horizon=float(params["horizon"]),  # type: ignore[arg-type]
                    **parts,
                )
            )
        return out


def number_param(p: Mapping[str, ParamValue], key: str) -> float:
    """Parameter ``key`` of a scenario's parameter dict as a float; InvalidArgument naming ``key`` when unset."""
    v = p[key]
    if v is None:
        raise InvalidArgument(key, v, "this parameter needs a number")
    return float(v)


def parse_set(items: Sequence[str]) -> dict[str, ParamValue]:
    """Parse ``["KEY=VALUE", ...]`` (VALUE a number or ``none``) from the CLI's ``--set``.

    A KEY given twice raises InvalidArgument (the last one would silently win otherwise).
    """
    out: dict[str, ParamValue] = {}
    for item, key, text in _key_values(items, "--set"):
        if text.lower() in ("none", "null", "off"):
            out[key] = None
            continue
        try:
            out[key] = float(text)
        except ValueError:
            raise InvalidArgument("--set", item, f"value {text!r} is not a number (or 'none')") from None
    return out


def parse_options(items: Sequence[str], option: str) -> dict[str, Any]:
    """Parse ``["KEY=VALUE", ...]`` of a CLI option such as ``--setting`` or ``--method-param``.

    VALUE becomes ``True``/``False``, ``None`` (``none``/``null``), an int, a float, or
    else stays text (e.g. ``base=clf_cbf``). A missing ``=`` raises InvalidArgument
    naming ``option``, and so does a KEY given twice.
    """
    out: dict[str, Any] = {}
    for _, key, text in _key_values(items, option):
        low = text.lower()
        value: Any
        if low in ("true", "false"):
            value = low == "true"
        elif low in ("none", "null"):
            value = None
        else:
            try:
                value = int(text)
            except ValueError:
                try:
                    value = float(text)
                except ValueError:
                    value = text
        out[key] = value
    return out


def _key_values(items: Sequence[str], option: str) -> Iterator[tuple[str, str, str]]:
    """``(item, KEY, VALUE)`` of each ``KEY=VALUE`` item, stripped; InvalidArgument naming ``option`` for an item
    without ``=`` or a KEY given twice."""
    seen: dict[str, str] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InvalidArgument(option, item, "expected KEY=VALUE")
        if key in seen:
            raise InvalidArgument(option, item, f"{key!r} is already set by {option} {seen[key]}; give each key once")
        seen[key] = item
        yield item, key, text.strip()
