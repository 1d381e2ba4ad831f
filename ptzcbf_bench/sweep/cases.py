"""Sweep cases and their content keys; :func:`plan_sweep` makes them (validated up front)."""

from __future__ import annotations

import functools
import hashlib
import itertools
import logging
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ptzcbf_bench.engine.run import make_controller
from ptzcbf_bench.engine.simulate import n_steps
from ptzcbf_bench.model import scenario_toml
from ptzcbf_bench.model.controller import FailurePolicy
from ptzcbf_bench.model.errors import InvalidArgument, PtzcbfError
from ptzcbf_bench.model.plugins import is_import_path, plugin_name
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import Case, ParamValue, Scenario
from ptzcbf_bench.sweep.keys import _versions, canonical_json, file_digest

log = logging.getLogger(__name__)

__all__ = ["DETERMINISTIC_FILES", "EXECUTORS", "SweepCase", "SweepError", "plan_sweep"]

FORMAT = 2
"""Version of the case-file layout (part of every ``.json``; a case file of another format is recomputed)."""
EXECUTORS = ("serial", "processes", "dask")
DETERMINISTIC_FILES = ("cases/<key>.parquet", "cases/<key>.json", "sweep.csv")
TIMING_COLUMNS = ("solve_time_s", "build_time_s")
_TIMING_SUMMARY = ("solve_time_median_s",)
_KEY_RE = re.compile(r"^[0-9a-f]{64}$")
_LOCK = ".sweep.lock"

Progress = Callable[[str, "SweepCase"], None]
"""``progress(event, case)`` with event ``"skipped"``, ``"done"`` or ``"failed"``."""


class SweepError(PtzcbfError):
    """A sweep cannot go on: the folder is in use, a worker differs, a case broke on a worker."""


@dataclass(frozen=True)
class SweepCase:
    """One case of a sweep: everything a worker needs to compute it, and nothing else.

    Attributes
    ----------
    scenario, method, solver : str
        Registry names (for a TOML scenario, the name its file gives).
    params : dict
        Every parameter of the scenario (one full set: the case is a single run).
    solver_profile : str
    solver_settings : dict
        The *effective* settings (profile merged with the user's), JSON-serialisable.
    on_failure : str
        The controller's failure policy.
    fallback_solvers : tuple of str
        Solvers tried in turn by ``on_failure="fallback"``.
    method_params : dict
        Method parameters given on top of the scenario's.
    versions : dict
        Versions where the sweep was planned: ``ptzcbf-bench`` and its
        ``ptzcbf-bench-source`` fingerprint, ``numpy``, ``scipy``, each solver's
        distribution, ``plugin:<dist>`` for third-party plugins, ``scenario-file``.
    label : str
        Human-readable name (``"v_f0=14"``); not part of the key.
    scenario_file : str
        Absolute path of a TOML scenario file ('' for a registered scenario); not part
        of the key (its content hash is, in ``versions``), so moving the file keeps keys.
    """

    scenario: str
    method: str
    solver: str
    params: dict[str, ParamValue]
    solver_profile: str = "default"
    solver_settings: dict[str, Any] = field(default_factory=dict)
    on_failure: FailurePolicy = "hold"
    fallback_solvers: tuple[str, ...] = ()
    method_params: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)
    label: str = ""
    scenario_file: str = ""

    def identity(self) -> dict[str, Any]:
        """What the content key hashes."""
        return {
            "scenario": self.scenario,
            "method": self.method,
            "solver": self.solver,
            "solver_profile": self.solver_profile,
            "solver_settings": self.solver_settings,
            "params": self.params,
            "method_params": self.method_params,
            "on_failure": self.on_failure,
            "fallback_solvers": list(self.fallback_solvers),
            "versions": self.versions,
        }

    @functools.cached_property
    def key(self) -> str:
        """sha256 (hex, 64 characters) of the canonical JSON of :meth:`identity` (taken once per case)."""
        return hashlib.sha256(canonical_json(self.identity()).encode("utf-8")).hexdigest()


def _as_list(name: str, value: str | Sequence[str]) -> list[str]:
    items = [value] if isinstance(value, str) else list(value)
    items = [s.strip() for s in items]
    if not items or any(not s for s in items):
        raise InvalidArgument(name, value, "expected one or more non-empty names")
    return list(dict.fromkeys(items))


_LOADED: dict[tuple[int, str, str], tuple[Registry, Scenario]] = {}
"""Scenario files loaded in this process, by (registry, absolute path, content hash)."""
_LOADED_MAX = 8


def _scenario(reg: Registry, name: str) -> tuple[Scenario, str]:
    """A registered scenario or a TOML scenario file, and the file's absolute path ('' for a registered one).

    A file is loaded once per process and content (not once per case); an edited file is loaded again.
    """
    path = Path(name)
    is_file = name.endswith(".toml") or (path.suffix == ".toml" and path.is_file())
    if not is_file:
        return reg.scenario(plugin_name(reg, "scenarios", name)), ""
    full = str(path.resolve())
    try:
        digest = file_digest(full)
    except OSError:
        digest = ""  # the loader says what is wrong
    cached = _LOADED.get((id(reg), full, digest))
    if cached is not None and cached[0] is reg:
        return cached[1], full
    scenario = scenario_toml.load_scenario(path, reg)
    if digest:
        while len(_LOADED) >= _LOADED_MAX:
            _LOADED.pop(next(iter(_LOADED)))
        _LOADED[(id(reg), full, digest)] = (reg, scenario)
    return scenario, full


def _norm_param(key: str, value: Any) -> ParamValue:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise InvalidArgument(key, value, "expected a number or None")
    return float(value)


def _fmt(v: ParamValue) -> str:
    return "none" if v is None else f"{v:g}"


def _grid_axes(grid: Mapping[str, Sequence[Any]] | None) -> list[tuple[str, list[ParamValue]]]:
    """The grid's axes, each value normalised, duplicates removed (first occurrence kept)."""
    axes: list[tuple[str, list[ParamValue]]] = []
    for k, values in (grid or {}).items():
        vals = [_norm_param(k, v) for v in (values if isinstance(values, list | tuple) else [values])]
        if not vals:
            raise InvalidArgument(k, values, "a grid axis needs at least one value")
        axes.append((k, list(dict.fromkeys(vals))))
    return axes


def _names(reg: Registry, method: str, solver: str, fallbacks: Sequence[str]) -> tuple[str, tuple[str, ...]]:
    """The registered names of a case's method and solvers (``module:Class`` ones imported and registered)."""
    solvers = tuple(plugin_name(reg, "solvers", s) for s in (solver, *fallbacks))
    return plugin_name(reg, "methods", method), solvers


@dataclass(frozen=True)
class _Plan:
    """What every case of one :func:`plan_sweep` call shares."""

    reg: Registry
    methods: list[str]
    solvers: list[str]
    profiles: list[str]
    fallbacks: tuple[str, ...]
    fixed: dict[str, ParamValue]
    axes: list[tuple[str, list[ParamValue]]]
    settings: dict[str, Any]
    method_params: dict[str, Any]
    on_failure: FailurePolicy
    versions: dict[tuple[str, str, str, str], dict[str, str]] = field(default_factory=dict)

    def overrides(self) -> Iterator[dict[str, ParamValue]]:
        """The fixed parameters with each point of the grid."""
        for combo in itertools.product(*(vals for _, vals in self.axes)):
            yield {**self.fixed, **{k: v for (k, _), v in zip(self.axes, combo, strict=True)}}

    def validate(self, case: Case) -> list[tuple[str, str, str, dict[str, Any]]]:
        """``(method, solver, profile, effective settings)`` for one case, each built once to validate it."""
        n_steps(case.dt, case.horizon)  # horizon a whole multiple of dt: checked here, not on a worker
        out = []
        for method, solver, profile in itertools.product(self.methods, self.solvers, self.profiles):
            m_name, solvers = _names(self.reg, method, solver, self.fallbacks)
            ctrl = make_controller(
                case,
                m_name,
                solvers[0],
                method_params=self.method_params,
                solver_settings=self.settings,
                solver_profile=profile,
                on_failure=self.on_failure,
                fallback_solvers=solvers[1:],
                reg=self.reg,
            )
            out.append((method, solver, profile, dict(ctrl.solver.settings)))
        return out

    def make(
        self,
        sc: Scenario,
        sc_file: str,
        params: Mapping[str, ParamValue],
        shown: list[str],
        built: list[tuple[str, str, str, dict[str, Any]]],
        sc_ref: str | None = None,
    ) -> Iterator[SweepCase]:
        """The cases of one parameter set, from what :meth:`validate` built for it (or for its x0 twin)."""
        params = {k: _norm_param(k, v) for k, v in params.items()}
        swept = sc.sweep if sc.sweep is not None and params.get(sc.sweep) is not None else None
        base = f"{swept}={params[swept]:g}" if swept is not None else sc.name  # as Scenario.cases labels
        extra = [f"{k}={_fmt(params[k])}" for k in shown if k != sc.sweep and k in params]
        label = ",".join([base, *extra]) if extra else base
        for method, solver, profile, settings in built:
            vkey = (sc.name, sc_file, method, solver)
            if vkey not in self.versions:  # the same for every case of a scenario, method and solver
                self.versions[vkey] = _versions(
                    self.reg, sc.name, sc_file, *_names(self.reg, method, solver, self.fallbacks)
                )
            yield SweepCase(
                scenario=sc_ref or sc.name,
                method=method,
                solver=solver,
                params=params,
                solver_profile=profile,
                solver_settings=settings,
                on_failure=self.on_failure,
                fallback_solvers=self.fallbacks,
                method_params=self.method_params,
                versions=dict(self.versions[vkey]),
                label=label,
                scenario_file=sc_file,
            )


def plan_sweep(
    scenarios: str | Sequence[str],
    methods: str | Sequence[str],
    solvers: str | Sequence[str],
    *,
    overrides: Mapping[str, Any] | None = None,
    grid: Mapping[str, Sequence[Any]] | None = None,
    profiles: str | Sequence[str] = "default",
    solver_settings: Mapping[str, Any] | None = None,
    on_failure: FailurePolicy = "hold",
    fallback_solvers: Sequence[str] = (),
    method_params: Mapping[str, Any] | None = None,
    reg: Registry | None = None,
) -> list[SweepCase]:
    """Every case of scenarios x grid x methods x solvers x profiles, validated up front.

    Parameters
    ----------
    scenarios, methods, solvers : str or sequence of str
        Registry names.
    overrides : mapping, optional
        Scenario parameters set for every case (``--set KEY=VALUE``).
    grid : mapping of str to sequence, optional
        Scenario parameters swept as a Cartesian product (``--set KEY=V1,V2``). Setting
        the scenario's own swept parameter here or in ``overrides`` replaces its sweep.
    profiles : str or sequence of str, default "default"
    solver_settings : mapping, optional
        Solver settings (by the solver's names) for every solver.
    on_failure : str, default "hold"
    fallback_solvers : sequence of str, optional
        Solvers for ``on_failure="fallback"``.
    method_params : mapping, optional
        Method parameters on top of the scenario's.

    Returns
    -------
    list of SweepCase
        In plan order, duplicates (same key) removed. Every case has been built once
        (method, solver, controller), so a bad name, parameter or setting raises here,
        before anything is written.
    """
    reg = reg or registry()
    sc_names = _as_list("scenario", scenarios)
    m_names = _as_list("method", methods)
    s_names = _as_list("solver", solvers)
    p_names = _as_list("profile", profiles)
    for name in m_names:
        reg.method(plugin_name(reg, "methods", name))
    fallbacks = tuple(_as_list("fallback_solvers", fallback_solvers)) if fallback_solvers else ()
    for name in (*s_names, *fallbacks):
        reg.solver(plugin_name(reg, "solvers", name))
    scs = [(*_scenario(reg, name), name) for name in sc_names]
    fixed = {k: _norm_param(k, v) for k, v in (overrides or {}).items()}
    axes = _grid_axes(grid)
    settings = dict(solver_settings or {})
    mparams = dict(method_params or {})
    canonical_json({"solver_settings": settings, "method_params": mparams})
    plan = _Plan(reg, m_names, s_names, p_names, fallbacks, fixed, axes, settings, mparams, on_failure)
    shown = sorted({*fixed, *(k for k, _ in axes)})
    out: dict[str, SweepCase] = {}
    for sc, sc_file, sc_given in scs:
        sc_ref = sc_given if is_import_path(sc_given) else sc.name  # a worker imports module:obj again
        x0_only = scenario_toml.varies_only_x0(sc)
        starts = _Starts(sc)
        for ov in plan.overrides():
            if x0_only:  # one case built validates every x0 of the sweep; the others are planned as data
                plist = sc.resolve(ov)
                first = sc.cases({**ov, "x0_index": plist[0]["x0_index"]})[0]
                for params in plist:
                    starts.check(first, _file_x0(sc, params), params)
                built = plan.validate(first)
                pairs = [(params, built) for params in plist]
            else:
                pairs = []
                for case in sc.cases(ov):
                    starts.check(case, None, case.params)
                    pairs.append((case.params, plan.validate(case)))
            for params, done in pairs:
                for sc_case in plan.make(sc, sc_file, params, shown, done, sc_ref):
                    out.setdefault(sc_case.key, sc_case)
        starts.warn()
    return list(out.values())


class _Starts:
    """The start of every case of a scenario against its validity limits (outside: refused, as ``simulate``
    refuses it) and its declared initial set (outside: one warning for the scenario, with the count)."""

    def __init__(self, sc: Scenario) -> None:
        self.sc, self.n = sc, 0
        self.outside: list[tuple[str, str]] = []

    def check(self, case: Case, x0: Any, params: Mapping[str, Any]) -> None:
        from ptzcbf_bench.model.validity import start_outside

        refused, outside = start_outside(case, self.sc.initial_set, x0)
        self.n += 1
        index = params.get("x0_index") if x0 is not None else None
        label = f"x0[{int(index)}]" if index is not None else case.label
        if refused:
            raise InvalidArgument(
                "x0", label, f"{refused}: outside the scenario's validity limits (the model does not hold there)"
            )
        if outside:
            self.outside.append((label, "; ".join(outside)))

    def warn(self) -> None:
        if self.outside:
            label, what = self.outside[0]
            log.warning(
                "%d of %d cases of %s start outside the scenario's declared initial set (first: %s: %s)",
                len(self.outside), self.n, self.sc.name, label, what,
            )  # fmt: skip


def _file_x0(sc: Scenario, params: Mapping[str, Any]) -> Any:
    """The x0 a scenario file's x0 sweep gives the case ``params`` (its ``x0_index``)."""
    x0s = getattr(sc.factory, "x0_list", None)
    index = params.get("x0_index")
    return None if x0s is None or index is None else x0s[int(index)]
