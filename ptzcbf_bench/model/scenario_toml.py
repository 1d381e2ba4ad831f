"""Scenarios as data: TOML files over the registered scenario factories.

A scenario file names a registered scenario as its *template* (whose factory turns
numbers into a system, a spec and an initial state: set functions are code, not data)
and sets everything else as data::

    [scenario]
    name = "acc_ames"                 # required
    template = "acc_ames"             # required: a registered scenario
    system = "acc_ames"               # optional: checked against the template's system
    description = "..."               # optional
    reference = "..."                 # optional
    seed = 0                          # optional integer: for [sweep.x0_random]
    x0 = [0.0, 20.0, 100.0]           # optional: the initial state (else the template's)

    [params]                          # optional: any template parameter (spec, system,
    dt = 0.02                         # method gains, dt, horizon ...): a number or "none"
    horizon = 20.0

    [sweep]                           # optional; one of
    param = "v_f0"                    #   a template parameter ...
    values = [14.0, 22.0, 30.0]       #   ... and its values
    # x0 = [[...], [...]]             #   a list of initial states
    # [sweep.x0_random]               #   or count states drawn uniformly in [low, high]
    # count = 10                      #   with [scenario] seed
    # low = [...]
    # high = [...]

    [initial_set]                     # optional (else the template's): where runs start
    safe = true                       #   intersect with S_s (h_s(x0) <= 0); default true
    A = [[1.0, 0.0, -0.1]]            #   optional polytope rows A x0 <= b (over all states)
    b = [5.0]
    [initial_set.box]                 #   per state name: [lo, hi]
    v_l = [9.0, 11.0]
    [initial_set.params]              #   per scalar parameter: [lo, hi]
    C_delta = [0.0, 40.0]

    [validity]                        # optional (else the template's): per state name
    D = [0.0, inf]                    #   [lo, hi] where the model is valid (inf allowed)

    [method_params."*"]               # optional: merged over the template's per-method
    w_u = 1.0                         # parameters ("*" = every method)
    [method_params.clf_cbf]
    c = 5.0

Without ``[sweep]`` the template's sweep is kept, unless ``[params]`` sets the swept parameter (as
``--set`` does). An x0 sweep adds the parameter ``x0_index``. Every case (of an x0 sweep, the first) is
built when the file is loaded, so a bad value fails there, naming the file and key. Nesting deeper than
:data:`MAX_DEPTH` is a :class:`ScenarioFileError`, not a ``RecursionError``.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ptzcbf_bench.model.errors import InvalidArgument, PtzcbfError, ScenarioFileError
from ptzcbf_bench.model.kernels import n_steps
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import InitialSet, ParamValue, Scenario

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on Python 3.10 only
    import tomli as tomllib

__all__ = ["MAX_DEPTH", "load_scenario", "scenario_from_toml", "varies_only_x0"]

_TOP = ("scenario", "params", "sweep", "method_params", "initial_set", "validity")
_INITIAL_KEYS = ("safe", "A", "b", "box", "params")
_SCENARIO_KEYS = ("name", "template", "system", "description", "reference", "seed", "x0")
_SWEEP_KEYS = ("param", "values", "x0", "x0_random")


def load_scenario(name_or_path: str | Path, reg: Registry | None = None) -> Scenario:
    """A registered scenario by name, or one read from a TOML file.

    A :class:`~pathlib.Path`, a string ending in ``.toml`` or naming an existing file is
    read as a file (:func:`scenario_from_toml`); anything else is a registry name.

    Raises
    ------
    ScenarioFileError
        The file is missing or malformed (message: file, key, what was expected).
    UnknownNameError
        No scenario of that name is registered.
    """
    reg = reg or registry()
    text = str(name_or_path)
    if isinstance(name_or_path, Path) or text.endswith(".toml") or Path(text).is_file():
        return scenario_from_toml(Path(text), reg)
    scenario: Scenario = reg.scenario(text)
    return scenario


def scenario_from_toml(path: str | Path, reg: Registry | None = None) -> Scenario:
    """Read a scenario file (format: see the module docstring) into an ordinary :class:`Scenario`."""
    reg = reg or registry()
    path = Path(path)
    file = str(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ScenarioFileError(file, "<file>", file, f"cannot read the file ({exc.strerror or exc})") from None
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioFileError(file, "<syntax>", None, f"not valid TOML: {exc}") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise ScenarioFileError(
            file, "<syntax>", None, f"arrays or tables nested too deeply to parse (at most {MAX_DEPTH} levels)"
        ) from None
    _check_depth(file, doc)
    return _Reader(file, doc, reg).scenario()


MAX_DEPTH = 16
"""Deepest nesting of tables and arrays a scenario file may have (it needs 4)."""


def _check_depth(file: str, doc: dict[str, Any]) -> None:
    """Refuse nesting deeper than :data:`MAX_DEPTH` (without recursion), naming the first key too deep."""
    stack: list[tuple[Any, int, str]] = [(doc, 0, "")]
    while stack:
        value, depth, where = stack.pop()
        if depth > MAX_DEPTH:
            raise ScenarioFileError(file, where, None, f"nested deeper than {MAX_DEPTH} levels of tables and arrays")
        if isinstance(value, dict):
            stack.extend((v, depth + 1, f"{where}.{k}" if where else str(k)) for k, v in value.items())
        elif isinstance(value, list):
            stack.extend((v, depth + 1, f"{where}[{i}]") for i, v in enumerate(value))


class _Reader:
    """Validates one parsed file; every error names the file and the dotted key."""

    def __init__(self, file: str, doc: dict[str, Any], reg: Registry) -> None:
        self.file, self.doc, self.reg = file, doc, reg

    def fail(self, key: str, value: Any, reason: str) -> ScenarioFileError:
        return ScenarioFileError(self.file, key, value, reason)

    def table(self, parent: Mapping[str, Any], key: str, where: str, allowed: tuple[str, ...] | None) -> dict[str, Any]:
        value = parent.get(key, {})
        if not isinstance(value, dict):
            raise self.fail(where, value, "expected a table")
        if allowed is not None:
            for k in value:
                if k not in allowed:
                    raise self.fail(f"{where}.{k}", value[k], f"unknown key; expected one of {', '.join(allowed)}")
        return value

    def string(self, parent: Mapping[str, Any], key: str, where: str, *, required: bool = False) -> str | None:
        if key not in parent:
            if required:
                raise self.fail(where, None, "missing: expected a string")
            return None
        value = parent[key]
        if not isinstance(value, str) or not value.strip():
            raise self.fail(where, value, "expected a non-empty string")
        return value

    def number(self, value: Any, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
            raise self.fail(where, value, "expected a finite number")
        return float(value)

    def vector(self, value: Any, where: str, n: int) -> np.ndarray:
        if not isinstance(value, list) or len(value) != n:
            raise self.fail(where, value, f"expected an array of {n} numbers (the system's state)")
        return np.array([self.number(v, f"{where}[{i}]") for i, v in enumerate(value)])

    def params(self, template: Scenario, tname: str) -> tuple[dict[str, ParamValue], dict[str, Any]]:
        """The template's defaults with the file's ``[params]`` applied, and that table."""
        defaults: dict[str, ParamValue] = dict(template.defaults)
        params = self.table(self.doc, "params", "params", None)
        for key, value in params.items():
            if key not in defaults:
                raise self.fail(
                    f"params.{key}",
                    value,
                    f"not a parameter of template {tname!r}; known: {', '.join(sorted(defaults))}",
                )
            if isinstance(value, str) and value.lower() == "none":
                defaults[key] = None
            else:
                defaults[key] = self.number(value, f"params.{key}")
        for key in ("dt", "horizon"):
            if defaults[key] is None or float(defaults[key]) <= 0:  # type: ignore[arg-type]
                raise self.fail(f"params.{key}", defaults[key], "expected a number > 0 (seconds)")
        return defaults, params

    def scenario(self) -> Scenario:
        doc = self.doc
        for key in doc:
            if key not in _TOP:
                raise self.fail(key, doc[key], f"unknown top-level key; expected tables {', '.join(_TOP)}")
        head = self.table(doc, "scenario", "scenario", _SCENARIO_KEYS)
        if "scenario" not in doc:
            raise self.fail("scenario", None, "missing: expected a [scenario] table with name and template")
        name = self.string(head, "name", "scenario.name", required=True)
        tname = self.string(head, "template", "scenario.template", required=True)
        assert name is not None and tname is not None
        if tname not in self.reg.names("scenarios"):
            raise self.fail(
                "scenario.template",
                tname,
                f"not a registered scenario; available: {', '.join(self.reg.names('scenarios'))}",
            )
        template: Scenario = self.reg.scenario(tname)
        system = self.string(head, "system", "scenario.system")
        if system is not None and system != template.system:
            raise self.fail("scenario.system", system, f"template {tname!r} builds system {template.system!r}")
        names = tuple(self.reg.system(template.system).state_names)
        n = len(names)
        seed = head.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise self.fail("scenario.seed", seed, "expected a non-negative integer")
        x0 = self.vector(head["x0"], "scenario.x0", n) if "x0" in head else None

        defaults, params = self.params(template, tname)

        sweep, sweep_values, x0_list = self.sweep(template, defaults, params, n, seed)
        if x0_list is not None:
            defaults["x0_index"] = 0.0
        method_params = self.method_params()
        initial_set = self.initial_set(template, names, defaults)
        validity = self.validity(template, names)
        factory = _Factory(template, x0, x0_list, method_params)
        description = (
            self.string(head, "description", "scenario.description") or f"{template.description} (from {self.file})"
        )
        reference = self.string(head, "reference", "scenario.reference") or template.reference
        try:
            scenario = Scenario(
                name=name,
                description=description,
                system=template.system,
                defaults=defaults,
                factory=factory,
                sweep=sweep,
                sweep_values=sweep_values,
                reference=reference,
                initial_set=initial_set,
                validity=validity,
            )
            # an x0 sweep's cases differ only in x0 (checked finite above): one is built; else every one
            for case in scenario.cases({"x0_index": 0.0} if x0_list is not None else None):
                n_steps(case.dt, case.horizon)
        except ScenarioFileError:
            raise
        except InvalidArgument as exc:
            key = f"params.{exc.name}" if exc.name in defaults else exc.name
            raise self.fail(key, exc.value, exc.reason) from None
        except PtzcbfError as exc:
            raise self.fail("scenario", name, f"building the cases failed: {exc}") from None
        return scenario

    def sweep(
        self,
        template: Scenario,
        defaults: dict[str, ParamValue],
        params: Mapping[str, Any],
        n: int,
        seed: int,
    ) -> tuple[str | None, tuple[float, ...], list[np.ndarray] | None]:
        if "sweep" not in self.doc:
            if template.sweep is not None and template.sweep in params:
                return None, (), None
            return template.sweep, tuple(template.sweep_values), None
        sw = self.table(self.doc, "sweep", "sweep", _SWEEP_KEYS)
        kinds = [k for k in ("param", "x0", "x0_random") if k in sw]
        if len(kinds) != 1:
            raise self.fail("sweep", sw, "expected exactly one of: param (with values), x0, x0_random")
        if kinds[0] == "param":
            param = self.string(sw, "param", "sweep.param", required=True)
            if param not in defaults:
                raise self.fail("sweep.param", param, f"not a parameter; known: {', '.join(sorted(defaults))}")
            values = sw.get("values")
            if not isinstance(values, list) or not values:
                raise self.fail("sweep.values", values, "expected a non-empty array of numbers")
            return param, tuple(self.number(v, f"sweep.values[{i}]") for i, v in enumerate(values)), None
        if "values" in sw:
            raise self.fail("sweep.values", sw["values"], "only with sweep.param")
        if kinds[0] == "x0":
            states = sw["x0"]
            if not isinstance(states, list) or not states:
                raise self.fail("sweep.x0", states, "expected a non-empty array of initial states")
            x0s = [self.vector(s, f"sweep.x0[{i}]", n) for i, s in enumerate(states)]
        else:
            rnd = self.table(sw, "x0_random", "sweep.x0_random", ("count", "low", "high"))
            count = rnd.get("count")
            if isinstance(count, bool) or not isinstance(count, int) or count < 1:
                raise self.fail("sweep.x0_random.count", count, "expected a positive integer")
            for key in ("low", "high"):
                if key not in rnd:
                    raise self.fail(f"sweep.x0_random.{key}", None, f"missing: expected an array of {n} numbers")
            low = self.vector(rnd["low"], "sweep.x0_random.low", n)
            high = self.vector(rnd["high"], "sweep.x0_random.high", n)
            if np.any(low > high):
                raise self.fail("sweep.x0_random.high", rnd["high"], "expected high >= low elementwise")
            rng = np.random.default_rng(seed)
            x0s = list(rng.uniform(low, high, size=(count, n)))
        return "x0_index", tuple(float(i) for i in range(len(x0s))), x0s

    def intervals(
        self, table: Mapping[str, Any], where: str, known: tuple[str, ...], *, inf: bool = False
    ) -> dict[str, tuple[float, float]]:
        """``{key: (lo, hi)}`` of a table of ``[lo, hi]`` pairs, keys among ``known``."""
        out: dict[str, tuple[float, float]] = {}
        for key, pair in table.items():
            if key not in known:
                raise self.fail(f"{where}.{key}", pair, f"unknown name; expected one of {', '.join(known)}")
            if not isinstance(pair, list) or len(pair) != 2:
                raise self.fail(f"{where}.{key}", pair, "expected [lo, hi]")
            lo, hi = pair
            for i, v in enumerate(pair):
                ok = isinstance(v, int | float) and not isinstance(v, bool) and not np.isnan(v)
                if not ok or (not inf and not np.isfinite(v)):
                    raise self.fail(f"{where}.{key}[{i}]", v, "expected a finite number" if not inf else "a number")
            if lo > hi:
                raise self.fail(f"{where}.{key}", pair, "expected lo <= hi")
            out[key] = (float(lo), float(hi))
        return out

    def initial_set(
        self, template: Scenario, names: tuple[str, ...], defaults: Mapping[str, ParamValue]
    ) -> InitialSet | None:
        """The file's ``[initial_set]`` (states ``names``, parameters ``defaults``), else the template's."""
        if "initial_set" not in self.doc:
            return template.initial_set
        tab = self.table(self.doc, "initial_set", "initial_set", _INITIAL_KEYS)
        safe = tab.get("safe", True)
        if not isinstance(safe, bool):
            raise self.fail("initial_set.safe", safe, "expected true or false")
        if "box" in tab and isinstance(tab["box"], dict) and not tab["box"]:
            raise self.fail(
                "initial_set.box", {}, "an empty box names no state: give [lo, hi] per state name, or leave box out"
            )
        box = self.intervals(self.table(tab, "box", "initial_set.box", None), "initial_set.box", names)
        scalar = tuple(k for k in sorted(defaults) if k not in ("dt", "horizon", "x0_index"))
        params = self.intervals(self.table(tab, "params", "initial_set.params", None), "initial_set.params", scalar)
        if ("A" in tab) != ("b" in tab):
            raise self.fail("initial_set.A" if "A" in tab else "initial_set.b", None, "A and b go together")
        rows = tab.get("A", [])
        if not isinstance(rows, list):
            raise self.fail("initial_set.A", rows, "expected an array of rows")
        A = [self.vector(r, f"initial_set.A[{i}]", len(names)) for i, r in enumerate(rows)]
        b = tab.get("b", [])
        if not isinstance(b, list) or len(b) != len(A):
            raise self.fail("initial_set.b", b, f"expected an array of {len(A)} numbers (one per row of A)")
        bv = [self.number(v, f"initial_set.b[{i}]") for i, v in enumerate(b)]
        return InitialSet(box=box, A=tuple(tuple(r) for r in A), b=tuple(bv), params=params, safe=safe)

    def validity(self, template: Scenario, names: tuple[str, ...]) -> dict[str, tuple[float, float]]:
        """The file's ``[validity]`` (per state name ``[lo, hi]``, infinities allowed), else the template's."""
        if "validity" not in self.doc:
            return dict(template.validity)
        return self.intervals(self.table(self.doc, "validity", "validity", None), "validity", names, inf=True)

    def method_params(self) -> dict[str, dict[str, Any]]:
        table = self.table(self.doc, "method_params", "method_params", None)
        methods = {name: self.reg.method(name) for name in self.reg.names("methods")}
        known_any = set().union(*(set(getattr(c, "defaults", {})) for c in methods.values()))
        out: dict[str, dict[str, Any]] = {}
        for meth, values in table.items():
            where = f"method_params.{meth}"
            if not isinstance(values, dict):
                raise self.fail(where, values, "expected a table of method parameters")
            if meth != "*" and meth not in methods:
                raise self.fail(where, meth, f"not a registered method; available: {', '.join(sorted(methods))}, *")
            known = known_any if meth == "*" else set(getattr(methods[meth], "defaults", {}))
            for key in values:
                if key not in known:
                    raise self.fail(
                        f"{where}.{key}", values[key], f"not a parameter of {meth!r}; known: {', '.join(sorted(known))}"
                    )
            out[meth] = dict(values)
        return out


def varies_only_x0(scenario: Scenario) -> bool:
    """Whether the scenario is a file's x0 sweep: its cases differ only in ``x0`` (building one validates all)."""
    factory = scenario.factory
    return isinstance(factory, _Factory) and factory.x0_list is not None and scenario.sweep == "x0_index"


@dataclass(eq=False, repr=False)
class _Factory:
    """The template's factory, then the file's x0 and method parameters."""

    template: Scenario
    x0: np.ndarray | None
    x0_list: list[np.ndarray] | None
    method_params: dict[str, dict[str, Any]]

    def __call__(self, params: dict[str, ParamValue]) -> dict[str, Any]:
        inner = {k: v for k, v in params.items() if k != "x0_index"}
        parts = dict(self.template.factory(inner))
        if self.x0_list is not None:
            i = int(params["x0_index"] or 0)
            if not 0 <= i < len(self.x0_list) or i != params["x0_index"]:
                raise InvalidArgument(
                    "x0_index", params["x0_index"], f"expected an integer in 0..{len(self.x0_list) - 1}"
                )
            parts["x0"] = self.x0_list[i].copy()
        elif self.x0 is not None:
            parts["x0"] = self.x0.copy()
        merged = {k: dict(v) for k, v in parts.get("method_params", {}).items()}
        for meth, values in self.method_params.items():
            merged[meth] = {**merged.get(meth, {}), **values}
        parts["method_params"] = merged
        return parts
