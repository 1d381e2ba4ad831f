"""The property suite: every registered property, for every registered method, on every scenario.

``pytest properties/`` runs it (``--ptzcbf-verdicts verdicts.json`` keeps the
verdicts; ``--ptzcbf-property KEY`` selects checks). A claim that does not hold
is a *finding*, not a test failure, so each test asserts that the check
machinery worked — a verdict, a counterexample and a cause when it fails, the
same counterexample again from the same seed — and then compares the verdict
with the matrix measured and reviewed in :mod:`ptzcbf_bench.properties.expected`:

- expected ``fails``: the test is marked xfail with the finding (its cause);
- expected ``holds`` / ``not_applicable``: the test passes;
- a verdict that differs from the matrix fails the test (a method, a check or
  a dependency changed: review it, then update the matrix);
- a case not in the matrix (a new method, scenario or property) fails the test:
  review its verdict and add it; an ``error`` always fails.

The matrix was measured with the deterministic ``ci`` profile, the default of every run. Under
an opt-in random profile (``HYPOTHESIS_PROFILE=dev`` or ``thorough``) the search is exploration:
a ``fails`` where the matrix says ``holds`` fails the test as a **new finding** with its
reproduce command; a reviewed finding the random search did not hit this time is an xfail
("not reproduced by this random search"), since only the deterministic search is held to it.

:func:`test_matrix_lists_every_case` keeps the matrix and the registered cases equal.
"""

from __future__ import annotations

import pytest

from ptzcbf_bench.properties.expected import expected_verdict, matrix_problems
from ptzcbf_bench.verify.pytest_plugin import (
    PropertyCase,
    assert_reproducible,
    assert_well_formed,
    profile_is_deterministic,
    property_cases,
)

CASES = property_cases()


def test_matrix_lists_every_case() -> None:
    problems = matrix_problems([c.id for c in CASES])
    assert not problems, "\n".join(problems)


@pytest.mark.matrix  # the whole matrix: minutes; the default tier keeps test_matrix_lists_every_case
@pytest.mark.parametrize("ptzcbf_check", [pytest.param(c, id=c.id) for c in CASES])
def test_property(ptzcbf_check: PropertyCase) -> None:
    v = ptzcbf_check.verdict()
    assert_well_formed(v)
    assert v.verdict != "error", f"{v.summary()}\n{v.statistics.get('traceback', '')}"
    if v.verdict == "fails":
        assert_reproducible(ptzcbf_check, v)
    expected = expected_verdict(str(ptzcbf_check.method), str(ptzcbf_check.scenario), ptzcbf_check.key)
    assert expected is not None, (
        f"{ptzcbf_check.id} is not in the reviewed matrix (properties/expected.py): review it and add\n"
        f"    {ptzcbf_check.key!r}: {_entry(v.verdict, v.cause)!r},\n{v.summary()}"
    )
    verdict, cause = expected
    if v.verdict != verdict and not profile_is_deterministic():
        if v.verdict == "fails":
            pytest.fail(
                f"NEW FINDING (the reviewed matrix says {verdict}; found by a random profile): {v.summary()}\n"
                f"reproduce: {v.reproduce}\n{v.note}"
            )
        pytest.xfail(f"reviewed finding not reproduced by this random search ({v.verdict}): {cause}")
    assert v.verdict == verdict, f"verdict changed from the reviewed matrix ({verdict}): {v.summary()}\n{v.note}"
    if v.verdict == "fails":
        pytest.xfail(f"finding: {cause} | {v.summary()}")


def _entry(verdict: str, cause: str) -> str:
    return f"fails: {cause}" if verdict == "fails" else verdict
