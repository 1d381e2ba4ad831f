"""Verify the verifier: seeded faults must be caught by the intended property, with the right cause.

The mutants and their correct twins live in ``tests/mutation/`` (see its README). They are
third-party-style plugins, registered through the public :class:`ptzcbf_bench.Registry` API
into a private registry (entry points cannot be installed from a test) and checked as a user
checks a method: :func:`ptzcbf_bench.verify.core.verify` at the ``ci`` profile, and the pytest
plugin's :func:`~ptzcbf_bench.verify.pytest_plugin.parametrize_with_checks`.

- ``test_fault_is_caught``: the intended property's verdict is ``fails`` and differs from the
  unmutated built-in's verdict on the same scenario (an alarm the built-in does not raise);
- ``test_fault_is_blamed_right``: that verdict's cause names what is at fault
  (``mutation.catalogue.FAULTS[...].blame``);
- ``test_twin_matches_builtin``: a correct twin gives the built-in's verdict, cause, note and
  counterexample on every property the faults are aimed at (same seed: ``--seed`` in the CLI).

A fault that escapes, or is caught but blamed on something else, is marked
``xfail(strict=True, reason="escape: ...")``: the suite documents it and fails once it is fixed.
"""

from __future__ import annotations

import functools
from typing import Any

import pytest
from mutation import mutation_registry
from mutation.catalogue import FAULTS, TWIN_PROPERTIES, Fault
from mutation.methods import DroppedInputRow, DroppedInputRowTwin, DroppedSafetyRow, DroppedSafetyRowTwin

from ptzcbf_bench.verify.core import verify
from ptzcbf_bench.verify.pytest_plugin import parametrize_with_checks
from ptzcbf_bench.verify.verdict import Verdict, to_jsonable

pytestmark = pytest.mark.slow

REG = mutation_registry()
BUILTIN = ("pt_zcbf", "quadprog")

# -- the escapes the current framework has (each verdict as measured at the ci profile) -----------
ESCAPES_CAUGHT: dict[str, str] = {
    "time_shifted": (
        "escape: convergence_by_T holds (largest h_g after T 0.00338, as the built-in), and so do forward_invariance, "
        "input_bounds, kkt_residuals; qp_feasible fails as the built-in's — needs a check of the QP against the "
        "spec's rows at (x, t) (a reference/differential build, or a time-shift metamorphic check)"
    ),
    "false_infeasible_4_2": (
        "escape (masked): qp_feasible's verdict and cause equal the built-in's (the QP is infeasible at h_s = 0, "
        "LP s* = 0.0146); only the note's run count shows it (17/17 runs with rejected steps, built-in 0/17) — "
        "needs qp_feasible to report solver failures apart from method failures"
    ),
}
ESCAPES_BLAME: dict[str, str] = {
    **ESCAPES_CAUGHT,
    "safety_dropped": (
        "escape (mis-blamed): forward_invariance fails but blames the scenario — 'control_sharing fails here ... "
        "Assumption 2 fails on the boundary' — never the switched-off safety row — needs the crossing diagnosis "
        "to look at the method's rows before the crossing (RunRecord.rows_off, the row's slack)"
    ),
    "safety_flipped": (
        "escape (mis-blamed): forward_invariance fails but blames 'control_sharing fails here ... Assumption 2', "
        "not the reversed safety row — needs the diagnosis to test the applied input against (28e) before the "
        "crossing (does the QP's safety row imply dh_s/dt <= -delta2 h_s?)"
    ),
    "lie_halved": (
        "escape (mis-blamed): forward_invariance fails but blames zero-order hold ('dh_s/dt = +1.519 at "
        "h_s = -0.00832: h_s grew between samples') — needs an independent Lie-derivative check of the safety "
        "row (the row's implied dh_s/dt against dh_s/dx (f + g u))"
    ),
    "safety_local": (
        "escape (mis-blamed): forward_invariance fails (2/9 cases) but blames zero-order hold at the crossing "
        "(D = 17.8 m, outside the faulty band) — needs the diagnosis to report where the safety row was "
        "switched off along the run (RunRecord.rows_off)"
    ),
}


def _param(f: Fault, escapes: dict[str, str]) -> Any:
    marks = [pytest.mark.xfail(strict=True, reason=escapes[f.key])] if f.key in escapes else []
    return pytest.param(f, id=f.key, marks=marks)


@functools.cache
def _verdicts(method: str, solver: str, scenario: str, props: tuple[str, ...], seed: int | None) -> dict[str, Verdict]:
    vs = verify([method], [scenario], list(props), solver=solver, settings="ci", seed=seed, reg=REG)
    return {v.property: v for v in vs}


def _builtin(scenario: str) -> dict[str, Verdict]:
    return _verdicts(*BUILTIN, scenario, TWIN_PROPERTIES, None)


def _fault_verdict(f: Fault) -> Verdict:
    v = _verdicts(f.method, f.solver, f.scenario, (f.prop,), None)[f.prop]
    assert v.verdict in ("holds", "fails"), v.summary()  # an error or not_applicable says nothing about the fault
    return v


def _same(v: Verdict, solver: str) -> dict[str, Any]:
    """What must agree between a twin's verdict and the built-in's (the twin's solver name read as quadprog)."""

    def norm(text: str) -> str:
        return text.replace(solver, "quadprog")

    ce = to_jsonable(v.counterexample.to_dict()) if v.counterexample is not None else None
    return {"verdict": v.verdict, "cause": norm(v.cause), "note": norm(v.note), "counterexample": ce}


@pytest.mark.parametrize("fault", [_param(f, ESCAPES_CAUGHT) for f in FAULTS])
def test_fault_is_caught(fault: Fault):
    v = _fault_verdict(fault)
    base = _builtin(fault.scenario)[fault.prop]
    assert v.verdict == "fails", f"{fault.key} escaped {fault.prop}: {v.summary()}"
    assert (v.verdict, v.cause) != (base.verdict, base.cause), (
        f"{fault.key}: the same alarm as the unmutated built-in, nothing new caught: {v.summary()}"
    )


@pytest.mark.parametrize("fault", [_param(f, ESCAPES_BLAME) for f in FAULTS])
def test_fault_is_blamed_right(fault: Fault):
    v = _fault_verdict(fault)
    assert v.verdict == "fails", v.summary()
    missing = [s for s in fault.blame if s not in v.cause]
    assert not missing, f"{fault.key} ({fault.why}): cause lacks {missing}: {v.cause}"


_TWINS = {(f.twin, f.scenario): f for f in FAULTS}


@pytest.mark.parametrize("twin, scenario", [pytest.param(t, sc, id=f"{t.name}-{sc}") for (t, sc) in _TWINS])
def test_twin_matches_builtin(twin: type[Any], scenario: str):
    f = _TWINS[(twin, scenario)]
    base = _builtin(scenario)
    method, solver = ("pt_zcbf", twin.name) if f.is_solver else (twin.name, "quadprog")
    seed = base[TWIN_PROPERTIES[0]].seed  # the built-in's search seed, so both sample the same examples
    got = _verdicts(method, solver, scenario, TWIN_PROPERTIES, seed)
    for p in TWIN_PROPERTIES:
        assert got[p].seed == base[p].seed
        assert _same(got[p], solver) == _same(base[p], "quadprog"), (
            f"{twin.name} on {scenario}/{p}: {got[p].summary()}\n  built-in: {base[p].summary()}"
        )


# -- the same faults through the pytest plugin, as a user's test file would run them ----------------
_SEEDED = {(DroppedSafetyRow, "forward_invariance"), (DroppedInputRow, "input_bounds")}


def _seeded(case: Any) -> dict[str, str]:
    """``expected_failed_checks``: the check each mutant's fault is aimed at must fail (xfail, strict)."""
    return {case.key: f"seeded fault in {case.method.name}"} if (case.method, case.key) in _SEEDED else {}


@parametrize_with_checks(
    [DroppedSafetyRow, DroppedInputRow],
    ["acc_seed_4_3"],
    ["forward_invariance", "input_bounds"],
    expected_failed_checks=_seeded,
    reg=REG,
)
def test_plugin_catches_fault(ptzcbf_check):
    """The targeted check raises PropertyFailed (an xfail, strict); the other check holds, as the built-in's."""
    ptzcbf_check(settings="ci")


@parametrize_with_checks(
    [DroppedSafetyRowTwin, DroppedInputRowTwin], ["acc_seed_4_3"], ["forward_invariance", "input_bounds"], reg=REG
)
def test_plugin_passes_twin(ptzcbf_check):
    ptzcbf_check(settings="ci")
