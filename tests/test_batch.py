"""The batch path: the exact batched QP solver, its independent check, simulate_batch, scenario sweeps."""

from __future__ import annotations

from fractions import Fraction
from typing import Any, ClassVar

import numpy as np
import pytest

from ptzcbf_bench import ControlAffineSystem, InputSet, InvalidArgument, Method, SetFunction, ShapeError, Spec
from ptzcbf_bench.engine.batch import (
    STATUS_CODES,
    batch_residuals,
    prepare_scenario_batch,
    run_scenario_batch,
    simulate_batch,
    solve_batch,
    solve_qp_batch,
)
from ptzcbf_bench.engine.metrics import summarize
from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.model.errors import NonFiniteError
from ptzcbf_bench.model.qp import QP, residuals
from ptzcbf_bench.model.registry import registry

quadprog = pytest.importorskip("quadprog")

OPT, INF = 0, 1


def ref_quadprog(H, q, A, b):
    """quadprog on the active rows: (z, y) or None when it reports infeasibility."""
    act = np.isfinite(b)
    if not act.any():
        return np.linalg.solve(H, -q), np.zeros(len(b))
    try:
        z, *_, lag, _iact = quadprog.solve_qp(H, -q, -A[act].T.copy(), -b[act], 0)
    except ValueError as exc:
        assert "inconsistent" in str(exc)
        return None
    y = np.zeros(len(b))
    y[act] = lag
    return z, y


def exact_kkt(H, q, A, b, active):
    """The KKT point of the equality-constrained QP on ``active`` rows, in exact rational arithmetic."""
    nz = len(q)
    rows = [j for j in range(len(b)) if active[j]]
    n = nz + len(rows)
    M = [[Fraction(0)] * (n + 1) for _ in range(n)]
    for i in range(nz):
        for j in range(nz):
            M[i][j] = Fraction(H[i, j])
        for jj, r in enumerate(rows):
            M[i][nz + jj] = Fraction(A[r, i])
        M[i][n] = -Fraction(q[i])
    for jj, r in enumerate(rows):
        for i in range(nz):
            M[nz + jj][i] = Fraction(A[r, i])
        M[nz + jj][n] = Fraction(b[r])
    for c in range(n):
        p = next(r for r in range(c, n) if M[r][c] != 0)
        M[c], M[p] = M[p], M[c]
        for r in range(n):
            if r != c and M[r][c] != 0:
                f = M[r][c] / M[c][c]
                M[r] = [a - f * bb for a, bb in zip(M[r], M[c])]
    return [M[i][n] / M[i][i] for i in range(nz)]


def rel(a, b):
    return float(np.max(np.abs(a - b)) / max(float(np.max(np.abs(b))), 1e-300))


def random_qps(rng, B, nz, nc, *, per_member_H=False, inactive=0.2):
    M = rng.normal(size=(B if per_member_H else 1, nz, nz))
    H = M @ np.swapaxes(M, 1, 2) + 0.5 * np.eye(nz)
    H = H if per_member_H else H[0]
    q = rng.normal(size=(B, nz)) * 3
    A = rng.normal(size=(B, nc, nz))
    b = rng.normal(size=(B, nc))
    b[rng.random((B, nc)) < inactive] = np.inf
    return H, q, A, b


# -- the solver ------------------------------------------------------------------------
@pytest.mark.parametrize(("nz", "nc", "per_member"), [(1, 3, False), (3, 4, True), (4, 7, False), (6, 10, True)])
def test_solver_matches_quadprog_on_random_qps(rng, nz, nc, per_member):
    B = 300
    H, q, A, b = random_qps(rng, B, nz, nc, per_member_H=per_member)
    sol = solve_qp_batch(H, q, A, b)
    n_opt = n_inf = 0
    for i in range(B):
        Hi = H[i] if per_member else H
        ref = ref_quadprog(Hi, q[i], A[i], b[i])
        if ref is None:
            assert sol.status[i] == INF, i
            assert np.all(np.isnan(sol.z[i]))
            n_inf += 1
            continue
        z, y = ref
        assert sol.status[i] == OPT, (i, STATUS_CODES[sol.status[i]])
        assert rel(sol.z[i], z) <= 1e-8
        assert np.max(np.abs(sol.y[i] - y)) <= 1e-8 * max(1.0, float(np.max(np.abs(y))))
        assert np.all(sol.y[i] >= 0) and np.all(sol.y[i][~np.isfinite(b[i])] == 0)
        n_opt += 1
    assert n_opt > B // 4 and n_inf > 0  # both kinds of member occur


def test_solver_exact_on_badly_scaled_diagonal_costs(rng):
    # cost weights over 10 decades (the ACC has 2/M^2 ~ 7e-7 against 400); checked
    # against the KKT point of the final active set in rational arithmetic
    B, nz, nc = 60, 4, 6
    H = np.diag(10.0 ** rng.uniform(-7, 3, nz))
    _, q, A, b = random_qps(rng, B, nz, nc)
    q *= 10.0 ** rng.uniform(-2, 4, (B, 1))
    sol = solve_qp_batch(H, q, A, b)
    checked = 0
    for i in np.flatnonzero(sol.status == OPT)[:25]:
        exact = exact_kkt(H, q[i], A[i], b[i], sol.y[i] > 0)
        err = max(abs(Fraction(float(sol.z[i, j])) - exact[j]) for j in range(nz))
        assert float(err) <= 1e-12 * float(max(abs(v) for v in exact)), i
        checked += 1
    assert checked >= 10


@pytest.fixture(scope="module")
def acc_method():
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0})[0]
    return make_controller(case, "pt_zcbf", "quadprog")


@pytest.mark.parametrize("t", [0.0, 0.5, 4.99, 5.0, 12.0])
def test_solver_on_acc_pt_zcbf_qps(acc_method, t):
    """The real QPs (u in newtons, weight 2/M^2): incl. the switched-off stability row and t -> T."""
    ctrl = acc_method
    rng = np.random.default_rng(7)
    B = 400
    X = np.column_stack([rng.uniform(10, 32, B), rng.uniform(5, 25, B), rng.uniform(5, 200, B)])
    qps = ctrl.method.build_batch(X, t)
    assert np.isinf(qps.b).any() and np.isfinite(qps.b).any()  # the s_bar switch is on for some members
    sol = solve_batch(qps)
    assert np.all(sol.status == OPT)
    for i in range(0, B, 7):
        ref = ctrl.solver.solve(qps[i])
        assert ref.found
        assert rel(sol.z[i], ref.z) <= 1e-8
        assert np.max(np.abs(sol.y[i] - ref.y)) <= 1e-8 * max(1.0, float(np.max(np.abs(ref.y))))
    # componentwise exact (quadprog itself is off by up to ~1e-10 on small components near t = T)
    for i in range(0, B, 50):
        exact = exact_kkt(qps.H, qps.q[i], qps.A[i], qps.b[i], sol.y[i] > 0)
        for j, e in enumerate(exact):
            assert float(abs(Fraction(float(sol.z[i, j])) - e)) <= 1e-14 * max(float(abs(e)), 1e-300)


def test_solver_infeasible_error_and_warm_start():
    H = np.eye(2)
    A = np.zeros((5, 3, 2))
    b = np.zeros((5, 3))
    q = np.zeros((5, 2))
    A[0, 0], b[0, 0], A[0, 1], b[0, 1] = [1, 0], -1.0, [-1, 0], -1.0  # z0 <= -1 and z0 >= 1
    b[0, 2] = np.inf
    b[1, 0] = -1.0  # a zero row 0 <= -1
    b[1, 1:] = np.inf
    A[2, 0], b[2, 0] = [1, 1], -2.0  # feasible: min |z|^2 s.t. z0 + z1 <= -2 -> z = (-1, -1)
    b[2, 1:] = np.inf
    q[3, 0] = np.nan  # bad data -> error for that member only
    b[4, 0] = -np.inf
    sol = solve_qp_batch(H, q, A, b)
    assert [STATUS_CODES[s].value for s in sol.status] == [
        "primal_infeasible",
        "primal_infeasible",
        "optimal",
        "error",
        "error",
    ]
    np.testing.assert_allclose(sol.z[2], [-1.0, -1.0], rtol=1e-15)
    np.testing.assert_allclose(sol.y[2], [1.0, 0.0, 0.0], rtol=1e-15)
    assert not sol.found[[0, 1, 3, 4]].any()
    # warm start: a right guess is accepted (0 iterations), a wrong one falls back to the cold start
    active = np.zeros((5, 3), dtype=np.int8)
    active[2, 1] = 1  # wrong guess for member 2 (an inactive row)
    again = solve_qp_batch(H, q, A, b, active=active)
    np.testing.assert_allclose(again.z[2], [-1.0, -1.0], rtol=1e-15)
    assert active[2].tolist() == [1, 0, 0]
    third = solve_qp_batch(H, q, A, b, active=active)
    assert third.iterations[2] == 0 and third.status[2] == OPT


def test_check_marks_a_wrong_claim_inaccurate():
    H = np.eye(2)
    q = np.array([[1.0, 0.0]])
    A = np.array([[[1.0, 1.0]]])
    b = np.array([[-1.0]])
    z = np.array([[0.0, 0.0]])  # violates the row
    r = batch_residuals(H, q, A, b, z, np.zeros((1, 1)))
    assert not r.passed[0] and r.primal[0] == 1.0


def test_batch_residuals_equal_qp_residuals(rng):
    B, nz, nc = 80, 3, 5
    H, q, A, b = random_qps(rng, B, nz, nc, per_member_H=True)
    sol = solve_qp_batch(H, q, A, b)
    z = sol.z + rng.normal(scale=1e-4, size=sol.z.shape) * (rng.random((B, 1)) < 0.5)  # some perturbed
    y = np.where(np.isfinite(sol.y), sol.y, 0.0)
    z[0] = np.nan
    for yy in (y, None):
        r = batch_residuals(H, q, A, b, z, yy)
        for i in range(B):
            one = residuals(QP(H[i], q[i], A[i], b[i], ["z"] * nz, ["r"] * nc), z[i], None if yy is None else yy[i])
            assert bool(r.passed[i]) == one.passed
            for name in ("primal", "primal_rel", "dual", "dual_rel", "gap", "gap_rel", "dual_sign"):
                a, e = getattr(r, name)[i], getattr(one, name)
                assert (np.isnan(a) and np.isnan(e)) or a == pytest.approx(e, rel=1e-9, abs=1e-12), name
    # the compiled check inside the solver agrees with the reference one
    r = batch_residuals(H, q, A, b, sol.z, sol.y)
    np.testing.assert_array_equal(r.passed, sol.residuals.passed)
    np.testing.assert_allclose(sol.residuals.dual_rel, r.dual_rel, rtol=1e-6, atol=1e-15)


@pytest.mark.parametrize(
    ("kwargs", "name", "exc"),
    [
        ({"H": np.eye(2)[None, None]}, "H", ShapeError),
        ({"H": -np.eye(2)}, "H", InvalidArgument),
        ({"H": np.array([[1.0, 0.5], [0.0, 1.0]])}, "H", InvalidArgument),
        ({"q": np.zeros((3, 3))}, "q", ShapeError),
        ({"A": np.zeros((3, 1, 3))}, "A", ShapeError),
        ({"b": np.zeros((3, 2))}, "b", ShapeError),
        ({"max_iter": 0}, "max_iter", InvalidArgument),
        ({"active": np.zeros((3, 1))}, "active", ShapeError),
    ],
)
def test_solver_bad_input_names_the_argument(kwargs, name, exc):
    args: dict[str, Any] = {"H": np.eye(2), "q": np.zeros((3, 2)), "A": np.zeros((3, 1, 2)), "b": np.zeros((3, 1))}
    args.update(kwargs)
    extra = {k: args.pop(k) for k in ("max_iter", "active") if k in args}
    with pytest.raises(exc) as info:
        solve_qp_batch(args["H"], args["q"], args["A"], args["b"], **extra)
    assert info.value.name == name


# -- simulate_batch against the per-trajectory path ----------------------------------------
def traj_rel(tb, tr):
    out = 0.0
    for a, e in ((tb.x, tr.x), (tb.u, tr.u), (tb.records["delta1"], tr.records["delta1"])):
        a = a.reshape(len(a), -1)
        e = e.reshape(len(e), -1)
        scale = np.maximum(np.abs(e).max(axis=0), 1e-300)
        out = max(out, float(np.max(np.abs(a - e) / scale)))
    return out


def test_simulate_batch_matches_run_case():
    """acc_seed_4_2 over 3 s: each kept member equals run_case with quadprog to 1e-8."""
    vf0 = np.array([14.0, 18.5, 22.0, 26.0, 30.0, 30.0])
    D0 = np.array([150.0, 150.0, 60.0, 150.0, 150.0, 40.0])  # D0 = 40 starts with h_s > s_bar
    X0 = np.column_stack([vf0, np.full(6, 10.0), D0])
    setup = prepare_scenario_batch("acc_seed_4_2", "pt_zcbf", {"horizon": 3.0}, x0_sweep=X0)
    res = setup.run(keep=range(6))
    scen = registry().scenario("acc_seed_4_2")
    for i in range(6):
        case = scen.cases({"horizon": 3.0, "v_f0": float(vf0[i]), "D0": float(D0[i])})[0]
        tr = run_case(case, "pt_zcbf", "quadprog")
        tb = res.kept[i]
        assert tb.t.tolist() == tr.t.tolist()
        assert traj_rel(tb, tr) <= 1e-8, i
        assert list(tb.records["status"]) == list(tr.records["status"])
    assert res.meta["status_counts"] == {"optimal": 6 * 301}


def test_parameter_sweep_with_disturbance_matches_run_case():
    """acc_seed_4_3's C_delta per member (C_delta = 0 has no disturbance at all) over 2 s."""
    c = np.array([0.0, 10.0, 40.0])
    setup = prepare_scenario_batch("acc_seed_4_3", "pt_zcbf", {"horizon": 2.0}, param_sweep={"C_delta": c})
    assert setup.disturbance is not None
    res = setup.run(keep=[0, 1, 2])
    assert res.metrics["C_delta"].tolist() == c.tolist()
    scen = registry().scenario("acc_seed_4_3")
    for i, cd in enumerate(c):
        tr = run_case(scen.cases({"horizon": 2.0, "C_delta": float(cd)})[0], "pt_zcbf", "quadprog")
        assert traj_rel(res.kept[i], tr) <= 1e-8, cd
    # a disturbance with a leader profile: shared closure values stay scalars
    setup2 = prepare_scenario_batch(
        "acc_seed_4_3", "pt_zcbf", {"horizon": 1.0, "leader_a_amp": 0.5}, param_sweep={"C_delta": c}
    )
    res2 = setup2.run(keep=[2])
    tr2 = run_case(scen.cases({"horizon": 1.0, "leader_a_amp": 0.5, "C_delta": 40.0})[0], "pt_zcbf", "quadprog")
    assert traj_rel(res2.kept[2], tr2) <= 1e-8


def test_streamed_metrics_equal_summarize_on_kept_members():
    # 6 s: past T = 5, so h_g_at_T and the gain cap region are covered
    rng = np.random.default_rng(11)
    B = 12
    X0 = np.column_stack([rng.uniform(14, 30, B), np.full(B, 10.0), rng.uniform(40, 200, B)])
    setup = prepare_scenario_batch("acc_seed_4_2", "pt_zcbf", {"horizon": 6.0}, x0_sweep=X0)
    keep = [0, 3, 4, 11]
    res = setup.run(keep=keep)
    assert sorted(res.kept) == keep  # memory mode: only the subset is recorded
    assert len(res.metrics) == B
    for i in keep:
        full = summarize(res.kept[i], setup.method.spec)
        row = res.metrics.loc[i]
        for key, value in full.items():
            if key == "solve_time_median_s":
                continue
            got = row[key]
            if isinstance(value, float) and np.isnan(value):
                assert np.isnan(got), key
            else:
                assert got == value, (i, key, got, value)
        assert row["max_abs_u"] == float(np.max(np.abs(res.kept[i].u)))
    none = setup.run()
    assert none.kept == {}
    assert none.metrics.drop(columns=[c for c in none.metrics if c.startswith("x0_")]).equals(
        res.metrics.drop(columns=[c for c in res.metrics if c.startswith("x0_")])
    )


def test_run_scenario_batch_default_sweep_and_frame():
    frame = run_scenario_batch("acc_seed_4_2", "pt_zcbf", {"horizon": 0.5})
    assert len(frame) == 17 and frame["v_f0"].tolist() == [float(v) for v in range(14, 31)]
    for col in ("max_h_s", "t_max_h_s", "goal_entry_time_s", "input_use", "max_delta1", "n_failures", "steps"):
        assert col in frame.columns
    assert (frame["steps"] == 50).all() and (frame["n_failures"] == 0).all()
    assert frame["input_use"].max() <= 1.0 + 1e-12


# -- failure handling and bad input --------------------------------------------------------
class Integrator(ControlAffineSystem):
    name = "integrator"
    state_names: ClassVar[tuple[str, ...]] = ("x",)
    input_names: ClassVar[tuple[str, ...]] = ("u",)

    def f(self, x):
        return np.zeros(np.shape(x))

    def g(self, x):
        return np.ones((*np.shape(x), 1))


class Contradiction(Method):
    """``u <= -1`` and ``u >= 1`` wherever ``x > 0`` (infeasible), else ``|u| <= 1`` with cost ``(u - 2)^2``."""

    name = "contradiction"

    def _var_names(self):
        return ("u",)

    def _row_names(self):
        return ("upper", "lower")

    def cost_matrix(self):
        return np.eye(1)

    def _build(self, x, t):
        lead = x.shape[:-1]
        bad = x[..., 0] > 0
        q = np.full((*lead, 1), -2.0)
        A = np.broadcast_to(np.array([[1.0], [-1.0]]), (*lead, 2, 1)).copy()
        b = np.where(bad[..., None], -1.0, 1.0) * np.ones((*lead, 2))
        return q, A, b


def toy():
    sys_ = Integrator()
    h = SetFunction("h", lambda x: x[..., 0] - 100.0, lambda x: np.ones(np.shape(x)))
    spec = Spec(goal=h, safe=h, inputs=InputSet.box(-5.0, 5.0, ("u",)), T=1.0)
    return sys_, Contradiction(sys_, spec)


def test_failed_members_hold_their_input_and_count():
    sys_, meth = toy()
    X0 = np.array([[-10.0], [0.5]])  # member 1 is infeasible from the start
    res = simulate_batch(sys_, meth, X0, dt=0.1, horizon=1.0, keep=[0, 1])
    assert res.metrics["n_failures"].tolist() == [0, 11]
    assert res.metrics["n_fallbacks"].tolist() == [0, 11]
    assert np.all(res.kept[1].u == 0.0)  # the point of U closest to 0, held
    assert np.all(res.kept[0].u == 1.0)
    assert set(res.kept[1].records["status"]) == {"primal_infeasible"}
    assert res.meta["status_counts"] == {"optimal": 11, "primal_infeasible": 11}
    with pytest.raises(Exception, match="member 1 at step 0"):
        simulate_batch(sys_, meth, X0, dt=0.1, horizon=1.0, on_failure="raise")


@pytest.mark.parametrize(
    ("kwargs", "name", "exc"),
    [
        ({"X0": np.zeros((2, 3))}, "X0", ShapeError),
        ({"X0": np.zeros(2)}, "X0", ShapeError),
        ({"X0": np.zeros((0, 1))}, "X0", ShapeError),
        ({"X0": np.array([[0.0], [np.nan]])}, "X0", NonFiniteError),
        ({"keep": [5]}, "keep", InvalidArgument),
        ({"keep": [0, 0]}, "keep", InvalidArgument),
        ({"keep": [0.5]}, "keep", InvalidArgument),
        ({"dt": 0.3}, "horizon", InvalidArgument),
        ({"dt": -1.0}, "dt", InvalidArgument),
        ({"on_failure": "retry"}, "on_failure", InvalidArgument),
        ({"disturbance": 3}, "disturbance", InvalidArgument),
        ({"columns": {"c": [1.0]}}, "columns['c']", ShapeError),
    ],
)
def test_simulate_batch_bad_input_names_the_argument(kwargs, name, exc):
    sys_, meth = toy()
    args: dict[str, Any] = {"X0": np.array([[-1.0], [-2.0]]), "dt": 0.1, "horizon": 1.0}
    args.update(kwargs)
    X0 = args.pop("X0")
    with pytest.raises(exc) as info:
        simulate_batch(sys_, meth, X0, **args)
    assert info.value.name == name


def test_scenario_batch_bad_input():
    with pytest.raises(InvalidArgument) as info:
        prepare_scenario_batch("acc_seed_4_2", "pt_zcbf", param_sweep={"nope": [1.0]})
    assert info.value.name == "param_sweep"
    with pytest.raises(InvalidArgument) as info:  # M changes the system: not one batch
        prepare_scenario_batch("acc_seed_4_2", "pt_zcbf", param_sweep={"M": [1650.0, 1700.0]})
    assert info.value.name == "param_sweep" and "system" in info.value.reason
    with pytest.raises(ShapeError) as info:
        prepare_scenario_batch("acc_seed_4_2", "pt_zcbf", param_sweep={"v_f0": [14.0, 15.0], "D0": [100.0]})
    assert info.value.name == "param_sweep['D0']"
    with pytest.raises(NonFiniteError) as info:
        prepare_scenario_batch("acc_seed_4_2", "pt_zcbf", x0_sweep=[[np.nan, 10.0, 100.0]])
    assert info.value.name == "x0_sweep"
    with pytest.raises(InvalidArgument) as info:
        prepare_scenario_batch(
            "acc_seed_4_2", "pt_zcbf", x0_sweep=np.zeros((2, 3)) + 20, param_sweep={"v_f0": [14.0, 15.0]}
        )
    assert info.value.name == "x0_sweep"


class Blowup(Integrator):
    name = "blowup"

    def f(self, x):
        return 50.0 * np.minimum(x + 1.0, 0.0) ** 3  # no drift for x >= -1, blows up below


def test_diverging_member_terminates_like_simulate():
    from ptzcbf_bench import QPController, simulate
    from ptzcbf_bench.solvers.quadprog_ import QuadprogBackend

    sys_ = Blowup()
    _, meth = toy()
    meth = Contradiction(sys_, meth.spec)
    X0 = np.array([[-0.01], [-3.0]])  # member 1 (x -> -inf) overflows within a few steps
    res = simulate_batch(sys_, meth, X0, dt=0.1, horizon=2.0, keep=[0, 1])
    for i in (0, 1):
        ctrl = QPController(meth, QuadprogBackend())
        tr = simulate(sys_, ctrl, X0[i], dt=0.1, horizon=2.0)
        tb = res.kept[i]
        assert len(tb) == len(tr) and tb.meta.get("terminated", "") == tr.meta.get("terminated", "")
        np.testing.assert_allclose(tb.x, tr.x, rtol=1e-12)
        full = summarize(tb, meth.spec)
        for key in ("max_h_s", "t_max_h_s", "input_use", "n_failures", "steps", "terminated"):
            assert res.metrics.loc[i, key] == full[key], key
    assert res.metrics.loc[1, "terminated"].startswith("non-finite state after step")
    assert res.metrics.loc[0, "steps"] == 20 and res.metrics.loc[1, "steps"] < 20
