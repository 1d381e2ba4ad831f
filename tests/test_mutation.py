"""Verify the verifier: seeded faults must be caught by the intended property, with the right cause.

The mutants and their correct twins live in ``tests/mutation/`` (see its README). They are
third-party-style plugins, registered through the public :class:`ptzcbf_bench.Registry` API
into a private registry (entry points cannot be installed from a test) and checked as a user
checks a method: :func:`ptzcbf_bench.verify.core.verify` at the ``ci`` profile, and the pytest
plugin's :func:`~ptzcbf_bench.verify.pytest_plugin.parametrize_with_checks`.

- ``test_fault_is_caught``: the intended property's verdict is ``fails`` with a finding whose
  cause signature the unmutated built-in's verdict on the same scenario does not have (an alarm
  the built-in does not raise; a known finding must not hide it);
- ``test_fault_is_blamed_right``: the first such new finding's cause names what is at fault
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
from ptzcbf_bench.verify.pytest_plugin import PropertyCase, PropertyNewFinding, parametrize_with_checks
from ptzcbf_bench.verify.verdict import Verdict, to_jsonable

pytestmark = pytest.mark.mutation

REG = mutation_registry()
BUILTIN = ("pt_zcbf", "quadprog")

# -- the escapes the current framework has (each verdict as measured at the ci profile) -----------
ESCAPES_CAUGHT: dict[str, str] = {}
"""None left: ``time_shifted`` (and ``time_lagged``), invisible to every run-based claim, are caught by
``qp_encodes_conditions``, the audit of the QP's rows against (28c)/(28d) at (x, t)."""
ESCAPES_BLAME: dict[str, str] = dict(ESCAPES_CAUGHT)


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


def _new_findings(v: Verdict, base: Verdict) -> list[dict[str, Any]]:
    """The findings of ``v`` whose signature the built-in's verdict does not have."""
    known = set(base.signatures) if base.verdict == "fails" else set()
    return [f for f in v.findings if f["signature"] not in known]


def _same(v: Verdict, solver: str) -> dict[str, Any]:
    """What must agree between a twin's verdict and the built-in's (the twin's solver name read as quadprog)."""

    def norm(text: str) -> str:
        return text.replace(solver, "quadprog")

    ce = to_jsonable(v.counterexample.to_dict()) if v.counterexample is not None else None
    sigs = [norm(s_) for s_ in v.signatures]
    return {"verdict": v.verdict, "cause": norm(v.cause), "note": norm(v.note), "counterexample": ce, "findings": sigs}


@pytest.mark.parametrize("fault", [_param(f, ESCAPES_CAUGHT) for f in FAULTS])
def test_fault_is_caught(fault: Fault):
    v = _fault_verdict(fault)
    base = _builtin(fault.scenario)[fault.prop]
    assert v.verdict == "fails", f"{fault.key} escaped {fault.prop}: {v.summary()}"
    assert _new_findings(v, base), (
        f"{fault.key}: only the unmutated built-in's findings {base.signatures}, nothing new caught: {v.signatures}"
    )


@pytest.mark.parametrize("fault", [_param(f, ESCAPES_BLAME) for f in FAULTS])
def test_fault_is_blamed_right(fault: Fault):
    v = _fault_verdict(fault)
    assert v.verdict == "fails", v.summary()
    new = _new_findings(v, _builtin(fault.scenario)[fault.prop])
    assert new, f"{fault.key}: no new finding: {v.signatures}"
    missing = [s for s in fault.blame if s not in new[0]["cause"]]
    assert not missing, (
        f"{fault.key} ({fault.why}): cause of {new[0]['signature']!r} lacks {missing}: {new[0]['cause']}"
    )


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


# -- "property:signature": a known finding does not hide a new one ----------------------------------
_KNOWN_4_2 = "qp_feasible:method infeasible: rows ['input_lower', 'safety']"
"""The built-in's own finding on the seed's Sec. 4.2 scenario (Assumption 2 fails on h_s = 0)."""


@parametrize_with_checks(
    ["pt_zcbf"], ["acc_seed_4_2"], ["qp_feasible"], expected_failed_checks={_KNOWN_4_2: "Assumption 2"}, reg=REG
)
def test_plugin_known_signature_xfails(ptzcbf_check):
    """The built-in fails with exactly its known finding: PropertyFailed, an xfail (strict)."""
    ptzcbf_check(settings="ci")


def test_plugin_new_signature_fails():
    """A lying solver on the same case adds a 'solver failure' finding: PropertyNewFinding, not an xfail."""
    case = PropertyCase(
        "pt_zcbf",
        "acc_seed_4_2",
        "qp_feasible",
        solver="mut_false_infeasible",
        reg=REG,
        expected_signatures=(_KNOWN_4_2.partition(":")[2],),
    )
    with pytest.raises(PropertyNewFinding, match="solver failure: mut_false_infeasible"):
        case(settings="ci")
