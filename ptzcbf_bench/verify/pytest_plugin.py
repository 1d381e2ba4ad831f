"""The ptzcbf_bench pytest plugin (entry point ``pytest11``), loaded in every pytest run.

It loads the Hypothesis profile (:func:`default_profile`), gives :func:`parametrize_with_checks` (every
property check on your own method or scenario, from your test file), the marker
``@pytest.mark.ptzcbf_property(KEY, ...)`` and ``--ptzcbf-property KEY`` (which checks run),
``--ptzcbf-verdicts PATH`` (the session's verdicts as a ``verdicts.json``) and the fixtures
``ptzcbf_registry`` and ``ptzcbf_contexts``. Heavy imports happen inside the hooks, so loading the
plugin costs (almost) nothing; disable it with ``-p no:ptzcbf_bench``.
"""

from __future__ import annotations

import collections
import dataclasses
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import pytest

if TYPE_CHECKING:
    from ptzcbf_bench.model.registry import Registry
    from ptzcbf_bench.verify.core import CheckContext
    from ptzcbf_bench.verify.verdict import Verdict

__all__ = [
    "MARKER",
    "PropertyCase",
    "PropertyError",
    "PropertyFailed",
    "PropertyNewFinding",
    "assert_reproducible",
    "assert_well_formed",
    "default_profile",
    "parametrize_with_checks",
    "profile_is_deterministic",
    "property_cases",
]

MARKER = "ptzcbf_property"
_CONTEXTS: dict[tuple[Any, ...], CheckContext] = {}
_RECORDED: list[Verdict] = []


class PropertyFailed(AssertionError):
    """A property check found a counterexample to its claim (the message shows it)."""


class PropertyNewFinding(AssertionError):
    """A check expected to fail with some signatures found one more (the message lists it)."""


class PropertyError(AssertionError):
    """A property check raised (an ``error`` verdict)."""


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("ptzcbf_bench", "ptzcbf_bench property checks")
    group.addoption(
        "--ptzcbf-property",
        action="append",
        default=[],
        metavar="KEY",
        help="run only these property checks (repeatable), e.g. --ptzcbf-property forward_invariance",
    )
    group.addoption(
        "--ptzcbf-verdicts",
        default=None,
        metavar="PATH",
        help="write every verdict the session produced to PATH (verdicts.json format)",
    )


@pytest.hookimpl(tryfirst=True)
def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", f"{MARKER}(*keys): run only these ptzcbf_bench property checks in the marked tests"
    )
    from hypothesis import settings

    from ptzcbf_bench.verify.strategies import register_profiles

    register_profiles()
    if getattr(config.option, "hypothesis_profile", None):
        return  # hypothesis' own --hypothesis-profile wins
    settings.load_profile(default_profile(os.environ))


def default_profile(environ: Mapping[str, str]) -> str:
    """The Hypothesis profile a pytest run loads: ``HYPOTHESIS_PROFILE``, else ``ci``.

    ``ci`` is derandomized, so the same command gives the same verdicts everywhere (``CI`` set or
    not); random exploration (``dev``, ``thorough``) is opt-in. Hypothesis' ``--hypothesis-profile`` wins.
    """
    return environ.get("HYPOTHESIS_PROFILE") or "ci"


def profile_is_deterministic() -> bool:
    """Whether the loaded Hypothesis profile is derandomized (its verdicts are the same every run)."""
    from hypothesis import settings

    return bool(settings().derandomize)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    wanted_cli = set(config.getoption("ptzcbf_property") or [])
    keep: list[pytest.Item] = []
    drop: list[pytest.Item] = []
    for item in items:
        case = _case_of(item)
        if case is None:
            keep.append(item)
            continue
        wanted = set(wanted_cli)
        for mark in item.iter_markers(MARKER):
            wanted |= set(mark.args)
        (drop if wanted and case.key not in wanted else keep).append(item)
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    path = session.config.getoption("ptzcbf_verdicts", None)
    if path and _RECORDED:
        from hypothesis import settings

        from ptzcbf_bench.verify.core import verdict_meta
        from ptzcbf_bench.verify.verdict import write_verdicts

        profile = str(getattr(settings, "_current_profile", None) or "default")
        meta = verdict_meta(
            profile=profile,
            settings=settings.default,
            command="pytest " + " ".join(session.config.invocation_params.args),
        )
        write_verdicts(path, _RECORDED, meta)
    _CONTEXTS.clear()


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: pytest.Config) -> None:
    if not _RECORDED:
        return
    counts = collections.Counter(v.verdict for v in _RECORDED)
    terminalreporter.section("ptzcbf_bench verdicts")
    terminalreporter.write_line(", ".join(f"{n} {k}" for k, n in sorted(counts.items())))
    for v in _RECORDED:
        if v.verdict in ("fails", "error"):
            terminalreporter.write_line(f"  {v.summary()[:300]}")
    path = config.getoption("ptzcbf_verdicts", None)
    if path:
        terminalreporter.write_line(f"wrote {path}")


@pytest.fixture(scope="session")
def ptzcbf_registry() -> Registry:
    """The process-wide plugin registry."""
    from ptzcbf_bench.model.registry import registry

    return registry()


@pytest.fixture(scope="session")
def ptzcbf_contexts() -> dict[tuple[Any, ...], CheckContext]:
    """The session's CheckContext cache (shared runs between checks)."""
    return _CONTEXTS


def _name(obj: Any) -> str:
    return obj if isinstance(obj, str) else str(getattr(obj, "name", obj))


@dataclass(frozen=True)
class PropertyCase:
    """One property check for one method on one scenario: call it in a test.

    ``case()`` runs the check (sharing runs with the session's other cases),
    records the verdict, checks it is well formed and raises
    :class:`PropertyFailed` on ``fails`` and :class:`PropertyError` on ``error``.
    ``case.verdict()`` only runs and records.
    """

    method: Any
    scenario: Any
    key: str
    solver: str = "quadprog"
    reg: Any = None
    expected_signatures: tuple[str, ...] | None = None
    certify: Mapping[str, Any] | None = None
    """Certify options (``{"budget_s": 10.0}``...): the check proves or refutes on the scenario's box."""

    @property
    def id(self) -> str:
        return f"{_name(self.method)}-{_name(self.scenario)}-{self.key}" + (
            "-certify" if self.certify is not None else ""
        )

    def context(self, settings: Any = None, seed: int | None = None) -> CheckContext:
        from hypothesis import settings as hyp_settings

        from ptzcbf_bench.verify.core import CheckContext

        s = settings if settings is not None else hyp_settings.default
        ck = (
            id(self.method) if not isinstance(self.method, str) else self.method,
            id(self.scenario) if not isinstance(self.scenario, str) else self.scenario,
            self.solver,
            id(self.reg),
            repr(s),
            seed,
        )
        if ck not in _CONTEXTS:
            profile = getattr(hyp_settings, "_current_profile", None)
            _CONTEXTS[ck] = CheckContext(
                self.method, self.scenario, solver=self.solver, settings=s, seed=seed, reg=self.reg
            )
            if settings is None and profile:
                _CONTEXTS[ck].profile = str(profile)
        return _CONTEXTS[ck]

    def verdict(self, *, settings: Any = None, seed: int | None = None, record: bool = True) -> Verdict:
        from ptzcbf_bench.model.registry import registry

        check = (self.reg or registry()).get("properties", self.key)
        options = {"certify": True, **dict(self.certify)} if self.certify is not None else {}
        v = check(self.method, self.scenario, context=self.context(settings, seed), **options)
        if record:
            _RECORDED.append(v)
        return v

    def __call__(self, **kwargs: Any) -> Verdict:
        v = self.verdict(**kwargs)
        assert_well_formed(v)
        if v.verdict == "error":
            raise PropertyError(v.summary() + "\n" + str(v.statistics.get("traceback", "")))
        if v.verdict == "fails":
            new = [s for s in v.signatures if not _expected(s, self.expected_signatures or ())]
            if self.expected_signatures is not None and new:
                raise PropertyNewFinding(
                    f"{self.id}: new finding(s) {new} beyond the expected {list(self.expected_signatures)}: "
                    + "; ".join(f"{f['signature']}: {f['cause']}" for f in v.findings if f["signature"] in new)
                    + f"\nreproduce: {v.reproduce}"
                )
            raise PropertyFailed(f"{v.summary()}\nreproduce: {v.reproduce}")
        return v


def _expected(signature: str, expected: tuple[str, ...]) -> bool:
    """An expected signature matches itself; one without a ground-truth label matches every label."""
    base, sep, label = signature.rpartition(" [")
    return signature in expected or (bool(sep) and label.rstrip("]") in _LABELS and base in expected)


_LABELS = ("avoidable", "unavoidable", "undecided")


def _case_of(item: pytest.Item) -> PropertyCase | None:
    callspec = getattr(item, "callspec", None)
    params = callspec.params.values() if callspec is not None else ()
    return next((value for value in params if isinstance(value, PropertyCase)), None)


def property_cases(
    methods: Sequence[Any] | None = None,
    scenarios: Sequence[Any] | None = None,
    properties: Sequence[str] | None = None,
    *,
    solver: str = "quadprog",
    reg: Registry | None = None,
    certify: bool | Mapping[str, Any] = False,
) -> list[PropertyCase]:
    """Every method x scenario x property (``None``: every registered one).

    ``certify`` (True, or certify options such as ``{"budget_s": 10.0, "min_width": 2**-6}``) adds
    a certify case for each certifiable property (``control_sharing``, ``qp_feasible``): a
    branch-and-bound proof on the scenario's box (verdict ``proved``, or ``fails`` with refuted
    boxes and a verified witness) beside the sampled check.
    """
    from ptzcbf_bench.model.registry import registry

    r = reg or registry()
    ms = list(methods) if methods is not None else r.names("methods")
    ss = list(scenarios) if scenarios is not None else r.names("scenarios")
    ps = list(properties) if properties is not None else r.names("properties")
    for p in ps:
        r.get("properties", p)
    out = [PropertyCase(m, s, p, solver=solver, reg=reg) for m in ms for s in ss for p in ps]
    if certify:
        opts = dict(certify) if isinstance(certify, Mapping) else {}
        out += [dataclasses.replace(c, certify=opts) for c in out if c.key in CERTIFIABLE]
    return out


CERTIFIABLE = ("control_sharing", "qp_feasible")
"""Properties with a certify mode (pointwise claims over states)."""


ExpectedFailures = Mapping[str, str] | Callable[[PropertyCase], Mapping[str, str]] | None


def parametrize_with_checks(
    methods: Sequence[Any],
    scenarios: Sequence[Any] | None = None,
    properties: Sequence[str] | None = None,
    *,
    solver: str = "quadprog",
    expected_failed_checks: ExpectedFailures = None,
    reg: Registry | None = None,
    certify: bool | Mapping[str, Any] = False,
) -> pytest.MarkDecorator:
    """Parametrize a test with every property check of ``methods`` on ``scenarios``.

    Parameters
    ----------
    methods : sequence of str or Method subclass
        Registry names or your own classes (they need not be registered).
    scenarios : sequence of str or Scenario, optional
        Default: every registered scenario (checks that do not apply pass as
        ``not_applicable``). A ``Scenario`` object brings your own system.
    properties : sequence of str, optional
        Property keys; default every registered property.
    solver : str
    expected_failed_checks : mapping or callable, optional
        ``{property: reason}`` (or ``case -> {property: reason}``): these cases are
        marked ``xfail(strict=True)`` — a known failing claim, reported with its reason.
        A key ``"property:signature"`` names one expected finding: the case xfails only
        when every finding of the verdict is named (else :class:`PropertyNewFinding` fails it).
        A certify case (id ``...-certify``) is expected to fail under the key ``"property/certify"``.
    certify : bool or mapping, optional
        Also prove or refute ``control_sharing`` and ``qp_feasible`` on the scenario's box
        (see :func:`property_cases`); ``proved`` passes.

    The test receives ``ptzcbf_check`` (a :class:`PropertyCase`); calling it runs
    the check and raises :class:`PropertyFailed` when the claim fails.
    """
    params = []
    for case in property_cases(methods, scenarios, properties, solver=solver, reg=reg, certify=certify):
        exp = expected_failed_checks(case) if callable(expected_failed_checks) else (expected_failed_checks or {})
        if case.certify is not None:  # certify cases are expected to fail under "property/certify" only
            key = f"{case.key}/certify"
            exp = {case.key: exp[key]} if key in exp else {}
        marks = []
        sigs = {k.partition(":")[2]: r for k, r in exp.items() if k.partition(":")[0] == case.key and ":" in k}
        if case.key in exp:
            marks.append(pytest.mark.xfail(reason=exp[case.key], strict=True, raises=PropertyFailed))
        elif sigs:
            case = dataclasses.replace(case, expected_signatures=tuple(sigs))
            reason = "; ".join(f"{s}: {r}" for s, r in sigs.items())
            marks.append(pytest.mark.xfail(reason=reason, strict=True, raises=PropertyFailed))
        params.append(pytest.param(case, id=case.id, marks=marks))
    return pytest.mark.parametrize("ptzcbf_check", params)


def assert_well_formed(v: Verdict) -> None:
    """The check machinery worked: a known verdict, evidence where it must be, JSON round trip."""
    import math

    from ptzcbf_bench.verify.verdict import VERDICTS, Verdict, to_jsonable

    assert v.verdict in VERDICTS, v.verdict
    assert v.method and v.scenario and v.property
    if v.verdict == "fails":
        ce = v.counterexample
        assert ce is not None, f"{v.summary()}: no counterexample"
        assert ce.quantity and math.isfinite(ce.threshold), ce
        assert ce.value >= ce.threshold or math.isinf(ce.value), f"counterexample does not exceed its threshold: {ce}"
        assert ce.state is not None or ce.parameters, f"counterexample has no place: {ce}"
        assert v.cause, f"{v.summary()}: no cause"
        assert v.seed is not None and v.reproduce, "no reproduction info"
        assert v.findings, f"{v.summary()}: no findings"
        for f in v.findings:
            assert set(f) >= {"signature", "cause", "count", "counterexample", "reproduce"}, f"malformed finding {f}"
        primary = to_jsonable(v.findings[0]["counterexample"])
        assert primary == to_jsonable(ce.to_dict()), "the primary finding is not the counterexample"
        assert len(set(v.signatures)) == len(v.signatures), f"a signature twice: {v.signatures}"
    else:
        assert v.counterexample is None
        assert not v.findings, f"{v.summary()}: findings without 'fails'"
    if v.verdict in ("not_applicable", "error"):
        assert v.message, f"{v.summary()}: no message"
    back = Verdict.from_json(v.to_json())
    assert back.to_dict() == v.to_dict(), "JSON round trip changed the verdict"


def assert_reproducible(case: PropertyCase, v: Verdict, *, fresh: bool = False) -> None:
    """Running the check again with the verdict's seed gives the same verdict and counterexample.

    ``fresh``: from a new context (no cached runs), as ``ptzcbf-bench verify --seed`` would.
    """
    if fresh:
        from ptzcbf_bench.model.registry import registry
        from ptzcbf_bench.verify.core import CheckContext

        ctx = case.context()
        new = CheckContext(
            case.method, case.scenario, solver=case.solver, settings=ctx.settings, seed=v.seed, reg=case.reg
        )
        again = (case.reg or registry()).get("properties", case.key)(case.method, case.scenario, context=new)
    else:
        again = case.verdict(record=False)
    assert again.seed == v.seed
    assert again.verdict == v.verdict, f"{v.verdict} then {again.verdict}"
    if v.counterexample is not None:
        from ptzcbf_bench.verify.verdict import to_jsonable

        a = to_jsonable(v.counterexample.to_dict())  # NaN as "NaN": equal to itself
        b = to_jsonable(again.counterexample.to_dict()) if again.counterexample is not None else None
        assert a == b, f"counterexample changed:\n{a}\n{b}"
