"""One method on one scenario with one solver: :class:`CheckContext`, the caches the checks share."""

from __future__ import annotations

import random
import shlex
import zlib
from collections.abc import Mapping
from typing import Any

import numpy as np
from hypothesis import settings as hyp_settings
from hypothesis import strategies as st

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.model.plugins import plugin_class as plugin_class  # the commands' one resolver
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import Case, Scenario
from ptzcbf_bench.model.solution import Solution
from ptzcbf_bench.model.solver import SolverBackend
from ptzcbf_bench.verify.boxes import StateBox, state_box
from ptzcbf_bench.verify.profiles import profile_settings
from ptzcbf_bench.verify.runs import RunRecord, record_run

__all__ = ["CheckContext", "default_seed", "plugin_class", "plugin_ref", "scenario_with"]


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


def plugin_ref(reg: Registry, kind: str, cls: type) -> str:
    """How a command line names ``cls``: its registry name if that resolves to it, else ``module:Class``."""
    name = str(getattr(cls, "name", ""))
    try:
        if name and reg.get(kind, name) is cls:
            return name
    except Exception:  # noqa: BLE001 - an unknown or broken name: name the class by its import path
        pass
    qual = cls.__qualname__
    if "<locals>" in qual:  # a class defined in a function cannot be imported: the name is the best we have
        return name or qual
    return f"{cls.__module__}:{qual}"


def scenario_with(scenario: Scenario, overrides: Mapping[str, Any]) -> Scenario:
    """``scenario`` with some defaults changed (``verify --set``), validated as ``simulate`` does.

    Setting the swept parameter checks that single value (the sweep is dropped).
    """
    if not overrides:
        return scenario
    import dataclasses

    scenario.resolve(overrides)  # unknown keys, non-numbers: InvalidArgument naming the key
    sweep = None if scenario.sweep in overrides else scenario.sweep
    out = dataclasses.replace(
        scenario,
        defaults={**scenario.defaults, **overrides},
        sweep=sweep,
        sweep_values=scenario.sweep_values if sweep else (),
    )
    if getattr(scenario, "source", None):
        object.__setattr__(out, "source", scenario.source)  # type: ignore[attr-defined]
    return out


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
        Extra method parameters (override the scenario's; ``verify --method-param``).
    overrides : mapping, optional
        Scenario parameters to change (``verify --set``; see :func:`scenario_with`).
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
        overrides: Mapping[str, Any] | None = None,
    ) -> None:
        self.reg = reg or registry()
        self.method_cls = plugin_class(self.reg, "methods", method, Method)
        if isinstance(scenario, str):
            base: Scenario = self.reg.scenario(scenario)
        elif isinstance(scenario, Scenario):
            base = scenario
        else:
            raise InvalidArgument("scenario", scenario, "expected a registered scenario name or a Scenario")
        self.scenario_overrides = dict(overrides or {})
        self.base_scenario = base
        self.scenario: Scenario = scenario_with(base, self.scenario_overrides)
        self.solver_cls = plugin_class(self.reg, "solvers", solver, SolverBackend)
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
        self.shared: dict[Any, Any] = {}
        """Results several checks share (e.g. the Monte Carlo draws of ``verify.optimise.monte_carlo_draws``)."""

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

    def run(self, overrides: Mapping[str, Any] | None = None, *, dt: float | None = None) -> RunRecord:
        """The closed-loop run of a case (cached by overrides and ``dt``)."""
        ov = dict(overrides or {})
        full = dict(ov) if dt is None else {**ov, "dt": float(dt)}
        key = _key(full)
        if key in self._runs:
            return self._runs[key]
        case = self.case(full)
        method = self.method_for(case)
        rec = record_run(case, ov, method, self.new_solver(), self.method_name, self.solver_name)
        self.n_runs += 1
        self._runs[key] = rec
        return rec

    def run_strategy(self) -> st.SearchStrategy[dict[str, float]]:
        from ptzcbf_bench.verify.strategies import scenario_params

        return scenario_params(self.scenario)

    def reproduce(self, key: str, overrides: Mapping[str, Any] | None = None) -> str:
        """The command that checks ``key`` again with this context's seed (``overrides`` added as ``--set``).

        It names its own ``--out`` (``reproduce_<method>_<scenario>_<key>.json``), so running it never
        overwrites a ``verdicts.json`` in the current folder.
        """
        method = plugin_ref(self.reg, "methods", self.method_cls)
        solver = plugin_ref(self.reg, "solvers", self.solver_cls)
        scenario = str(getattr(self.base_scenario, "source", None) or self.scenario_name)
        args = ["--method", method, "--scenario", scenario, "--property", key, "--solver", solver]
        if self.solver_profile != "default":
            args += ["--solver-profile", self.solver_profile]
        args += ["--profile", self.profile, "--seed", str(self.seed)]
        sets = {**self.scenario_overrides, **dict(overrides or {})}
        for k, v in sets.items():
            args += ["--set", f"{k}={_cli_value(v)}"]
        for k, v in self.method_params.items():
            args += ["--method-param", f"{k}={_cli_value(v)}"]
        safe = key.replace("/", "_")
        args += ["--out", f"reproduce_{self.method_name}_{self.scenario_name}_{safe}.json"]
        return "ptzcbf-bench verify " + shlex.join(args)


def _cli_value(v: Any) -> str:
    """A parameter value as ``--set``/``--method-param`` text (``none``, ``1.5``, ``1,2,3``)."""
    if v is None:
        return "none"
    if isinstance(v, list | tuple) or hasattr(v, "tolist"):
        seq = v.tolist() if hasattr(v, "tolist") else v
        return ",".join(repr(float(x)) for x in seq)
    if isinstance(v, float):
        return repr(v)
    return str(v)
