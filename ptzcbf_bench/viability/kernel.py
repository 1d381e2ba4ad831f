"""The viability kernel of S_s = {h_s <= 0} on a grid, computed with hj-reachability (SPEC: "Viability").

With ``l(x) = -h_s(x)`` the value ``V(x, t)`` solves, backwards from ``V(x, 0) = l(x)``,
``min{dV/dt + max_u min_d grad V . (f(x) + g(x) u + G_d d), l(x) - V} = 0`` (the ``min`` with ``l`` is the
solver's value postprocessor); ``Viab = {V(x, -horizon) >= 0}``. The Hamiltonian is the system's own
``f``, ``g`` and the spec's input box: both are evaluated once, in numpy, at the grid's nodes and carried
into the solver as extra coordinates of each node (so a user's system needs no JAX code).

Every query carries its error: ``bound(x) = error_cells * sum_i dx_i * slope_i(x)`` (grid spacing times the
value's largest one-sided difference quotient in the cell's corners); ``|V| <= bound`` is *undecided*.

jax and hj-reachability are imported only inside :func:`_solve` (a warm cache never imports them).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.scenario import Case, Scenario
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = [
    "AVOIDABLE",
    "DEFAULT_POINTS",
    "MAX_STATES",
    "UNAVOIDABLE",
    "UNDECIDED",
    "GroundTruth",
    "ViabilityKernel",
    "ViabilitySettings",
    "cache_dir",
    "envelope_agreement",
    "kernel_for_case",
    "kernel_for_scenario",
    "parse_box",
    "parse_grid",
    "spec_envelope",
]

AVOIDABLE = "avoidable"
"""Inside the kernel with margin: some admissible input keeps the state safe (a violation is the method's)."""
UNAVOIDABLE = "unavoidable"
"""Outside the kernel with margin: no admissible input keeps it safe (S_s is not control invariant there)."""
UNDECIDED = "undecided"
"""Within the grid's error of the kernel's boundary, or outside the grid's box."""

MAX_STATES = 4
"""Largest state dimension a grid is built for (31^4 nodes is already ~10^6; 5 states would need ~10^7)."""

DEFAULT_POINTS = {1: 201, 2: 101, 3: 41, 4: 21}
"""Grid nodes per state by state dimension (the defaults of :class:`ViabilitySettings`)."""

_FORMAT = 1  # bump when the cache file's layout or the key's content changes
_KEY_DISTRIBUTIONS = ("numpy", "jax", "jaxlib", "hj-reachability")
ProgressFn = Callable[[float, float], None]
"""``progress(done, total)``: seconds of horizon computed so far out of the whole."""


@dataclass(frozen=True)
class ViabilitySettings:
    """How a kernel is computed and judged.

    Attributes
    ----------
    grid : tuple of int or None
        Nodes per state (each >= 5); ``None``: the system's ``viability_grid()`` if it declares one, else
        :data:`DEFAULT_POINTS` for the state dimension.
    horizon : float or None
        Seconds over which safety must be kept; ``None``: the case's simulation horizon.
    accuracy : str
        hj-reachability's ``SolverSettings.with_accuracy``: ``low``, ``medium``, ``high`` (WENO3, RK3) or
        ``very_high`` (WENO5).
    robust : bool
        Also against the system's declared bounded disturbance (``system.viability_disturbance()``).
    error_cells : float
        The undecided band, in cells: ``|V| <= error_cells * sum_i dx_i slope_i`` (default half a cell: the
        farthest a point lies from a node along each axis). Not part of the cache key.
    chunks : int
        The horizon is solved in this many pieces (progress is reported after each).
    """

    grid: tuple[int, ...] | None = None
    horizon: float | None = None
    accuracy: str = "high"
    robust: bool = False
    error_cells: float = 0.5
    chunks: int = 20

    def __post_init__(self) -> None:
        if self.accuracy not in ("low", "medium", "high", "very_high"):
            raise InvalidArgument("accuracy", self.accuracy, "expected low, medium, high or very_high")
        if self.grid is not None and any(int(n) < 5 for n in self.grid):
            raise InvalidArgument("grid", self.grid, "each axis needs at least 5 nodes")
        if self.horizon is not None and not (math.isfinite(self.horizon) and self.horizon > 0):
            raise InvalidArgument("horizon", self.horizon, "must be a positive number of seconds")
        if not (math.isfinite(self.error_cells) and self.error_cells >= 0):
            raise InvalidArgument("error_cells", self.error_cells, "must be >= 0")
        if int(self.chunks) < 1:
            raise InvalidArgument("chunks", self.chunks, "must be >= 1")


@dataclass(frozen=True)
class GroundTruth:
    """One state's answer.

    Attributes
    ----------
    label : str
        :data:`AVOIDABLE`, :data:`UNAVOIDABLE` or :data:`UNDECIDED`.
    value : float
        ``V(x)`` interpolated (units of ``-h_s``; >= 0 viable); NaN outside the grid's box.
    bound : float
        The error bound at ``x`` (same units).
    margin : float
        ``|value| - bound``: > 0 decided, <= 0 undecided.
    reason : str
        Why undecided, else ``""``.
    """

    label: str
    value: float
    bound: float
    margin: float
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"label": self.label}
        for key in ("value", "bound", "margin"):
            v = float(getattr(self, key))
            out[key] = v if math.isfinite(v) else None
        if self.reason:
            out["reason"] = self.reason
        return out


@dataclass
class ViabilityKernel:
    """A computed value function ``V(x, -horizon)`` on a grid, with its queries.

    Attributes
    ----------
    key : str
        Content key (hex): system, parameters, spec on the grid, inputs, grid, horizon, library versions.
    names : tuple of str
        State names, length n.
    lower, upper : ndarray, shape (n,)
        The grid's box (state units).
    values : ndarray, shape grid
        ``V`` at the nodes.
    target : ndarray, shape grid
        ``l = -h_s`` at the nodes.
    horizon : float
        Seconds.
    settings : ViabilitySettings
    meta : dict
        ``compute_s`` (seconds), ``versions``, ``robust``, ``from_cache``.
    """

    key: str
    names: tuple[str, ...]
    lower: FloatArray
    upper: FloatArray
    values: FloatArray
    target: FloatArray
    horizon: float
    settings: ViabilitySettings
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._slope = _node_slopes(self.values, self.spacings)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(int(s) for s in self.values.shape)

    @property
    def spacings(self) -> FloatArray:
        """Grid spacing per state, shape (n,)."""
        return (np.asarray(self.upper) - np.asarray(self.lower)) / (np.asarray(self.values.shape) - 1)

    def axes(self) -> list[FloatArray]:
        """The node coordinates per state."""
        return [np.linspace(lo, hi, n) for lo, hi, n in zip(self.lower, self.upper, self.shape)]

    # -- queries ------------------------------------------------------------------------
    def evaluate(self, x: FloatArray) -> tuple[FloatArray, FloatArray, np.ndarray]:
        """``(V, bound, inside)`` at states ``x`` (B, n) or (n,): values, error bounds, in-box flags (B,)."""
        X = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if X.shape[-1] != len(self.names):
            raise InvalidArgument("x", X.shape, f"expected states of {len(self.names)} entries ({self.names})")
        h = self.spacings
        u = (X - self.lower) / h
        tol = 1e-9 * (1.0 + np.abs(u))
        inside = np.all((u >= -tol) & (u <= np.asarray(self.shape) - 1 + tol), axis=1) & np.all(np.isfinite(X), 1)
        u = np.clip(np.nan_to_num(u), 0.0, np.asarray(self.shape) - 1.0)
        i0 = np.minimum(np.floor(u).astype(np.int64), np.asarray(self.shape) - 2)
        w = u - i0
        n = len(self.names)
        value = np.zeros(len(X))
        slope = np.zeros((len(X), n))
        for corner in range(2**n):
            bits = [(corner >> k) & 1 for k in range(n)]
            idx = tuple(i0[:, k] + bits[k] for k in range(n))
            weight = np.prod([w[:, k] if bits[k] else 1.0 - w[:, k] for k in range(n)], axis=0)
            value += weight * self.values[idx]
            slope = np.maximum(slope, self._slope[idx])
        bound = self.settings.error_cells * (slope @ h)
        value = np.where(inside, value, np.nan)
        return value, bound, inside

    def labels(self, x: FloatArray) -> np.ndarray:
        """Labels (B,) (object array of str) at states ``x`` (B, n)."""
        value, bound, inside = self.evaluate(x)
        out = np.full(value.shape, UNDECIDED, dtype=object)
        out[inside & (value > bound)] = AVOIDABLE
        out[inside & (value < -bound)] = UNAVOIDABLE
        return out

    def query(self, x: FloatArray) -> GroundTruth:
        """One state's :class:`GroundTruth` (``x`` of shape (n,))."""
        value, bound, inside = self.evaluate(np.asarray(x, dtype=np.float64).reshape(1, -1))
        v, b = float(value[0]), float(bound[0])
        if not inside[0]:
            return GroundTruth(UNDECIDED, math.nan, b, math.nan, "outside the grid's box")
        label = AVOIDABLE if v > b else UNAVOIDABLE if v < -b else UNDECIDED
        return GroundTruth(label, v, b, abs(v) - b, "" if label != UNDECIDED else "within the grid's error")

    # -- summaries ----------------------------------------------------------------------
    def viable_share(self) -> dict[str, float]:
        """Shares of S_s's nodes (``l >= 0``): viable (``V >= 0``), avoidable, unavoidable, undecided."""
        safe = self.target >= 0
        total = max(int(safe.sum()), 1)
        bound = self.settings.error_cells * np.tensordot(self._slope, self.spacings, axes=([-1], [0]))
        v = self.values[safe]
        b = bound[safe]
        return {
            "viable": float(np.sum(v >= 0) / total),
            "avoidable": float(np.sum(v > b) / total),
            "unavoidable": float(np.sum(v < -b) / total),
            "undecided": float(np.sum(np.abs(v) <= b) / total),
            "safe_nodes": float(total),
        }

    def to_dict(self) -> dict[str, Any]:
        """What the JSON of ``ptzcbf-bench viability`` holds about the kernel (no arrays)."""
        return {
            "key": self.key,
            "states": list(self.names),
            "box": {n: [float(lo), float(hi)] for n, lo, hi in zip(self.names, self.lower, self.upper)},
            "grid": list(self.shape),
            "spacing": [float(s) for s in self.spacings],
            "horizon_s": self.horizon,
            "accuracy": self.settings.accuracy,
            "robust": self.settings.robust,
            "error_cells": self.settings.error_cells,
            "share_of_safe_set": self.viable_share(),
            "meta": {k: v for k, v in self.meta.items() if k != "progress"},
        }

    def save(self, path: Path) -> None:
        """Write the cache file (``.npz``) atomically."""
        from ptzcbf_bench.engine.io import atomic_write

        header = {
            "format": _FORMAT,
            "key": self.key,
            "names": list(self.names),
            "horizon": self.horizon,
            "settings": _settings_json(self.settings),
            "meta": self.meta,
        }

        def write(tmp: Path) -> None:
            with open(tmp, "wb") as fh:
                np.savez(
                    fh,
                    values=self.values,
                    target=self.target,
                    lower=np.asarray(self.lower),
                    upper=np.asarray(self.upper),
                    header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8),
                )

        atomic_write(path, write)

    @classmethod
    def load(cls, path: Path, settings: ViabilitySettings) -> ViabilityKernel | None:
        """Read a cache file; ``None`` if absent or unreadable (a broken file is recomputed)."""
        try:
            with np.load(path) as data:
                header = json.loads(bytes(data["header"]).decode())
                if header.get("format") != _FORMAT:
                    return None
                kernel = cls(
                    key=header["key"],
                    names=tuple(header["names"]),
                    lower=np.asarray(data["lower"], dtype=np.float64),
                    upper=np.asarray(data["upper"], dtype=np.float64),
                    values=np.asarray(data["values"], dtype=np.float64),
                    target=np.asarray(data["target"], dtype=np.float64),
                    horizon=float(header["horizon"]),
                    settings=settings,
                    meta={**header.get("meta", {}), "from_cache": True},
                )
        except (OSError, ValueError, KeyError, json.JSONDecodeError):
            return None
        return kernel


def _node_slopes(values: FloatArray, spacings: FloatArray) -> FloatArray:
    """Per node and state, the larger one-sided difference quotient ``|dV/dx_i|`` (grid + (n,))."""
    out = np.zeros((*values.shape, values.ndim))
    for i in range(values.ndim):
        d = np.abs(np.diff(values, axis=i)) / spacings[i]
        pad_lo = [(0, 0)] * values.ndim
        pad_hi = [(0, 0)] * values.ndim
        pad_lo[i] = (1, 0)
        pad_hi[i] = (0, 1)
        out[..., i] = np.maximum(np.pad(d, pad_lo, mode="edge"), np.pad(d, pad_hi, mode="edge"))
    return out


def _settings_json(s: ViabilitySettings) -> dict[str, Any]:
    return {"grid": list(s.grid) if s.grid else None, "horizon": s.horizon, "accuracy": s.accuracy, "robust": s.robust}


# -- cache -------------------------------------------------------------------------------
def cache_dir() -> Path:
    """``$PTZCBF_BENCH_VIABILITY_DIR``, else ``$XDG_CACHE_HOME/ptzcbf_bench/viability`` (default ``~/.cache``)."""
    env = os.environ.get("PTZCBF_BENCH_VIABILITY_DIR")
    if env:
        return Path(env)
    return Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "ptzcbf_bench" / "viability"


def _versions() -> dict[str, str]:
    out = {}
    for dist in _KEY_DISTRIBUTIONS:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


# -- the problem on the grid ---------------------------------------------------------------
@dataclass
class _Problem:
    """Everything the solver needs, as numpy arrays at the grid's nodes."""

    names: tuple[str, ...]
    lower: FloatArray
    upper: FloatArray
    shape: tuple[int, ...]
    target: FloatArray  # grid
    f: FloatArray  # grid + (n,)
    g: FloatArray  # grid + (n, m)
    u_lo: FloatArray
    u_hi: FloatArray
    gd: FloatArray  # grid + (n, k)
    d_lo: FloatArray
    d_hi: FloatArray
    horizon: float
    key_content: dict[str, Any]

    def key(self) -> str:
        h = hashlib.sha256(json.dumps(self.key_content, sort_keys=True, allow_nan=False).encode())
        for arr in (self.target, self.f, self.g, self.gd):
            h.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
        return h.hexdigest()[:24]


def _box_for(case: Case, box: Mapping[str, tuple[float, float]] | None) -> tuple[FloatArray, FloatArray]:
    """The grid's box: ``box`` entries, else ``system.viability_box()``, ``state_bounds()``, a padded hull of x0."""
    system = case.system
    names = system.state_names
    lo = hi = None
    for hook in ("viability_box", "state_bounds"):
        fn = getattr(system, hook, None)
        got = fn() if callable(fn) else None
        if got is not None:
            lo, hi = (np.asarray(v, dtype=np.float64).copy() for v in got)
            break
    if lo is None or hi is None:  # the hull of x0, padded as verify's derive_box pads it
        x0 = np.asarray(case.x0, dtype=np.float64)
        pad = np.maximum(np.abs(x0), 1.0)
        lo, hi = x0 - pad, x0 + pad
        lo = np.where(x0 > 0, np.maximum(lo, 0.0), lo)
    for name, (a, b) in dict(box or {}).items():
        if name not in names:
            raise InvalidArgument("--box", name, f"not a state; states: {', '.join(names)}")
        i = names.index(name)
        lo[i], hi[i] = float(a), float(b)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise InvalidArgument("box", {n: (a, b) for n, a, b in zip(names, lo, hi)}, "need finite lo < hi per state")
    return lo, hi


def _problem(case: Case, settings: ViabilitySettings, box: Mapping[str, tuple[float, float]] | None) -> _Problem:
    system, spec = case.system, case.spec
    n, m = system.n, system.m
    if n > MAX_STATES:
        raise InvalidArgument(
            "system",
            system.name,
            f"has {n} states; viability grids are limited to {MAX_STATES} states (MAX_STATES): "
            f"a grid of {n} dimensions is too large to compute",
        )
    inputs = spec.inputs
    if inputs.lower is None or inputs.upper is None:
        raise InvalidArgument("inputs", inputs.row_names, "the viability grid needs a box input set (InputSet.box)")
    declared = getattr(system, "viability_grid", None)
    default = declared() if callable(declared) else None
    shape = tuple(int(v) for v in (settings.grid or default or (DEFAULT_POINTS[n],) * n))
    if len(shape) != n:
        raise InvalidArgument("grid", shape, f"expected {n} sizes, one per state ({', '.join(system.state_names)})")
    lo, hi = _box_for(case, box)
    axes = [np.linspace(a, b, k) for a, b, k in zip(lo, hi, shape)]
    X = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    flat = X.reshape(-1, n)
    target = -np.asarray(spec.safe.value(flat), dtype=np.float64).reshape(shape)
    fx = np.asarray(system.f(flat), dtype=np.float64).reshape((*shape, n))
    gx = np.asarray(system.g(flat), dtype=np.float64).reshape((*shape, n, m))
    dist = _disturbance(system) if settings.robust else None
    if settings.robust and dist is None:
        raise InvalidArgument("robust", True, f"system {system.name!r} declares no bounded disturbance")
    if dist is None:
        gd = np.zeros((*shape, n, 1))
        d_lo = d_hi = np.zeros(1)
    else:
        Gd, d_lo, d_hi = dist
        gd = np.broadcast_to(Gd, (*shape, *Gd.shape)).copy()
    for label, arr in (("h_s", target), ("f", fx), ("g", gx)):
        if not np.all(np.isfinite(arr)):
            raise InvalidArgument(label, "non-finite", "not finite at some grid node; narrow the box (--box)")
    horizon = float(settings.horizon if settings.horizon is not None else case.horizon)
    content = {
        "format": _FORMAT,
        "system": f"{type(system).__module__}.{type(system).__qualname__}",
        "params": {k: float(v) for k, v in system.params.items()},
        "states": list(system.state_names),
        "inputs": {"lower": inputs.lower.tolist(), "upper": inputs.upper.tolist()},
        "disturbance": None if dist is None else {"lower": d_lo.tolist(), "upper": d_hi.tolist()},
        "box": {"lower": lo.tolist(), "upper": hi.tolist()},
        "grid": list(shape),
        "horizon": horizon,
        "accuracy": settings.accuracy,
        "versions": _versions(),
    }
    return _Problem(
        system.state_names, lo, hi, shape, target, fx, gx, inputs.lower, inputs.upper, gd, d_lo, d_hi, horizon, content
    )


def _disturbance(system: ControlAffineSystem) -> tuple[FloatArray, FloatArray, FloatArray] | None:
    hook = getattr(system, "viability_disturbance", None)
    got = hook() if callable(hook) else None
    if got is None:
        return None
    Gd, lo, hi = (np.asarray(v, dtype=np.float64) for v in got)
    return Gd.reshape(system.n, -1), lo.reshape(-1), hi.reshape(-1)


def _solve(problem: _Problem, settings: ViabilitySettings, progress: ProgressFn | None) -> FloatArray:
    """Run hj-reachability from ``t = 0`` back to ``-horizon``; ``V`` at the nodes."""
    import hj_reachability as hj
    import jax.numpy as jnp

    n, m = len(problem.names), problem.u_lo.shape[0]
    k = problem.d_lo.shape[0]

    class GridDynamics(hj.ControlAndDisturbanceAffineDynamics):
        """``f``, ``g``, ``G_d`` read from the node's carried coordinates (state, f, g, G_d)."""

        def open_loop_dynamics(self, state: Any, time: Any) -> Any:
            return state[n : 2 * n]

        def control_jacobian(self, state: Any, time: Any) -> Any:
            return state[2 * n : 2 * n + n * m].reshape(n, m)

        def disturbance_jacobian(self, state: Any, time: Any) -> Any:
            return state[2 * n + n * m :].reshape(n, k)

    dynamics = GridDynamics(
        "max",
        "min",
        hj.sets.Box(jnp.asarray(problem.u_lo), jnp.asarray(problem.u_hi)),
        hj.sets.Box(jnp.asarray(problem.d_lo), jnp.asarray(problem.d_hi)),
    )
    grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(jnp.asarray(problem.lower), jnp.asarray(problem.upper)), problem.shape
    )
    shape = problem.shape
    carried = np.concatenate(
        [
            np.asarray(grid.states, dtype=np.float64),
            problem.f,
            problem.g.reshape((*shape, n * m)),
            problem.gd.reshape((*shape, n * k)),
        ],
        axis=-1,
    )
    grid = grid.replace(states=jnp.asarray(carried, dtype=grid.states.dtype))
    target = jnp.asarray(problem.target, dtype=grid.states.dtype)
    solver_settings = hj.SolverSettings.with_accuracy(
        settings.accuracy, value_postprocessor=lambda t, v: jnp.minimum(v, target)
    )
    values = target
    chunks = int(settings.chunks)
    for i in range(chunks):
        t0, t1 = -problem.horizon * i / chunks, -problem.horizon * (i + 1) / chunks
        values = hj.step(solver_settings, dynamics, grid, t0, values, t1, progress_bar=False)
        values.block_until_ready()
        if progress is not None:
            progress(problem.horizon * (i + 1) / chunks, problem.horizon)
    return np.asarray(values, dtype=np.float64)


# -- entry points ----------------------------------------------------------------------------
def kernel_for_case(
    case: Case,
    settings: ViabilitySettings | None = None,
    *,
    box: Mapping[str, tuple[float, float]] | None = None,
    cache: bool = True,
    compute: bool = True,
    progress: ProgressFn | None = None,
) -> ViabilityKernel | None:
    """The viability kernel of the case's S_s over its box: from the cache, else computed (and cached).

    Parameters
    ----------
    case : Case
        Its system (``f``, ``g``, parameters), spec (``h_s``, a box input set) and horizon are used.
    settings : ViabilitySettings, optional
    box : mapping of str to (float, float), optional
        Per state name the grid's range (state units), over the system's ``viability_box()``.
    cache : bool
        Read and write the disk cache (:func:`cache_dir`).
    compute : bool
        ``False``: return ``None`` unless the cache holds the kernel (jax is never imported then).
    progress : callable, optional
        ``progress(done_s, total_s)`` after each chunk of the horizon.

    Raises
    ------
    InvalidArgument
        More than :data:`MAX_STATES` states, a non-box input set, a bad box or grid.
    """
    settings = settings or ViabilitySettings()
    problem = _problem(case, settings, box)
    key = problem.key()
    path = cache_dir() / f"{key}.npz"
    if cache:
        got = ViabilityKernel.load(path, settings)
        if got is not None and got.key == key:
            return got
    if not compute:
        return None
    start = time.perf_counter()
    values = _solve(problem, settings, progress)
    kernel = ViabilityKernel(
        key=key,
        names=problem.names,
        lower=problem.lower,
        upper=problem.upper,
        values=values,
        target=problem.target,
        horizon=problem.horizon,
        settings=settings,
        meta={
            "compute_s": round(time.perf_counter() - start, 3),
            "versions": problem.key_content["versions"],
            "robust": settings.robust,
            "from_cache": False,
        },
    )
    if cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        kernel.save(path)
    return kernel


def kernel_for_scenario(
    scenario: Scenario,
    overrides: Mapping[str, Any] | None = None,
    settings: ViabilitySettings | None = None,
    **kwargs: Any,
) -> ViabilityKernel | None:
    """:func:`kernel_for_case` on the scenario's first case (its system and spec: the swept value only moves x0
    or a disturbance the kernel does not model)."""
    return kernel_for_case(scenario.cases(overrides)[0], settings, **kwargs)


def spec_envelope(case: Case, x: FloatArray) -> FloatArray | None:
    """The system's declared closed-form envelope at states ``x`` (B, n) for the case's spec, or ``None``."""
    hook = getattr(case.system, "viability_envelope", None)
    if not callable(hook):
        return None
    got = hook(np.atleast_2d(np.asarray(x, dtype=np.float64)), case.spec)
    return None if got is None else np.asarray(got, dtype=np.float64)


def envelope_agreement(
    case: Case, kernel: ViabilityKernel, count: int = 10_000, seed: int = 0, *, cache: bool = True
) -> dict[str, Any] | None:
    """The grid against the system's declared envelope on ``count`` uniform points of S_s in the kernel's box.

    Returns ``None`` when the system declares no envelope for the case's spec. Otherwise ``points``, ``agree``
    (share with the same sign of V and the envelope), ``disagree``, ``disagree_outside_band`` (disagreements
    with ``|V| > bound``) and ``max_abs_error`` (units of ``-h_s``); cached beside the kernel.
    """
    path = cache_dir() / f"{kernel.key}.envelope.{count}.{seed}.json"
    if cache and path.exists():
        try:
            got: dict[str, Any] = json.loads(path.read_text())
            return got
        except (OSError, ValueError):
            pass
    rng = np.random.default_rng(seed)
    parts: list[FloatArray] = []
    for _ in range(100):
        X = rng.uniform(kernel.lower, kernel.upper, size=(2 * count, len(kernel.names)))
        parts.append(X[np.asarray(case.spec.safe.value(X)) <= 0.0])
        if sum(len(p) for p in parts) >= count:
            break
    X = np.concatenate(parts)[:count]
    env = spec_envelope(case, X) if len(X) else None
    if env is None:
        return None
    V, bound, _ = kernel.evaluate(X)
    dis = (V >= 0) != (env >= 0)
    out = {
        "points": len(X),
        "agree": float(1.0 - dis.mean()),
        "disagree": int(dis.sum()),
        "disagree_outside_band": int(np.sum(np.abs(V[dis]) > bound[dis])),
        "max_abs_error": float(np.max(np.abs(V - env))),
    }
    if cache:
        from ptzcbf_bench.engine.io import atomic_write

        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda tmp: tmp.write_text(json.dumps(out)))
    return out


def parse_grid(text: str, n: int | None = None) -> tuple[int, ...]:
    """``--grid N,N,N`` (or one ``N`` for every state when ``n`` is given)."""
    try:
        sizes = tuple(int(t) for t in text.split(","))
    except ValueError:
        raise InvalidArgument("--grid", text, "expected comma-separated integers, e.g. 61,31,101") from None
    if n is not None and len(sizes) == 1:
        sizes = sizes * n
    return sizes


def parse_box(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    """``--box NAME=LO:HI`` items (state units)."""
    out: dict[str, tuple[float, float]] = {}
    for item in items:
        name, _, rng = item.partition("=")
        lo, sep, hi = rng.partition(":")
        try:
            pair = (float(lo), float(hi))
        except ValueError:
            pair = None
        if not name.strip() or not sep or pair is None or not pair[0] < pair[1]:
            raise InvalidArgument("--box", item, "expected NAME=LO:HI with LO < HI, e.g. D=0:200")
        out[name.strip()] = pair
    return out
