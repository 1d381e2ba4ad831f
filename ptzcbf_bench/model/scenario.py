"""Scenarios: a system, a spec, method parameters, x0 (or a sweep), dt and horizon.

A scenario is data plus a factory: its flat ``defaults`` are what ``--set KEY=VALUE``
may change, and the factory turns one full parameter set into a :class:`Case`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.spec import Spec
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = [
    "Case",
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

    def params_for(self, method: str | type) -> dict[str, Any]:
        """The scenario's parameters for ``method``: the shared ones (``"*"``), then its own.

        ``method`` is a registry name or a method class. For a class, the parameters of
        every registered name along its base classes apply too, base first: a subclass
        of ``pt_zcbf`` registered under another name still gets the scenario's ``pt_zcbf``
        parameters (``s_bar``, gains), then its own.
        """
        out = dict(self.method_params.get("*", {}))
        for name in [method] if isinstance(method, str) else method_lineage(method):
            out.update(self.method_params.get(name, {}))
        return out


def method_lineage(cls: type) -> list[str]:
    """The ``name`` each class along ``cls``'s MRO defines itself, base-most first (``["pt_zcbf", "mine"]``)."""
    names: list[str] = []
    for c in reversed(cls.__mro__):
        name = c.__dict__.get("name")
        if isinstance(name, str) and name not in names:
            names.append(name)
    return names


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
    """

    name: str
    description: str
    system: str
    defaults: Mapping[str, ParamValue]
    factory: CaseFactory
    sweep: str | None = None
    sweep_values: Sequence[float] = ()
    reference: str = ""

    def __post_init__(self) -> None:
        for key in ("dt", "horizon"):
            if key not in self.defaults:
                raise InvalidArgument("defaults", dict(self.defaults), f"scenario {self.name!r} lacks {key!r}")
        if self.sweep is not None and self.sweep not in self.defaults:
            raise InvalidArgument("sweep", self.sweep, f"not a parameter of scenario {self.name!r}")

    @property
    def parameters(self) -> list[str]:
        """Names ``--set`` accepts."""
        return sorted(self.defaults)

    def resolve(self, overrides: Mapping[str, Any] | None = None) -> list[dict[str, ParamValue]]:
        """Full parameter sets, one per case: defaults, the sweep, then ``overrides``.

        Overriding the swept parameter runs that single value.
        """
        overrides = dict(overrides or {})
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
        """Build every case (see :meth:`resolve`)."""
        out = []
        for params in self.resolve(overrides):
            parts = self.factory(params)
            label = (
                f"{self.sweep}={params[self.sweep]:g}" if self.sweep and params[self.sweep] is not None else self.name
            )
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
    """Parameter ``key`` of a scenario's parameter dict as a float (for scenario factories).

    Raises :class:`~ptzcbf_bench.model.errors.InvalidArgument` naming ``key`` when it is unset.
    """
    v = p[key]
    if v is None:
        raise InvalidArgument(key, v, "this parameter needs a number")
    return float(v)


def parse_set(items: Sequence[str]) -> dict[str, ParamValue]:
    """Parse ``["KEY=VALUE", ...]`` (VALUE a number or ``none``) from the CLI's ``--set``.

    A KEY given twice raises InvalidArgument (the last one would silently win otherwise).
    """
    out: dict[str, ParamValue] = {}
    seen: dict[str, str] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InvalidArgument("--set", item, "expected KEY=VALUE")
        _refuse_repeat("--set", item, key, seen)
        text = text.strip()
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
    seen: dict[str, str] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key, text = key.strip(), text.strip()
        if not sep or not key:
            raise InvalidArgument(option, item, "expected KEY=VALUE")
        _refuse_repeat(option, item, key, seen)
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


def _refuse_repeat(option: str, item: str, key: str, seen: dict[str, str]) -> None:
    """Raise InvalidArgument when ``key`` was already given (``seen``: key -> its first item)."""
    if key in seen:
        raise InvalidArgument(option, item, f"{key!r} is already set by {option} {seen[key]}; give each key once")
    seen[key] = item
