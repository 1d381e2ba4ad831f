"""Self-consistency audits of a model: the plant against ``f + g u``, spec gradients against their functions.

The arithmetic of the property ``model_consistency``, here so that :func:`annotate` can name a fault in
every failing cause: a cause read off a plant that is not its model is not the method's.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.spec import SetFunction, Spec
from ptzcbf_bench.model.system import ControlAffineSystem

__all__ = [
    "FD_STEP",
    "GRAD_TOL",
    "PLANT_RTOL",
    "annotate",
    "applied_input_mismatch",
    "fd_directional",
    "gradient_mismatch",
    "hessian_mismatch",
    "input_samples",
    "model_fault",
    "plant_mismatch",
]

SELF_NAMED = frozenset({"model_consistency", "qp_encodes_conditions"})
"""Checks whose causes name the audit themselves."""

PLANT_RTOL = 1e-9
"""``dynamics`` may differ from ``f + g u`` by this much of the terms' magnitude (a faster equivalent)."""
GRAD_TOL = 1e-6
"""Relative tolerance of a gradient entry against its finite difference (plus 10x the difference's error)."""
FD_STEP = 1e-5
"""Relative step of the central differences (of ``1 + max|x|``)."""


def fd_directional(fn: Any, x: FloatArray, v: FloatArray) -> tuple[float, float]:
    """``d/ds fn(x + s v)`` at ``s = 0`` by central differences, and an estimate of its error.

    The error estimate is the difference to the central difference with twice the step (three
    times the leading truncation error) plus the rounding of the values over the step.
    """
    nv = float(np.max(np.abs(v)))
    if nv == 0.0:
        return 0.0, 0.0
    eps = FD_STEP * (1.0 + float(np.max(np.abs(x)))) / nv
    vals = [float(fn(x + k * eps * v)) for k in (1.0, -1.0, 2.0, -2.0)]
    d1 = (vals[0] - vals[1]) / (2.0 * eps)
    d2 = (vals[2] - vals[3]) / (4.0 * eps)
    noise = 8.0 * np.finfo(float).eps * max(abs(a) for a in vals) / eps
    return d1, abs(d1 - d2) + noise


def _fd_grad(fn: Any, x: FloatArray) -> tuple[FloatArray, FloatArray]:
    pairs = [fd_directional(fn, x, np.eye(x.size)[i]) for i in range(x.size)]
    return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])


def _vec(values: FloatArray, names: tuple[str, ...]) -> str:
    return "(" + ", ".join(f"{n} = {v:.6g}" for n, v in zip(names, np.ravel(values))) + ")"


def gradient_mismatch(fn: SetFunction, x: FloatArray, names: tuple[str, ...] = ()) -> str | None:
    """Why ``fn.grad`` disagrees with central differences of ``fn.value`` at ``x`` (n,), or None."""
    x = np.asarray(x, dtype=np.float64)
    names = names or tuple(f"x{i}" for i in range(x.size))
    given = np.asarray(fn.grad(x), dtype=np.float64).reshape(x.size)
    fd, err = _fd_grad(fn.value, x)
    tol = GRAD_TOL * (np.abs(fd) + np.abs(given)) + 10.0 * err + 1e-300
    bad = np.abs(given - fd) > tol
    if not np.any(bad):
        return None
    i = int(np.argmax(np.abs(given - fd) / tol))
    return (
        f"the spec's grad {fn.name} disagrees with central differences of {fn.name} at x = {_vec(x, names)}: "
        f"d{fn.name}/d{names[i]} = {given[i]:.6g} given, {fd[i]:.6g} from the values "
        f"(entries {[names[j] for j in np.flatnonzero(bad)]})"
    )


def hessian_mismatch(fn: SetFunction, x: FloatArray, names: tuple[str, ...] = ()) -> str | None:
    """Why ``fn.hess`` (if given) disagrees with central differences of ``fn.grad`` at ``x``, or None."""
    if fn.hess is None:
        return None
    x = np.asarray(x, dtype=np.float64)
    n = x.size
    names = names or tuple(f"x{i}" for i in range(n))
    given = np.asarray(fn.hess(x), dtype=np.float64).reshape(n, n)
    worst: tuple[float, int, int, float, float] | None = None
    for j in range(n):
        for i in range(n):
            d, e = fd_directional(lambda z, i=i: np.asarray(fn.grad(z)).reshape(n)[i], x, np.eye(n)[j])
            tol = GRAD_TOL * (abs(d) + abs(given[i, j])) + 10.0 * e + 1e-300
            r = abs(given[i, j] - d) / tol
            if r > 1.0 and (worst is None or r > worst[0]):
                worst = (r, i, j, given[i, j], d)
    if worst is None:
        return None
    _, i, j, g, d = worst
    return (
        f"the spec's hess {fn.name} disagrees with central differences of grad {fn.name} at x = {_vec(x, names)}: "
        f"d2{fn.name}/d{names[i]}d{names[j]} = {g:.6g} given, {d:.6g} from the gradient"
    )


def plant_mismatch(system: ControlAffineSystem, x: FloatArray, u: FloatArray) -> tuple[float, str] | None:
    """``(relative error, why)`` if ``system.dynamics(x, u)`` differs from ``f(x) + g(x) u``, else None."""
    x = np.asarray(x, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64).reshape(system.m)
    fx = np.asarray(system.f(x), dtype=np.float64).reshape(system.n)
    gx = np.asarray(system.g(x), dtype=np.float64).reshape(system.n, system.m)
    model = fx + gx @ u
    plant = np.asarray(system.dynamics(x, u), dtype=np.float64).reshape(system.n)
    mag = np.abs(fx) + np.abs(gx) @ np.abs(u)
    tol = PLANT_RTOL * mag + 1e-300
    diff = np.abs(plant - model)
    if not np.any(diff > tol):
        return None
    i = int(np.argmax(diff / tol))
    rel = float(diff[i] / max(mag[i], 1e-300))
    name = system.state_names[i]
    return rel, (
        f"the plant's dynamics(x, u) disagrees with the model f(x) + g(x) u that the method's rows are built from: "
        f"d{name}/dt = {plant[i]:.8g} integrated vs {model[i]:.8g} modelled ({100.0 * rel:.3g} % of the terms) at "
        f"x = {_vec(x, system.state_names)}, u = {_vec(u, system.input_names)}"
    )


def applied_input_mismatch(controller: Any, x: FloatArray, t: float, k: int = 0) -> str | None:
    """Why the input ``controller(x, k, t)`` applies differs from the optimum of its QP, or None.

    ``controller`` is a :class:`~ptzcbf_bench.model.controller.QPController` (or a subclass): its
    ``solve(x, t)`` gives the QP and the solver's answer; a step whose solve failed (the failure
    policy decides the input then) is not judged.
    """
    _, sol = controller.solve(np.asarray(x, dtype=np.float64), float(t))
    if not sol.found:
        return None
    m = controller.m
    if hasattr(controller, "reset"):
        controller.reset()
    u, _ = controller(np.asarray(x, dtype=np.float64), k, float(t))
    opt = np.asarray(sol.z[:m], dtype=np.float64)
    u = np.asarray(u, dtype=np.float64).reshape(m)
    tol = 1e-9 * (1.0 + np.abs(opt))
    if np.all(np.abs(u - opt) <= tol):
        return None
    names = controller.method.system.input_names
    return (
        f"the controller applies u = {_vec(u, names)} where the QP's optimum is {_vec(opt, names)} "
        f"at t = {float(t):.6g} s: it post-processes the QP's answer, so no claim about the QP holds for the run"
    )


def input_samples(spec: Spec, rng: np.random.Generator) -> list[FloatArray]:
    """Inputs to audit the plant at: a box's corners, midpoint and a random point; else ``0``."""
    U = spec.inputs
    if U.lower is not None and U.upper is not None:
        lo, hi = np.asarray(U.lower, dtype=np.float64), np.asarray(U.upper, dtype=np.float64)
        return [lo, hi, 0.5 * (lo + hi), lo + rng.random(lo.size) * (hi - lo)]
    return [np.zeros(U.m)]


def model_fault(system: ControlAffineSystem, spec: Spec, x: FloatArray) -> str | None:
    """The first self-consistency fault at ``x`` (spec gradients, then the plant at ``U``'s vertices), or None.

    What later causes name: "``... (model_consistency: <this>)``".
    """
    names = tuple(system.state_names)
    for fn in (spec.safe, spec.goal):
        why = gradient_mismatch(fn, x, names)
        if why is not None:
            return why
    for u in input_samples(spec, np.random.default_rng(0))[:3]:
        got = plant_mismatch(system, x, u)
        if got is not None:
            return got[1]
    return None


def annotate(ctx: Any, key: str, out: Any) -> Any:
    """``out`` (an :class:`~ptzcbf_bench.verify.evaluation.Outcome`) with the model's fault named in its causes.

    Only for a failing verdict of a check other than :data:`SELF_NAMED`; each finding is audited at its
    own state (the case's ``x0`` for a run without one). Never raises: an audit that cannot run says nothing.
    """
    if getattr(out, "verdict", None) != "fails" or key in SELF_NAMED:
        return out
    items = list(out.findings) or ([] if out.counterexample is None else [None])
    for f in items:
        ev = out.counterexample if f is None else f.evaluation
        try:
            case = ctx.case(dict(ev.parameters))
            x = np.asarray(case.x0 if ev.state is None else ev.state, dtype=np.float64).reshape(-1)
            fault = model_fault(case.system, case.spec, x) if x.size == case.system.n else None
        except Exception:  # noqa: BLE001 - the audit is advice on a verdict, never a new failure
            fault = None
        if fault is None:
            continue
        tag = f" [model_consistency: {fault}; fix the model before reading this cause]"
        if f is None:
            out.cause = (out.cause or "") + tag
        else:
            f.cause = (f.cause or f.signature) + tag
    if out.findings and out.cause and "[model_consistency:" not in out.cause:
        first = out.findings[0].cause
        if "[model_consistency:" in first:
            out.cause += first[first.index(" [model_consistency:") :]
    return out
