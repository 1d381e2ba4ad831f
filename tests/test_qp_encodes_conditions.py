"""``qp_encodes_conditions``: the QP's rows audited against what the method declares they encode.

The built-in holds; user-written subclasses whose ``_build`` departs from (28) (their inherited
declarations) fail naming the row; a method that declares nothing is ``not_applicable`` and says how
to declare (``row_meanings``); the older ``paper_rows`` hook still works. From-scratch methods:
``tests/test_rows_mutation.py``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import pytest

from ptzcbf_bench import CBF, Extra, Method, input_rows, lie_derivatives, linear
from ptzcbf_bench.methods.pt_zcbf import PTZCBF
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.properties.qp_encodes_conditions import paper_rows_for
from ptzcbf_bench.verify.verdict import Verdict

SCENARIO = "acc_seed_4_2"


def check(method: Any, scenario: str = SCENARIO) -> Verdict:
    return registry().get("properties", "qp_encodes_conditions")(method, scenario, settings="ci")


class WrongGamma(PTZCBF):
    """A user's PT-ZCBF whose stability row uses twice the gamma1 its parameters say."""

    name: ClassVar[str] = "user_wrong_gamma"

    def _build(self, x: Any, t: Any) -> Any:
        q, A, b = super()._build(x, t)
        h_g, _, _ = lie_derivatives(self.system, self.spec.goal, x)
        rs = self.row_names.index("stability")
        before = np.asarray(t) < self.spec.T
        extra = self.params["gamma1"] * self.gain(np.where(before, t, 0.0)) * h_g
        b[..., rs] = np.where(before & np.isfinite(b[..., rs]), b[..., rs] - extra, b[..., rs])
        return q, A, b


class FlippedSafety(PTZCBF):
    """A user's PT-ZCBF with (28e) reversed (the ``h >= 0 is safe`` convention mixed in)."""

    name: ClassVar[str] = "user_flipped_safety"

    def _build(self, x: Any, t: Any) -> Any:
        q, A, b = super()._build(x, t)
        rh = self.row_names.index("safety")
        A[..., rh, :] *= -1.0
        b[..., rh] *= -1.0
        return q, A, b


class Uncapped(PTZCBF):
    """A user's PT-ZCBF that ignores its documented ``gain_cap`` (the gain T/(T - t) unbounded)."""

    name: ClassVar[str] = "user_uncapped"

    def _build(self, x: Any, t: Any) -> Any:
        saved = self.params["gain_cap"]
        self.params["gain_cap"] = np.inf
        try:
            return super()._build(x, t)
        finally:
            self.params["gain_cap"] = saved


class PlainCBF(Method):
    """A method no table knows: ``z = u``, the input rows and ``cbf``: ``L_f h_s + L_g h_s u + gamma h_s <= 0``."""

    name: ClassVar[str] = "user_plain_cbf"
    defaults: ClassVar[dict[str, Any]] = {"gamma": 2.0}
    GAMMA_IN_BUILD: ClassVar[float | None] = None

    def _var_names(self) -> tuple[str, ...]:
        return self.system.input_names

    def _row_names(self) -> tuple[str, ...]:
        return (*self.spec.inputs.row_names, "cbf")

    def cost_matrix(self) -> Any:
        return np.eye(self.system.m)

    def _build(self, x: Any, t: Any) -> Any:
        h, lf, lg = lie_derivatives(self.system, self.spec.safe, x)
        gamma = self.GAMMA_IN_BUILD or self.params["gamma"]
        A = np.concatenate([np.broadcast_to(self.spec.inputs.A_u, (*x.shape[:-1], *self.spec.inputs.A_u.shape)),
                            lg[..., None, :]], axis=-2)  # fmt: skip
        b = np.concatenate([np.broadcast_to(self.spec.inputs.b_u, (*x.shape[:-1], self.spec.inputs.b_u.size)),
                            (-lf - gamma * h)[..., None]], axis=-1)  # fmt: skip
        return np.zeros((*x.shape[:-1], self.system.m)), A, b


class DeclaredCBF(PlainCBF):
    """The same method declaring the paper's rows through the ``paper_rows`` hook."""

    name: ClassVar[str] = "user_declared_cbf"

    def paper_rows(self, x: Any, t: float) -> dict[str, Any]:
        dh = self.spec.safe.grad(x)
        lf, lg = float(dh @ self.system.f(x)), dh @ self.system.g(x)
        rows: dict[str, Any] = {
            n: ({u: float(a) for u, a in zip(self.system.input_names, self.spec.inputs.A_u[i])}, float(bu))
            for i, (n, bu) in enumerate(zip(self.spec.inputs.row_names, self.spec.inputs.b_u))
        }
        rhs = -lf - self.params["gamma"] * float(self.spec.safe.value(x))
        rows["cbf"] = (dict(zip(self.system.input_names, map(float, lg))), rhs, "my paper's eq. (7)")
        return rows


class DeclaredCBFWrongGamma(DeclaredCBF):
    name: ClassVar[str] = "user_declared_cbf_wrong"
    GAMMA_IN_BUILD: ClassVar[float | None] = 3.0


def test_builtin_holds():
    v = check("pt_zcbf")
    assert v.verdict == "holds", v.summary()
    assert "every declared row matched" in v.note


def test_subclass_audited_with_inherited_declaration():
    case = registry().scenario(SCENARIO).cases()[0]
    mine = FlippedSafety(case.system, case.spec, **case.params_for(FlippedSafety))
    rows = paper_rows_for(mine, case.x0, 4.99)
    assert rows is not None and [r.name for r in rows][-2:] == ["stability", "safety"]
    assert rows[-2].reference == "(28c)" and rows[-1].reference == "(28e)"


def test_wrong_gamma_fails_naming_stability_row():
    v = check(WrongGamma)
    assert v.verdict == "fails", v.summary()
    assert v.signatures == ["row 'stability' does not encode its declared condition"]
    assert "does not encode (28c)" in v.cause
    assert "alpha(h, t) = " in v.cause and "declared vs the row's" in v.cause


def test_flipped_safety_row_fails_naming_safety_row():
    v = check(FlippedSafety)
    assert v.verdict == "fails", v.summary()
    assert "row 'safety' does not encode (28e)" in v.cause
    assert "negative multiple" in v.cause


def test_uncapped_gain_fails_just_before_T():
    v = check(Uncapped)
    assert v.verdict == "fails", v.summary()
    assert "does not encode (28c)" in v.cause
    assert v.counterexample is not None and v.counterexample.time is not None
    assert 5.0 - 5.0 / 1e4 < v.counterexample.time < 5.0  # only where the cap engages


def test_unknown_method_not_applicable_with_reason():
    v = check(PlainCBF)
    assert v.verdict == "not_applicable"
    assert "method 'user_plain_cbf' declares no row meanings" in v.message
    assert "def row_meanings(self): return {**input_rows(self.spec), 'cbf': CBF('h_s'" in v.message


@pytest.mark.parametrize(("cls", "verdict"), [(DeclaredCBF, "holds"), (DeclaredCBFWrongGamma, "fails")])
def test_declared_paper_rows(cls: type, verdict: str):
    v = check(cls)
    assert v.verdict == verdict, v.summary()
    if verdict == "fails":
        assert "row 'cbf' is loosened by 50 %: it does not encode my paper's eq. (7)" in v.cause


def test_s_bar_switch_audited():
    """A row left on where the paper's s_bar switch drops it fails, naming the row."""

    class NoSwitch(PTZCBF):
        name: ClassVar[str] = "user_no_switch"

        def _build(self, x: Any, t: Any) -> Any:
            saved = self.params["s_bar"]
            self.params["s_bar"] = None
            try:
                return super()._build(x, t)
            finally:
                self.params["s_bar"] = saved

    v = check(NoSwitch)
    assert v.verdict == "fails", v.summary()
    assert "row 'stability'" in v.cause and "s_bar" in v.cause


class RowsCBF(PlainCBF):
    """``PlainCBF`` declaring its rows with the vocabulary (no lineage, no ``paper_rows``)."""

    name: ClassVar[str] = "user_rows_cbf"
    EXTRA_ROW: ClassVar[float | None] = None  # b of an extra row u <= b (None: no such row)
    DECLARE_EXTRA: ClassVar[bool] = False

    def _row_names(self) -> tuple[str, ...]:
        rows = super()._row_names()
        return (*rows, "extra") if self.EXTRA_ROW is not None else rows

    def row_meanings(self) -> dict[str, Any]:
        rows: dict[str, Any] = {**input_rows(self.spec), "cbf": CBF("h_s", alpha=linear(self.params["gamma"]))}
        if self.DECLARE_EXTRA:
            rows["extra"] = Extra("a test row")
        return rows

    def _build(self, x: Any, t: Any) -> Any:
        q, A, b = super()._build(x, t)
        if self.EXTRA_ROW is None:
            return q, A, b
        row = np.zeros((*x.shape[:-1], 1, self.system.m))
        row[..., 0, 0] = 1.0
        bb = np.full((*x.shape[:-1], 1), self.EXTRA_ROW)
        return q, np.concatenate([A, row], axis=-2), np.concatenate([b, bb], axis=-1)


class RowsCBFWrongGamma(RowsCBF):
    name: ClassVar[str] = "user_rows_cbf_wrong"
    GAMMA_IN_BUILD: ClassVar[float | None] = 3.0


class RowsCBFRedundant(RowsCBF):
    """An undeclared row that never cuts (``u <= 2 u_max``): no finding."""

    name: ClassVar[str] = "user_rows_cbf_redundant"
    EXTRA_ROW: ClassVar[float | None] = 1e9


class RowsCBFCutting(RowsCBF):
    """An undeclared row ``u <= 0``: it cuts the declared set."""

    name: ClassVar[str] = "user_rows_cbf_cutting"
    EXTRA_ROW: ClassVar[float | None] = 0.0


class RowsCBFCuttingDeclared(RowsCBFCutting):
    name: ClassVar[str] = "user_rows_cbf_cutting_declared"
    DECLARE_EXTRA: ClassVar[bool] = True


def test_declared_rows_from_scratch_hold():
    v = check(RowsCBF)
    assert v.verdict == "holds", v.summary()


def test_declared_rows_wrong_gamma_fails_naming_alpha():
    v = check(RowsCBFWrongGamma)
    assert v.verdict == "fails", v.summary()
    assert v.signatures == ["row 'cbf' does not encode its declared condition"]
    assert "alpha = 2 h" in v.cause and "alpha(h, t) = " in v.cause


def test_undeclared_row_that_never_cuts_is_no_finding():
    assert check(RowsCBFRedundant).verdict == "holds"


def test_undeclared_cutting_row_is_a_finding_unless_declared_extra():
    v = check(RowsCBFCutting)
    assert v.verdict == "fails", v.summary()
    assert v.signatures == ["row 'extra' is not declared and cuts the declared feasible set"]
    assert "limits the input below U: a u <= 0 where U reaches a u = 4046.625" in v.cause
    assert check(RowsCBFCuttingDeclared).verdict == "holds"
