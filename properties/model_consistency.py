"""``model_consistency``: the plant, the model the method sees, and the spec agree with themselves.

Audits every other claim rests on, without simulation:

- **plant vs model**: ``dynamics(x, u)`` (what the engines integrate) against ``f(x) + g(x) u`` (what
  the rows are built from) at sampled states and inputs of ``U`` (:func:`input_samples`);
- **spec gradients**: every spec function's ``grad`` (and ``hess``) against central differences of
  its ``value`` (``grad``), the differences' error estimate in the tolerance;
- **applied input vs QP optimum**: :func:`applied_input_mismatch` on verify's
  :class:`~ptzcbf_bench.model.controller.QPController` at the scenario's ``x0``.

Signatures: ``"plant dynamics disagrees with f + g u"``, ``"spec function 'h_s': its gradient
disagrees with its values"`` (or ``its Hessian ... its gradient``), ``"the applied input differs
from the QP optimum"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.controller import QPController
from ptzcbf_bench.verify.consistency import (
    PLANT_RTOL,
    applied_input_mismatch,
    fd_directional,
    gradient_mismatch,
    hessian_mismatch,
    input_samples,
    model_fault,
    plant_mismatch,
)
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, property_check, survey_items
from ptzcbf_bench.verify.evaluation import Finding

__all__ = [
    "applied_input_mismatch",
    "fd_directional",
    "gradient_mismatch",
    "hessian_mismatch",
    "model_consistency",
    "model_fault",
    "plant_mismatch",
]

N_STATES = 48
"""Sampled states per case (fixed seed), besides the scenario's ``x0``."""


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
        found = [got for u in input_samples(spec, rng) if (got := plant_mismatch(system, x, u)) is not None]
        worst_plant = max(found, key=lambda got: got[0], default=None)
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
