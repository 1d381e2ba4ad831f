"""The viability kernel of S_s = {h_s <= 0} on a grid, computed with hj-reachability (SPEC: "Viability").

With ``l(x) = -h_s(x)`` the value ``V(x, t)`` solves, backwards from ``V(x, 0) = l(x)``,
``min{dV/dt + max_u min_d grad V . (f(x) + g(x) u + G_d d), l(x) - V} = 0``; ``Viab = {V(x, -horizon) >= 0}``.
``f``, ``g`` and the input box are evaluated in numpy at the nodes (:mod:`~ptzcbf_bench.viability.grid`),
so a user's system needs no JAX code; a warm cache imports no jax.

Every query carries its error: ``bound(x) = error_cells * sum_i dx_i * slope_i(x)`` (grid spacing times the
value's largest one-sided difference quotient in the cell's corners); ``|V| <= bound`` is *undecided*.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.scenario import Case, Scenario
from ptzcbf_bench.viability.grid import _problem, _solve
from ptzcbf_bench.viability.settings import (
    _FORMAT,
    AVOIDABLE,
    DEFAULT_POINTS,
    MAX_STATES,
    UNAVOIDABLE,
    UNDECIDED,
    GroundTruth,
    ProgressFn,
    ViabilitySettings,
)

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
        from ptzcbf_bench.model.io import atomic_write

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
    """:func:`kernel_for_case` on the scenario's first case (a sweep moves only what the kernel does not model)."""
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

    Returns ``None`` when the system declares no envelope for the case's spec. Otherwise ``points``,
    ``envelope_decided`` (points where the envelope is not NaN: a bracket leaves some open), ``agree`` (share of
    those with the same sign of V and the envelope), ``disagree``, ``disagree_outside_band`` (with
    ``|V| > bound``) and ``max_abs_error`` (units of ``-h_s``); cached beside the kernel, keyed also by the
    envelope's source.
    """
    path = cache_dir() / f"{kernel.key}.envelope.{_envelope_source_key(case)}.{count}.{seed}.json"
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
    decided = np.isfinite(env)
    dis = decided & ((V >= 0) != (env >= 0))
    n = max(int(decided.sum()), 1)
    out = {
        "points": len(X),
        "envelope_decided": int(decided.sum()),
        "agree": float(1.0 - dis.sum() / n),
        "disagree": int(dis.sum()),
        "disagree_outside_band": int(np.sum(np.abs(V[dis]) > bound[dis])),
        "max_abs_error": float(np.max(np.abs(V - env)[decided])) if decided.any() else float("nan"),
    }
    if cache:
        from ptzcbf_bench.model.io import atomic_write

        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda tmp: tmp.write_text(json.dumps(out)))
    return out


def _envelope_source_key(case: Case) -> str:
    """A short hash of the module source of the system's ``viability_envelope`` (its helpers live beside it)."""
    import hashlib
    import inspect

    hook = getattr(type(case.system), "viability_envelope", None)
    try:
        text = inspect.getsource(inspect.getmodule(hook)) if hook is not None else ""  # type: ignore[arg-type]
    except (OSError, TypeError):
        text = getattr(hook, "__qualname__", "")
    return hashlib.sha256(text.encode()).hexdigest()[:12]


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
