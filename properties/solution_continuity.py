"""``solution_continuity``: Theorem 2 / Assumption 6 — x -> z*(x) is (locally Lipschitz) continuous.

Each example is a pair ``x, x + s`` inside S_s at one time ``t``, the step ``s`` a
drawn direction scaled by the sampling box, of relative length ``10^-6 .. 0.3``
(shortened until the far end is inside S_s too). The distance of two solutions
is ``max_i |z_i - z'_i| / (1 + max(|z|_inf, |z'|_inf))``.

- The local Lipschitz estimate ``distance / (relative length)`` is recorded for
  every pair (statistics ``lipschitz_max``, ``lipschitz_median``).
- A pair whose solutions differ by more than ``jump_tol`` is bisected (following
  the half with the larger change) until the two ends are ``1e-13`` apart
  (relative to the box): a continuous ``z*`` has then changed by next to nothing,
  a discontinuous one still jumps. A jump that persists fails the claim; the
  cause compares the rows that are switched off or tight on either side.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from hypothesis import strategies as st
from hypothesis import target

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.method import Method
from ptzcbf_bench.verify.core import CheckContext, Evaluation, Outcome, check_points, property_check, tight_rows
from ptzcbf_bench.verify.strategies import case_states, unit_vectors

__all__ = ["solution_continuity"]

MIN_WIDTH = 1e-13


def _dist(z0: FloatArray, z1: FloatArray) -> float:
    return float(np.max(np.abs(z1 - z0)) / (1.0 + max(np.max(np.abs(z0)), np.max(np.abs(z1)))))


def _pairs(ctx: CheckContext) -> st.SearchStrategy[Any]:
    return st.tuples(
        case_states(ctx.scenario, where="interior", case_of=ctx.case, box=ctx.box),
        unit_vectors(ctx.box.n),
        st.floats(-6.0, np.log10(0.3)),
    )


def _eval(ctx: CheckContext, example: Any, jump_tol: float, lip: list[float]) -> Evaluation | None:
    (overrides, x0, t), d, expo = example
    method = ctx.method(overrides)
    h = method.spec.safe
    step = (10.0**expo) * d * np.maximum(ctx.box.span, 1e-12)
    for _ in range(60):
        if float(h.value(x0 + step)) < 0:
            break
        step = step / 2
    else:
        return None
    rel_len = float(np.max(np.abs(step) / np.maximum(ctx.box.span, 1e-12)))

    def z_at(s: float) -> FloatArray | None:
        _, sol = ctx.solve(method, x0 + s * step, t)
        return sol.z.copy() if sol.found else None

    za, zb = z_at(0.0), z_at(1.0)
    if za is None or zb is None:
        return None
    D = _dist(za, zb)
    lip.append(D / rel_len)
    target(D, label="pair distance")  # long pairs with large changes straddle switches
    a, b = 0.0, 1.0
    jump = 0.0
    if jump_tol < D:
        while True:
            if (b - a) * rel_len < MIN_WIDTH:
                jump = _dist(za, zb)
                break
            m = 0.5 * (a + b)
            zm = z_at(m)
            if zm is None:
                return None
            da, db = _dist(za, zm), _dist(zm, zb)
            if max(da, db) <= jump_tol:
                break
            if da >= db:
                b, zb = m, zm
            else:
                a, za = m, zm
    failed = jump > jump_tol
    xa, xb = x0 + a * step, x0 + b * step
    details: dict[str, Any] = {"pair_distance": D, "relative_length": rel_len, "lipschitz_estimate": D / rel_len}
    if failed:
        details.update(_sides(ctx, method, xa, xb, t, za, zb))
    return Evaluation(
        failed,
        "jump of z* across a vanishing step (relative)",
        jump,
        jump_tol,
        state=xb if failed else x0,
        time=t,
        parameters=dict(overrides),
        details=details,
    )


def _sides(
    ctx: CheckContext, method: Method, xa: FloatArray, xb: FloatArray, t: float, za: FloatArray, zb: FloatArray
) -> dict[str, Any]:
    qa, _ = ctx.solve(method, xa, t)
    qb, _ = ctx.solve(method, xb, t)
    off_a = [qa.row_names[i] for i in np.flatnonzero(~np.isfinite(qa.b))]
    off_b = [qb.row_names[i] for i in np.flatnonzero(~np.isfinite(qb.b))]
    return {
        "x_left": xa.tolist(),
        "x_right": xb.tolist(),
        "z_left": za.tolist(),
        "z_right": zb.tolist(),
        "rows_off_left": off_a,
        "rows_off_right": off_b,
        "tight_left": tight_rows(qa, za),
        "tight_right": tight_rows(qb, zb),
        "h_s": float(method.spec.safe.value(xb)),
    }


def _cause(ev: Evaluation, names: tuple[str, ...]) -> str:
    d = ev.details
    vars_ = ", ".join(f"{n}: {a:.4g} -> {b:.4g}" for n, a, b in zip(names, d["z_left"], d["z_right"]) if a != b)
    if d["rows_off_left"] != d["rows_off_right"]:
        switched = sorted(set(d["rows_off_left"]) ^ set(d["rows_off_right"]))
        return (
            f"z* jumps ({vars_}) where the method switches row(s) {switched} off (b = +inf) at h_s = {d['h_s']:.6g}: "
            f"a switching rule (e.g. the safety-priority switch s_bar), outside QP (28) and Theorem 2"
        )
    return (
        f"z* jumps ({vars_}) where the active set changes from {d['tight_left']} to {d['tight_right']}: "
        f"strict complementarity (Assumption 4) fails or the QP is degenerate there"
    )


@property_check(
    "solution_continuity",
    claim="x -> z*(x) is continuous on Int(S_s) (a local Lipschitz estimate on nearby pairs; no jumps)",
    reference="Thm 2, Assumption 6",
)
def solution_continuity(ctx: CheckContext, jump_tol: float | None = None) -> Outcome:
    tol = jump_tol if jump_tol is not None else (1e-4 if ctx.exact_solver else 1e-2)
    lip: list[float] = []
    found, stats = check_points(ctx, _pairs(ctx), lambda e: _eval(ctx, e, tol, lip))
    finite = [v for v in lip if np.isfinite(v)]
    stats["lipschitz_max"] = max(finite, default=float("nan"))
    stats["lipschitz_median"] = float(np.median(finite)) if finite else float("nan")
    stats["jump_tol"] = tol
    note = (
        f"local Lipschitz estimate (relative z per relative x): median {stats['lipschitz_median']:.3g}, "
        f"max {stats['lipschitz_max']:.3g}"
    )
    if found is None:
        return Outcome("holds", note=note, statistics=stats)
    names = ctx.method().var_names
    return Outcome("fails", counterexample=found, cause=_cause(found, names), note=note, statistics=stats)
