"""The viability problem on a grid and its solution with hj-reachability (behind :mod:`.kernel`).

``_problem`` evaluates ``f``, ``g``, ``h_s`` and the input box at the grid's nodes, with the content of the
cache key; ``_solve`` runs hj-reachability on it (jax is imported only there).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.scenario import Case
from ptzcbf_bench.model.system import ControlAffineSystem
from ptzcbf_bench.model.version import package_versions
from ptzcbf_bench.viability.settings import _FORMAT, DEFAULT_POINTS, MAX_STATES, ProgressFn, ViabilitySettings

_KEY_DISTRIBUTIONS = ("numpy", "jax", "jaxlib", "hj-reachability")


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
        "versions": package_versions(_KEY_DISTRIBUTIONS),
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
