"""Certified verdicts (``verify --certify``): interval soundness, ACC's refuted region, proofs, wrong rows.

Enclosures are checked against dense float sampling (every sample inside its enclosure, up to
the float evaluation's own rounding, 1e-9 relative); certify must never say ``proved`` where a
row is wrong, and its refuted boxes must be infeasible / failing wherever they are sampled.
"""

from __future__ import annotations

import json
import math
from typing import Any, ClassVar

import numpy as np
import pytest

from ptzcbf_bench.cli import main
from ptzcbf_bench.methods.clf_cbf import CLFCBF
from ptzcbf_bench.methods.pt_zcbf import PTZCBF
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.scenario import Scenario
from ptzcbf_bench.model.spec import InputSet, SetFunction, Spec, lie_derivatives
from ptzcbf_bench.properties.control_sharing import best_safety_rate
from ptzcbf_bench.properties.qp_feasible import phase1
from ptzcbf_bench.systems.single_integrator import SingleIntegrator
from ptzcbf_bench.verify.certify import REFUTED
from ptzcbf_bench.verify.certify_arrays import box_array, interval_mode, point_array
from ptzcbf_bench.verify.certify_feasible import qp_rows
from ptzcbf_bench.verify.context import CheckContext
from ptzcbf_bench.verify.intervals import MAYBE, Ambiguous, Iv, OrInf
from ptzcbf_bench.verify.verdict import Verdict, read_verdicts

ACC_BOX = ["v_f=0:40", "v_l=0:40", "D=0:200"]
RNG = np.random.default_rng(20261212)


# -- the arithmetic ---------------------------------------------------------------------------
def test_interval_semantics():
    x = Iv.hull(-1.0, 2.0)
    sq, prod = (x * x).bounds(), (x * Iv.hull(-1.0, 2.0)).bounds()  # one ball times itself is its square
    assert sq[0] > -1e-7 and sq[1] < 4 + 1e-7 and prod[0] < -1.9
    assert Iv.hull(0.0, 4.0).sqrt().bounds()[0] >= 0  # sqrt where defined (the hull dips below 0)
    with pytest.raises(TypeError, match="no single float"):
        float(x)
    with pytest.raises(Ambiguous):
        bool(x > 0)
    assert (x < 3) is True and (x > -2) is True
    arr = box_array(np.array([[-1.0, 5.0]]), np.array([[1.0, 6.0]]))
    with interval_mode():
        cond = arr > 0
        assert cond[0, 0] is MAYBE and cond[0, 1] is True
        w = np.where(cond, np.inf, arr)
        z = np.zeros(3)
        z[0] = 1.5
    assert isinstance(w[0, 0], OrInf) and w[0, 1] == math.inf
    assert np.zeros(3).dtype == np.float64  # the patch is gone outside the block
    assert isinstance(z[0], Iv) and isinstance(z[1], Iv)


def _synthetic(x: Any) -> Any:
    a, b = x[..., 0], x[..., 1]
    return (
        np.tanh(a) * np.exp(-(b**2))
        + np.abs(a - b) / (1.0 + b * b)
        + np.sqrt(a * a + 1.0)
        + np.minimum(a, b)
        + np.clip(b, -0.5, 0.5)
        + np.sin(3.0 * a) * np.cos(b)
        + np.log(2.0 + a * a)
        + a**3
        - np.max(x, axis=-1)
    )


def _functions() -> list[tuple[str, Any, np.ndarray, np.ndarray]]:
    """``(name, fn x (B, n) -> array (B, ...), lower, upper)``: the user code under test."""
    out: list[tuple[str, Any, np.ndarray, np.ndarray]] = [("synthetic", _synthetic, np.full(2, -3.0), np.full(2, 3.0))]
    for sc, lo, hi in (
        ("acc_seed_4_2", [0, 0, 0], [40, 40, 200]),
        ("fig1_single_integrator", [-1, -1], [4, 4]),
        ("fig1_unicycle", [-1, -1, -4], [4, 4, 4]),
        ("pendulum_angle_limit", [-1, -3], [1, 3]),
    ):
        case = CheckContext("pt_zcbf", sc).case()

        def lie(x: Any, case: Any = case) -> Any:
            h, lf, lg = lie_derivatives(case.system, case.spec.safe, x)
            return np.concatenate([np.stack([h, lf], axis=-1), lg], axis=-1)

        out.append((sc, lie, np.array(lo, float), np.array(hi, float)))
    method = CheckContext("pt_zcbf", "acc_seed_4_2").method()
    out.append(
        ("pt_zcbf rows", lambda x: method._build(x[..., :3], x[..., 3])[2], np.zeros(4), np.array([40, 40, 200, 4.9]))
    )
    return out


@pytest.mark.parametrize("name, fn, lower, upper", _functions(), ids=lambda v: v if isinstance(v, str) else "")
def test_enclosures_contain_dense_samples(name, fn, lower, upper):
    for _ in range(40):
        a, b = RNG.uniform(lower, upper), RNG.uniform(lower, upper)
        scale = 10.0 ** RNG.uniform(-4, 0)
        lo = np.minimum(a, b)
        hi = lo + scale * np.abs(b - a)
        with interval_mode():
            res = fn(box_array(lo[None], hi[None]))
        enc = np.asarray(res, dtype=object).reshape(1, -1)[0]
        X = np.vstack([lo, hi, RNG.uniform(lo, hi, size=(100, lo.size))])
        vals = np.asarray(fn(X), dtype=float).reshape(X.shape[0], -1)
        for e, col in zip(enc, vals.T):
            finite = col[np.isfinite(col)]
            if isinstance(e, OrInf):  # a switched-off row on part of the box: +inf or the row's b
                e = e.value
            if isinstance(e, float):
                assert np.all(col == e), (name, e, col)
                continue
            elo, ehi = e.bounds()
            tol = 1e-9 * (1.0 + np.abs(finite))
            assert np.all((finite >= elo - tol) & (finite <= ehi + tol)), (name, lo, hi, (elo, ehi), finite)


def test_not_evaluable_is_not_applicable():
    class Scalar(SingleIntegrator):
        def f(self, x: Any) -> Any:
            return np.vectorize(math.tanh)(x)  # math.tanh needs a float: not evaluable on intervals

    sc = _disc_scenario("scalar_si", system=Scalar())
    v = _check("control_sharing", "pt_zcbf", sc, budget_s=5.0)
    assert v.verdict == "not_applicable" and "float" in v.message


# -- ACC: Assumption 2 fails below v_f - v_l = tau (F_r(v_f) + u_max) / M --------------------
def _check(prop: str, method: Any, scenario: Any, **options: Any) -> Verdict:
    from ptzcbf_bench.model.registry import registry

    return registry().get("properties", prop)(method, scenario, certify=True, **options)


def test_acc_control_sharing_refuted_region():
    # a budget no loaded machine exhausts: the time target is benchmarks/certify_acc.py's, not a test's
    v = _check("control_sharing", "pt_zcbf", "acc_seed_4_2", box=ACC_BOX, min_width=2.0**-7, budget_s=600.0)
    c = v.certify
    assert v.verdict == "fails" and c is not None and c["decided_fraction"] >= 0.99 and not c["budget_exhausted"]
    case = CheckContext("pt_zcbf", "acc_seed_4_2").case()
    p, ex = case.system.params, case.spec.extras

    def v_l_star(vf: Any) -> Any:
        return vf - ex["tau_d"] * (p["f0"] + p["f1"] * vf + p["f2"] * vf * vf + ex["u_max"]) / p["M"]

    lo, hi = np.array([b[0] for b in c["refuted_boxes"]]), np.array([b[1] for b in c["refuted_boxes"]])
    assert not c["boxes_truncated"] and np.all(hi[:, 1] <= v_l_star(lo[:, 0]))  # every refuted box fails
    for w in c["witnesses"]:  # verified boundary points where the best input still gives dh_s/dt >= 0
        r, *_ = best_safety_rate(case.system, case.spec, np.asarray(w["state"]))
        assert r >= -1e-9 and abs(float(case.spec.safe.value(np.asarray(w["state"])))) <= 1e-9
    ulo, uhi = np.array([b[0] for b in c["undecided_boxes"]]), np.array([b[1] for b in c["undecided_boxes"]])
    vf, vl = RNG.uniform(0, 40, 4000), RNG.uniform(0, 40, 4000)
    X = np.column_stack([vf, vl, ex["tau_d"] * vf])
    rates = np.array([best_safety_rate(case.system, case.spec, x)[0] for x in X])

    def inside(x: Any, a: Any, b: Any) -> bool:
        return bool(len(a) and np.any(np.all((a <= x) & (x <= b), axis=1)))

    for x, r in zip(X, rates):
        if r >= 1e-9:  # failing boundary points: in a refuted or undecided box, never a proved one
            assert inside(x, lo, hi) or inside(x, ulo, uhi), x
        elif r <= -1e-9:
            assert not inside(x, lo, hi), x


# -- proofs ---------------------------------------------------------------------------------------
def _disc_scenario(name: str, system: Any = None) -> Scenario:
    """A single integrator, box input, one disc obstacle ``h_s = r - |p - o|``."""

    def factory(p: dict[str, Any]) -> dict[str, Any]:
        o, r = np.array([1.0, 0.5]), 0.6

        def hs(x: Any) -> Any:
            d = x - o
            return r - np.sqrt(np.einsum("...i,...i->...", d, d))

        def hs_grad(x: Any) -> Any:
            d = x - o
            return -d / np.sqrt(np.einsum("...i,...i->...", d, d))[..., None]

        def hg(x: Any) -> Any:
            return np.einsum("...i,...i->...", x - 2.0, x - 2.0)

        def hg_grad(x: Any) -> Any:
            return 2.0 * (x - 2.0)

        spec = Spec(
            SetFunction("h_g", hg, hg_grad),
            SetFunction("h_s", hs, hs_grad),
            InputSet.box([-1.0, -1.0], [1.0, 1.0], ("ux", "uy")),
            2.0,
        )
        return {"system": system or SingleIntegrator(), "spec": spec, "x0": np.array([0.0, 0.0])}

    return Scenario(name=name, description=name, system="single_integrator", defaults={"dt": 0.01, "horizon": 1.0},
                    factory=factory)  # fmt: skip


def test_condition_that_holds_is_proved():
    v = _check("control_sharing", "pt_zcbf", "fig1_single_integrator", box=["px=-1:4", "py=-1:4"], min_width=2.0**-10)
    assert v.verdict == "proved" and v.certify["complete"] and v.certify["undecided_fraction"] == 0
    disc = _disc_scenario("disc_si")
    for prop in ("control_sharing", "qp_feasible"):
        v = _check(prop, "pt_zcbf", disc, box=["px=-1:3", "py=-1:3"], min_width=2.0**-8, budget_s=20.0)
        assert v.verdict == "proved", (prop, v.note, v.message)
    back = Verdict.from_json(v.to_json())
    assert back.verdict == "proved" and back.certify == v.certify


def test_degenerate_points_stay_undecided():
    """Pendulum: on h_s = 0 at omega = 0 the input has no effect and dh_s/dt = 0 (not < 0).

    The boxes around those two points stay undecided; the points themselves are refuted (issue 27:
    the sampled check draws them and says fails, so certify must not say holds): theta_max^2 has no
    double square root, so each is a segment along theta at omega = 0 on which h_s changes sign and
    dh_s/dt = 0 exactly.
    """
    v = _check("control_sharing", "pt_zcbf", "pendulum_angle_limit", min_width=2.0**-12)
    c = v.certify
    assert v.verdict == "fails" and c["counts"]["refuted"] == 0 and 0 < c["undecided_fraction"] < 1e-5
    assert len(c["point_witnesses"]) == 2 and all(w["degenerate"] and w["equality"] for w in c["point_witnesses"])
    assert sorted(round(w["state"][0], 6) for w in c["point_witnesses"]) == [-0.45, 0.45]
    assert all(w["segment"][0][1] == w["segment"][1][1] == 0.0 for w in c["point_witnesses"])
    assert "measure zero" in v.cause and "strict" in v.cause
    theta_max = CheckContext("pt_zcbf", "pendulum_angle_limit").case().spec.extras["theta_max"]
    for lo, hi in c["undecided_boxes"]:
        assert abs(abs(0.5 * (lo[0] + hi[0])) - theta_max) < 1e-3 and hi[1] < 1e-2


# -- wrong rows are never proved; refuted boxes are infeasible where sampled ----------------------
class FlippedSafety(PTZCBF):
    name: ClassVar[str] = "flipped_safety"

    def _build(self, x: Any, t: Any) -> Any:
        q, A, b = super()._build(x, t)
        A[..., self._row_safe, :] = -A[..., self._row_safe, :]
        b[..., self._row_safe] = -b[..., self._row_safe]
        return q, A, b


class FlippedCBF(CLFCBF):
    name: ClassVar[str] = "flipped_cbf"

    def _build(self, x: Any, t: Any) -> Any:
        q, A, b = super()._build(x, t)
        A[..., self._row_cbf, :] = -A[..., self._row_cbf, :]
        b[..., self._row_cbf] = -b[..., self._row_cbf]
        return q, A, b


@pytest.mark.parametrize("method", [FlippedSafety, FlippedCBF])
def test_wrong_rows_are_never_proved(method):
    v = _check("qp_feasible", method, "acc_seed_4_2", box=ACC_BOX, min_width=2.0**-6, budget_s=6.0)
    assert v.verdict == "fails" and v.counterexample is not None, v.note
    m = CheckContext(method, "acc_seed_4_2").method()
    s_star, _, _ = phase1(m.build(np.asarray(v.counterexample.state), float(v.counterexample.time or 0.0)))
    assert s_star > -1e-9  # the witness: no feasible point (s* = 0 on h_s = 0 up to rounding)
    for lo, hi in v.certify["refuted_boxes"][:30]:
        for y in RNG.uniform(lo, hi, size=(5, len(lo))):
            s_star, _, _ = phase1(m.build(y[:3], float(y[3])))
            assert s_star > 0, (lo, hi, y)
    rows = qp_rows(m, point_array(np.asarray(v.counterexample.state[:3])[None]), point_array(np.zeros(1)))
    assert len(rows) == 1


# -- the command line -------------------------------------------------------------------------------
def test_cli_certify(tmp_path, capsys):
    out = tmp_path / "cert.json"
    base = ["verify", "--certify", "--method", "pt_zcbf", "--scenario", "fig1_single_integrator"]
    args = [*base, "--property", "control_sharing", "--box", "px=-1:4", "--box", "py=-1:4", "--min-width", "0.001"]
    assert main([*args, "--out", str(out)]) == 0
    _, (v,) = read_verdicts(out)
    assert v.verdict == "proved" and v.certify is not None and v.certify["boxes"] > 0
    assert "--certify" in v.reproduce and "--box=px=-1:4" in v.reproduce
    assert json.loads(out.read_text())["verdicts"][0]["statistics"]["certify"]["complete"] is True
    assert main([*base, "--box", "nope=0:1", "--out", str(out)]) == 2
    assert main([*base, "--property", "forward_invariance", "--out", str(out)]) == 2
    assert main(["verify", "--box", "px=0:1", "--out", str(out)]) == 2  # --box needs --certify
    assert main([*base, "--box", "px=1:0", "--out", str(out)]) == 2
    capsys.readouterr()


def test_refuted_boxes_are_reported_with_state_names():
    v = _check("control_sharing", "pt_zcbf", "acc_seed_4_3", box=ACC_BOX, min_width=2.0**-5, budget_s=10.0)
    assert v.verdict == "fails" and v.certify["region"]["names"] == ["v_f", "v_l", "D"]
    assert v.counterexample is not None and v.counterexample.state_names == ["v_f", "v_l", "D"]
    c = v.certify
    boxes = np.array(c["refuted_boxes"])  # merged neighbours: fewer boxes than decided, the same volume
    assert 0 < len(boxes) <= c["counts"][REFUTED] and not c["boxes_truncated"]
    span = np.array([40.0, 40.0, 200.0])
    volume = float(np.prod((boxes[:, 1] - boxes[:, 0]) / span, axis=1).sum())
    assert volume == pytest.approx(c["refuted_fraction"], rel=1e-9)


def test_merge_boxes_keeps_the_union():
    from ptzcbf_bench.verify.certify import merge_boxes

    g = np.arange(4.0)
    X, Y = np.meshgrid(g, g)
    lo = np.column_stack([X.ravel(), Y.ravel()])
    keep = ~((lo[:, 0] == 3) & (lo[:, 1] == 3))  # an L-shape: 15 unit boxes, not one box
    a, b = merge_boxes(lo[keep], lo[keep] + 1)
    assert 1 < len(a) < 15 and float(np.prod(b - a, axis=1).sum()) == 15.0
    pts = RNG.uniform(0, 4, (2000, 2))
    inside_merged = np.any(np.all((a[None] <= pts[:, None]) & (pts[:, None] <= b[None]), axis=2), axis=1)
    assert np.array_equal(inside_merged, ~((pts[:, 0] > 3) & (pts[:, 1] > 3)))


# -- refinement at the faces of the region; boundary points near a corner -----------------------
def _wedge_decider(c: float) -> Any:
    """Refuted below ``y = x - c`` (whole boxes), proved above: a claim whose edge meets ``y = 0``."""

    def decide(lo: np.ndarray, hi: np.ndarray, hints: list[Any]) -> tuple[list[str], list[Any], list[Any]]:
        status = ["refuted" if b[1] <= a[0] - c else "proved" if a[1] > b[0] - c else "split" for a, b in zip(lo, hi)]
        return status, [None] * len(status), [None] * len(status)

    return decide


@pytest.mark.parametrize("c", [1.0 + 1 / 3, 1.7])
def test_face_refinement_reaches_the_corner(c):
    from ptzcbf_bench.verify.certify import Region, branch_and_bound

    region = Region(("x", "y"), np.zeros(2), np.full(2, 4.0), (True, True))
    corner = np.array([c, 0.0])
    gaps = {}
    for k in (0, 2):
        res = branch_and_bound(region, _wedge_decider(c), min_width=2.0**-6, budget_s=20.0, refine=1, face_refine=k)
        lo, hi = res.boxes_of(REFUTED)
        assert np.all(hi[:, 1] <= lo[:, 0] - c)  # every refuted box lies below the edge, at the face too
        assert res.decided_volume + res.undecided_volume == pytest.approx(1.0)
        nominal = res.finest_width * region.span
        gaps[k] = float(np.min(np.max(np.maximum(np.maximum(lo - corner, corner - hi), 0) / nominal, axis=1)))
        assert res.face_width == res.finest_width * 0.5**k and res.to_dict()["face_finest_width"] == res.face_width
    assert gaps[0] > 1.0 >= gaps[2]  # an isotropic box of the final width cannot fit the sliver; face boxes do
    with pytest.raises(InvalidArgument):
        branch_and_bound(region, _wedge_decider(c), face_refine=-1)


def test_boundary_point_where_the_boundary_cuts_a_corner():
    from ptzcbf_bench.verify.certify_sharing import boundary_witness

    grad = np.array([1.0, -1.0])
    h = SetFunction("h", lambda x: x[..., 0] - x[..., 1] - 0.9, lambda x: np.broadcast_to(grad, np.shape(x)))
    found = boundary_witness(h, np.zeros(2), np.ones(2))  # {h = 0} cuts the corner (1, 0) only
    assert found is not None and "segment" in found[0]
    a, b = (np.asarray(p) for p in found[0]["segment"])
    assert np.all((a >= 0) & (a <= 1)) and np.all((b >= 0) & (b <= 1))
    assert float(h.value(a)) * float(h.value(b)) <= 0 and np.linalg.norm(a - b) < 1e-9


def test_a_region_that_never_meets_the_premise_is_not_proved():
    """``h_s = 1.82 v_f - D < 0`` on the whole box: Assumption 2 holds vacuously, which proves nothing."""
    box = {"v_f": (0.0, 1.0), "v_l": (0.0, 1.0), "D": (100.0, 200.0)}
    v = _check("control_sharing", "pt_zcbf", "acc_seed_4_2", box=box, budget_s=60.0)
    assert v.verdict == "not_applicable", v.summary()
    assert "nothing to prove" in v.summary() and "v_f in [0, 1]" in v.summary()
