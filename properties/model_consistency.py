"""``model_consistency``: the plant, the model the method sees, and the spec agree with themselves.

Self-consistency audits that every other claim rests on, run without any simulation:

- **plant vs model**: the system's ``dynamics(x, u)`` (what the engines integrate) against
  ``f(x) + g(x) u`` (what every method builds its rows from) at sampled states and inputs of
  ``U`` (its vertices and midpoint for a box, ``0`` and random points otherwise). A ``dynamics``
  with a mass 10 % off the ``f``, ``g`` the method sees passes every run-based check with a
  margin; here it fails, naming the state component and the relative error;
- **spec gradients**: every spec function's ``grad`` against central differences of its
  ``value`` (and ``hess``, where given, against differences of ``grad``), with the differences'
  own error estimate (the step halved) in the tolerance. A wrong ``grad_h_s`` is the spec's
  fault: ``qp_encodes_conditions`` names this audit instead of the method's row;
- **applied input vs QP optimum**: :func:`applied_input_mismatch` compares what a controller
  applies with the solver's optimum of the same QP (a controller that post-processes). Verify's
  runs use :class:`~ptzcbf_bench.model.controller.QPController`, audited here at the scenario's
  ``x0``; a user's own controller is audited with the function.

Signatures: ``"plant dynamics disagrees with f + g u"``, ``"spec function 'h_s': its gradient
disagrees with its values"``, ``"spec function 'h_s': its Hessian disagrees with its gradient"``,
``"the applied input differs from the QP optimum"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.controller import QPController
from ptzcbf_bench.model.spec import SetFunction, Spec
from ptzcbf_bench.model.system import ControlAffineSystem
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, property_check, survey_items
from ptzcbf_bench.verify.evaluation import Finding

__all__ = [
    "GRAD_TOL",
    "PLANT_RTOL",
    "applied_input_mismatch",
    "fd_directional",
    "gradient_mismatch",
    "hessian_mismatch",
    "model_consistency",
    "plant_mismatch",
]

PLANT_RTOL = 1e-9
"""``dynamics`` may differ from ``f + g u`` by this much of the terms' magnitude (a faster equivalent)."""
GRAD_TOL = 1e-6
"""Relative tolerance of a gradient entry against its finite difference (plus 10x the difference's error)."""
FD_STEP = 1e-5
"""Relative step of the central differences (of ``1 + max|x|``)."""
N_STATES = 48
"""Sampled states per case (fixed seed), besides the scenario's ``x0``."""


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


# -- the property ----------------------------------------------------------------------------
def _inputs(spec: Spec, rng: np.random.Generator) -> list[FloatArray]:
    U = spec.inputs
    if U.lower is not None and U.upper is not None:
        lo, hi = np.asarray(U.lower, dtype=np.float64), np.asarray(U.upper, dtype=np.float64)
        return [lo, hi, 0.5 * (lo + hi), lo + rng.random(lo.size) * (hi - lo)]
    return [np.zeros(U.m)]


def _states(ctx: CheckContext, rng: np.random.Generator) -> list[tuple[dict[str, float], FloatArray]]:
    out = [(o, np.asarray(ctx.case(o).x0, dtype=np.float64)) for o in ctx.sweep_overrides(5)]
    box = ctx.box
    out += [({}, box.lower + rng.random(box.n) * box.span) for _ in range(N_STATES)]
    return out


def _evaluations(ctx: CheckContext) -> list[Evaluation]:
    rng = np.random.default_rng(ctx.seed)
    evs: list[Evaluation] = []
    for overrides, x in _states(ctx, rng):
        case = ctx.case(overrides)
        system, spec = case.system, case.spec
        names = tuple(system.state_names)
        worst_plant = None
        for u in _inputs(spec, rng):
            got = plant_mismatch(system, x, u)
            if got is not None and (worst_plant is None or got[0] > worst_plant[0]):
                worst_plant = got
        ev = Evaluation(worst_plant is not None, "plant vs model, relative", worst_plant[0] if worst_plant else 0.0,
                        PLANT_RTOL, state=x, parameters=dict(overrides), details={"audit": "plant"})  # fmt: skip
        if worst_plant is not None:
            ev.details["cause"] = worst_plant[1]
            ev.signature = "plant dynamics disagrees with f + g u"
        evs.append(ev)
        for fn in (spec.goal, spec.safe):
            audits = (("gradient", gradient_mismatch(fn, x, names)), ("Hessian", hessian_mismatch(fn, x, names)))
            for kind, why in audits:
                ev = Evaluation(why is not None, f"spec {kind} vs differences", float(why is not None), 0.0, state=x,
                                parameters=dict(overrides), details={"audit": f"spec {fn.name} {kind}"})  # fmt: skip
                if why is not None:
                    ev.details["cause"] = why + " (a spec fault, not the method's)"
                    other = "values" if kind == "gradient" else "gradient"
                    ev.signature = f"spec function {fn.name!r}: its {kind} disagrees with its {other}"
                evs.append(ev)
    return evs


def _controller_evaluations(ctx: CheckContext) -> list[Evaluation]:
    out = []
    for o in ctx.sweep_overrides(3):
        case = ctx.case(o)
        ctrl = QPController(ctx.method_for(case), ctx.new_solver(), on_failure="hold")
        x = np.asarray(case.x0, dtype=np.float64)
        why = applied_input_mismatch(ctrl, x, 0.0)
        ev = Evaluation(why is not None, "applied input vs QP optimum", float(why is not None), 0.0, state=x, time=0.0,
                        parameters=dict(o), details={"audit": "controller"})  # fmt: skip
        if why is not None:
            ev.details["cause"] = why
            ev.signature = "the applied input differs from the QP optimum"
        out.append(ev)
    return out


@property_check(
    "model_consistency",
    claim="the plant integrates the model the method sees (dynamics(x, u) = f(x) + g(x) u), every spec gradient "
    "(and Hessian) matches differences of its function, and the applied input is the QP's optimum",
    reference="self-consistency of the model (SPEC conventions)",
)
def model_consistency(ctx: CheckContext) -> Outcome:
    evs = _evaluations(ctx) + _controller_evaluations(ctx)
    stats = survey_items(evs, lambda e: e)
    findings = [Finding(s, ev, stats.by_signature[s]) for s, ev in stats.worst_by_signature.items()]
    statistics: dict[str, Any] = {"audits": stats.to_dict()}
    if not findings:
        return Outcome(
            "holds",
            note=f"plant = model, spec gradients = differences, applied input = QP optimum at {stats.examples} audits",
            statistics=statistics,
        )
    for f in findings:
        f.cause = str(f.evaluation.details.get("cause", f.signature))
    note = f"{stats.failures}/{stats.examples} audits disagree: "
    note += "; ".join(f"{f.signature} ({f.count})" for f in findings)
    return Outcome("fails", note=note, statistics=statistics, findings=findings)


def model_fault(system: ControlAffineSystem, spec: Spec, x: FloatArray) -> str | None:
    """The first self-consistency fault at ``x`` (spec gradients, then the plant at ``U``'s vertices), or None.

    What later causes name: "``... (model_consistency: <this>)``".
    """
    names = tuple(system.state_names)
    for fn in (spec.safe, spec.goal):
        why = gradient_mismatch(fn, x, names)
        if why is not None:
            return why
    for u in _inputs(spec, np.random.default_rng(0))[:3]:
        got = plant_mismatch(system, x, u)
        if got is not None:
            return got[1]
    return None
