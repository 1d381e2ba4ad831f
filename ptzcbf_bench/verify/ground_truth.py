"""Whose fault is a safety finding? Labels from the viability kernel (:mod:`ptzcbf_bench.viability`).

A failing example of a :data:`LABELLED` property is ``avoidable`` (inside the kernel with margin: the
method is at fault), ``unavoidable`` (outside with margin: S_s is not control invariant there) or
``undecided`` (within the grid's error). The label joins the cause signature
(``"assumption2 fails [unavoidable]"``), so an avoidable violation is a new finding beside known
unavoidable ones; an avoidable ``forward_invariance`` finding also gets its point of no return.

``$PTZCBF_BENCH_GROUND_TRUTH`` (``verify --ground-truth``): ``auto`` (default: label where the viability
cache holds the case's kernel), ``on`` (compute a missing kernel), ``off``.
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
import os
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.verify.evaluation import Evaluation, Finding, Outcome

__all__ = ["ENV", "JUDGED_BY_X0", "LABELLED", "MODES", "finish", "labelled_signature", "labelling", "mode", "wrap"]

log = logging.getLogger(__name__)

ENV = "PTZCBF_BENCH_GROUND_TRUTH"
MODES = ("auto", "on", "off")
LABELLED = ("forward_invariance", "control_sharing", "qp_feasible")
"""The properties whose findings get a ground-truth label."""
JUDGED_BY_X0 = ("forward_invariance",)
"""Properties whose run findings are judged by the run's start ``x0`` (a violation: could x0 have been kept
safe?); the others judge the finding's own state (the boundary state, the step whose QP was rejected)."""

_ACTIVE: contextvars.ContextVar[_Labeller | None] = contextvars.ContextVar("ptzcbf_ground_truth", default=None)


def mode() -> str:
    """The mode in force: ``$PTZCBF_BENCH_GROUND_TRUTH`` (``auto`` when unset)."""
    value = os.environ.get(ENV, "auto").strip().lower() or "auto"
    if value not in MODES:
        raise InvalidArgument(ENV, value, f"expected one of {', '.join(MODES)}")
    return value


def labelled_signature(signature: str, label: str) -> str:
    """``"<signature> [<label>]"`` (``"[<label>]"`` for an empty signature)."""
    return f"{signature} [{label}]" if signature else f"[{label}]"


class _Labeller:
    """The kernels of one check (memoised per system and spec) and what was labelled."""

    def __init__(self, ctx: Any, key: str, how: str) -> None:
        self.ctx, self.key, self.mode = ctx, key, how
        self._kernels: dict[tuple[int, int], Any] = {}
        self.keys: set[str] = set()
        self.missing: str = ""

    def kernel(self, case: Any) -> Any:
        slot = (id(case.system), id(case.spec))
        if slot not in self._kernels:
            from ptzcbf_bench.viability import kernel_for_case

            def progress(done: float, total: float) -> None:
                log.info("viability kernel of %s: %.1f of %.1f s of horizon", self.ctx.scenario_name, done, total)

            try:
                k = kernel_for_case(case, compute=self.mode == "on", progress=progress)
            except InvalidArgument as exc:  # more than 4 states, a polytope input set ...
                k, self.missing = None, f"no viability kernel for this scenario: {exc}"
            if k is None and not self.missing:
                self.missing = (
                    "no viability kernel in the cache for this scenario "
                    f"(`ptzcbf-bench viability --scenario {self.ctx.scenario_name}` computes it, "
                    "or verify --ground-truth on)"
                )
            if k is not None:
                self.keys.add(k.key)
            self._kernels[slot] = k
        return self._kernels[slot]

    def by_x0(self, ev: Evaluation) -> bool:
        """Whether ``ev`` is judged by its run's start (:data:`JUDGED_BY_X0`), not by its own state."""
        return self.key in JUDGED_BY_X0 and ev.kind == "run" and "x0" in ev.parameters

    def where(self, ev: Evaluation) -> np.ndarray | None:
        """The state judged: a run's start ``x0`` (:data:`JUDGED_BY_X0`), else the example's state."""
        if self.by_x0(ev):
            return np.asarray(ev.parameters["x0"], dtype=np.float64)
        return None if ev.state is None else np.asarray(ev.state, dtype=np.float64).ravel()

    def label(self, ev: Evaluation | None) -> Evaluation | None:
        """Label a failing evaluation in place (its details and signature); others pass unchanged."""
        if ev is None or not ev.failed or "ground_truth" in ev.details:
            return ev
        x = self.where(ev)
        try:
            case = self.ctx.case({k: v for k, v in ev.parameters.items() if k != "x0"})
            kernel = self.kernel(case) if x is not None else None
            if kernel is None or x is None or x.shape != (len(kernel.names),):
                return ev
            gt = kernel.query(x).to_dict()
        except (InvalidArgument, ValueError, KeyError, TypeError) as exc:  # a label must never break a check
            self.missing = self.missing or f"no ground-truth label: {type(exc).__name__}: {exc}"
            return ev
        gt.update(judged="x0" if self.by_x0(ev) else "state", kernel=kernel.key)
        ev.details["ground_truth"] = gt
        ev.signature = labelled_signature(ev.signature, gt["label"])
        return ev


@contextlib.contextmanager
def labelling(ctx: Any, key: str) -> Iterator[None]:
    """Label the findings of property ``key`` while its check runs (a no-op for other properties or ``off``)."""
    how = mode() if key in LABELLED else "off"
    token = _ACTIVE.set(_Labeller(ctx, key, how) if how != "off" else None)
    try:
        yield
    finally:
        _ACTIVE.reset(token)


def wrap(evaluate: Callable[[Any], Evaluation | None]) -> Callable[[Any], Evaluation | None]:
    """``evaluate`` whose failing evaluations are labelled (unchanged when no labelling is active)."""
    labeller = _ACTIVE.get()
    if labeller is None:
        return evaluate
    return lambda example: labeller.label(evaluate(example))


def finish(out: Outcome) -> Outcome:
    """Label the outcome's findings not yet labelled, merge equal signatures, add the point of no return,
    the label to each cause and ``statistics["ground_truth"]``."""
    labeller = _ACTIVE.get()
    if labeller is None or out.verdict != "fails":
        return out
    items = list(out.findings) or (
        [Finding(out.counterexample.signature, out.counterexample, 1, out.cause)] if out.counterexample else []
    )
    merged: dict[str, Finding] = {}
    for f in items:
        labeller.label(f.evaluation)
        f.signature = f.evaluation.signature if "ground_truth" in f.evaluation.details else f.signature
        if f.signature in merged:
            merged[f.signature].count += f.count
        else:
            merged[f.signature] = f
    counts: dict[str, int] = {}
    for f in merged.values():
        gt = f.evaluation.details.get("ground_truth")
        if gt is None:
            continue
        counts[gt["label"]] = counts.get(gt["label"], 0) + 1
        if gt["label"] == "avoidable" and gt.get("judged") == "x0":
            gt["point_of_no_return"] = _point_of_no_return(labeller, f.evaluation)
        f.cause = (f.cause or "") + _describe(gt, labeller.ctx.state_names)
    if out.findings:
        out.findings = list(merged.values())
    elif items:
        out.cause = items[0].cause
    stats: dict[str, Any] = {"mode": labeller.mode, "kernels": sorted(labeller.keys), "labels": counts}
    if labeller.missing and not labeller.keys:
        stats["note"] = labeller.missing
    out.statistics["ground_truth"] = stats
    return out


def _point_of_no_return(labeller: _Labeller, ev: Evaluation) -> dict[str, Any] | None:
    """The first sample of the finding's run with ``V < 0`` (it left the kernel), bracketed by the grid's error.

    ``t``/``state``/``value``/``bound``: that sample; ``last_avoidable_t``/``_state``: the last sample before it
    still inside with margin; ``first_unavoidable_t``/``_state``: the first outside with margin (None if the
    run never is); ``first_h_s_positive_t``: when the violation itself began. The true point of no return
    lies between the two decided samples.
    """
    rec = labeller.ctx.run(dict(ev.parameters))
    kernel = labeller.kernel(rec.case)
    if kernel is None:
        return None
    V, bound, inside = kernel.evaluate(rec.traj.x)
    left = np.flatnonzero(inside & (V < 0))
    if left.size == 0:
        return None
    k = int(left[0])
    before = np.flatnonzero(inside[:k] & (V[:k] > bound[:k]))
    after = np.flatnonzero(inside[k:] & (V[k:] < -bound[k:]))
    over = np.flatnonzero(rec.h_s > float(ev.threshold))

    def at(i: int | None, key: str) -> dict[str, Any]:
        if i is None:
            return {f"{key}_t": None, f"{key}_state": None}
        return {f"{key}_t": float(rec.traj.t[i]), f"{key}_state": [float(v) for v in rec.traj.x[i]]}

    return {
        "t": float(rec.traj.t[k]),
        "state": [float(v) for v in rec.traj.x[k]],
        "value": float(V[k]),
        "bound": float(bound[k]),
        **at(int(before[-1]) if before.size else None, "last_avoidable"),
        **at(k + int(after[0]) if after.size else None, "first_unavoidable"),
        "first_h_s_positive_t": float(rec.traj.t[over[0]]) if over.size else None,
    }


def _describe(gt: dict[str, Any], names: tuple[str, ...]) -> str:
    what = "x0" if gt.get("judged") == "x0" else "the state"
    v, b = gt.get("value"), gt.get("bound")
    head = f"; ground truth: {gt['label']}"
    if v is None:
        return head + f" ({gt.get('reason', 'outside the grid')})"
    head += f" (V = {v:.4g}, error bound {b:.3g}, margin {gt['margin']:+.3g})"
    if gt["label"] == "avoidable":
        text = f": some admissible input keeps {what} safe, so this is the method's failure"
        pnr = gt.get("point_of_no_return")
        if pnr:
            at = ", ".join(f"{n} = {s:.4g}" for n, s in zip(names, pnr["state"]))
            first = pnr["first_h_s_positive_t"]
            text += f"; point of no return t = {pnr['t']:.4g} s at ({at})"
            if pnr["last_avoidable_t"] is not None and pnr["first_unavoidable_t"] is not None:
                lo, hi = pnr["last_avoidable_t"], pnr["first_unavoidable_t"]
                text += f" (within the grid's error: {lo:.4g} .. {hi:.4g} s)"
            text += f", before the first h_s > 0 at t = {first:.4g} s" if first is not None else ""
        return head + text
    if gt["label"] == "unavoidable":
        return head + f": no admissible input keeps {what} safe (S_s is not control invariant there)"
    return head + ": within the grid's error of the kernel's boundary"
