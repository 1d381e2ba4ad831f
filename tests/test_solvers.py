"""The QP solver backends against an exact, independent reference.

The reference enumerates active sets and solves each KKT system in exact rational
arithmetic (``fractions.Fraction``), so it is exact for the float data it is given and
shares no code with any backend. Exact backends (quadprog, daqp) must match it on every
feasible QP; iterative ones must match it on well-conditioned QPs, and on the badly
scaled ACC PT-ZCBF QPs they only must never *claim* a wrong answer: ``found`` implies
close to the reference (the independent check never lets a wrong answer through).
"""

from __future__ import annotations

from collections.abc import Callable
from fractions import Fraction
from itertools import combinations
from typing import Any

import numpy as np
import pytest

from ptzcbf_bench import registry
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.solution import Status
from ptzcbf_bench.solvers.base import RawResult, SolverBackend
from ptzcbf_bench.solvers.clarabel_ import ClarabelBackend
from ptzcbf_bench.solvers.cvxpy_ import CvxpyBackend
from ptzcbf_bench.solvers.daqp_ import DAQPBackend
from ptzcbf_bench.solvers.gi_ import GIBackend
from ptzcbf_bench.solvers.osqp_ import OSQPBackend
from ptzcbf_bench.solvers.proxsuite_ import ProxsuiteBackend
from ptzcbf_bench.solvers.quadprog_ import QuadprogBackend

BUILT_IN: list[type[SolverBackend]] = [
    QuadprogBackend,
    DAQPBackend,
    OSQPBackend,
    ClarabelBackend,
    ProxsuiteBackend,
    CvxpyBackend,
]
# Every registered backend passes these checks: the built-ins first, then whatever else is
# registered (the built-in gi backend, third-party plugins), so a new plugin is covered here.
BACKENDS: list[type[SolverBackend]] = BUILT_IN + [
    registry().solver(name) for name in registry().names("solvers") if registry().solver(name) not in BUILT_IN
]
EXACT = [b for b in BACKENDS if b.exact]
ITERATIVE = [b for b in BACKENDS if not b.exact]


def _ids(classes: list[type[SolverBackend]]) -> list[str]:
    return [c.name for c in classes]


def make(cls: type[SolverBackend], **kwargs: Any) -> SolverBackend:
    """Instantiate ``cls``, skipping the test when its package is not installed."""
    avail = cls.availability()
    if not avail.available:
        pytest.skip(f"{cls.name} unavailable: {avail.reason}")
    return cls(**kwargs)


# ---------------------------------------------------------------------------------
# Exact reference: enumerate active sets, solve KKT in rationals.
# ---------------------------------------------------------------------------------
def _solve_exact(K: list[list[Fraction]], rhs: list[Fraction]) -> list[Fraction] | None:
    """Gauss-Jordan elimination in exact arithmetic; ``None`` if ``K`` is singular."""
    n = len(rhs)
    M = [[*row, r] for row, r in zip(K, rhs, strict=True)]
    for col in range(n):
        piv = next((r for r in range(col, n) if M[r][col] != 0), None)
        if piv is None:
            return None
        M[col], M[piv] = M[piv], M[col]
        p = M[col][col]
        M[col] = [v / p for v in M[col]]
        for r in range(n):
            if r != col and M[r][col] != 0:
                f = M[r][col]
                M[r] = [a - f * c for a, c in zip(M[r], M[col], strict=True)]
    return [M[r][n] for r in range(n)]


def _kkt_exact(
    H: list[list[Fraction]], q: list[Fraction], A: list[list[Fraction]], b: list[Fraction], S: tuple[int, ...]
) -> tuple[list[Fraction], list[Fraction]] | None:
    n, k = len(q), len(S)
    K = [H[i][:] + [A[s][i] for s in S] for i in range(n)]
    K += [A[s][:] + [Fraction(0)] * k for s in S]
    sol = _solve_exact(K, [-v for v in q] + [b[s] for s in S])
    if sol is None:
        return None
    return sol[:n], sol[n:]


def reference_solve(qp: QP) -> tuple[np.ndarray, np.ndarray] | None:
    """Exact minimiser and multipliers of ``qp``, or ``None`` if it is infeasible.

    Parameters
    ----------
    qp : QP
        A small strictly convex QP (n <= 4, at most 7 active rows).

    Returns
    -------
    (z, y) : ndarray, shape (n,), and ndarray, shape (m,)
        The KKT point (``y = 0`` on inactive rows), or ``None`` when no active set
        gives a primal feasible point with ``y >= 0`` (for a strictly convex QP that
        means infeasible).
    """
    act = [i for i in range(qp.n_rows) if np.isfinite(qp.b[i])]
    n = qp.n_vars
    assert n <= 4 and len(act) <= 7
    H = [[Fraction(float(v)) for v in row] for row in qp.H]
    q = [Fraction(float(v)) for v in qp.q]
    A = [[Fraction(float(v)) for v in row] for row in qp.A]
    b = [Fraction(float(v)) if np.isfinite(v) else Fraction(0) for v in qp.b]
    # Float screening decides the order in which subsets are verified exactly: the
    # likely optimum first, then everything else (so screening can never cause a miss).
    candidates = [S for k in range(min(n, len(act)) + 1) for S in combinations(act, k)]
    candidates.sort(key=lambda S: _float_kkt_badness(qp, S, act))
    for S in candidates:
        kkt = _kkt_exact(H, q, A, b, S)
        if kkt is None:
            continue
        z, yS = kkt
        if any(v < 0 for v in yS):
            continue
        if any(sum((A[i][j] * z[j] for j in range(n)), Fraction(0)) > b[i] for i in act):
            continue
        y = np.zeros(qp.n_rows)
        for s, v in zip(S, yS, strict=True):
            y[s] = float(v)
        return np.array([float(v) for v in z]), y
    return None


def _float_kkt_badness(qp: QP, S: tuple[int, ...], act: list[int]) -> float:
    n, k = qp.n_vars, len(S)
    AS = qp.A[list(S)] if k else np.zeros((0, n))
    K = np.block([[qp.H, AS.T], [AS, np.zeros((k, k))]])
    try:
        sol = np.linalg.solve(K, np.concatenate([-qp.q, qp.b[list(S)]]))
    except np.linalg.LinAlgError:
        return np.inf
    z, y = sol[:n], sol[n:]
    scale = 1.0 + np.abs(qp.b[act]) + np.abs(qp.A[act]) @ np.abs(z)
    viol = float(np.max(np.maximum(qp.A[act] @ z - qp.b[act], 0.0) / scale, initial=0.0))
    neg = float(np.max(np.maximum(-y, 0.0), initial=0.0)) / (1.0 + float(np.abs(y).max(initial=0.0)))
    return viol + neg


# ---------------------------------------------------------------------------------
# Test QPs
# ---------------------------------------------------------------------------------
def random_qp(seed: int, n: int, m: int, n_inactive: int = 0) -> QP:
    """A well-conditioned random QP with some rows active at the optimum."""
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    H = M @ M.T + n * np.eye(n)
    A = rng.normal(size=(m, n))
    z0 = rng.normal(size=n)
    b = A @ z0 + rng.uniform(0.0, 1.0, size=m)  # z0 is feasible
    q = -H @ (z0 + 3.0 * rng.normal(size=n))  # unconstrained minimiser far from z0
    b[rng.choice(m, size=n_inactive, replace=False)] = np.inf
    return QP(H, q, A, b, [f"z{i}" for i in range(n)], [f"r{i}" for i in range(m)])


M_ACC = 1650.0
G_ACC = 9.81


def acc_qp(v_f: float, D: float, gain: float, v_l: float = 10.0) -> QP:
    """The ACC PT-ZCBF QP, z = (u [N], delta1, delta2): badly scaled on purpose."""
    F_r = 0.1 + 5.0 * v_f + 0.25 * v_f**2
    u_max = 0.25 * M_ACC * G_ACC
    h_s = 1.82 * v_f - D
    e = v_f - 22.0
    H = np.diag([2.0 / M_ACC**2, 100.0, 400.0])
    A = np.array(
        [
            [1.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0],
            [2.0 * e / M_ACC, -1.0, 0.0],
            [1.82 / M_ACC, 0.0, h_s],
        ]
    )
    b = np.array(
        [
            u_max,
            u_max,
            -(2.0 * e * (-F_r / M_ACC)) - 1000.0 * e**2 * gain,
            -(1.82 * (-F_r / M_ACC) - (v_l - v_f)),
        ]
    )
    return QP(H, np.zeros(3), A, b, ["u", "delta1", "delta2"], ["input_upper", "input_lower", "stability", "safety"])


# (v_f, D, gain): far from the boundary, near it on either side (h_s ~ +-1e-3..0.5).
ACC_STATES = [
    (14.0, 150.0, 1.0),
    (22.5, 150.0, 100.0),
    (30.0, 150.0, 1e4),
    (18.0, 150.0, 1e3),
    (20.0, 1.82 * 20.0 + 0.5, 1e3),
    (25.0, 1.82 * 25.0 + 0.1, 1e4),
    (28.0, 1.82 * 28.0 + 1e-3, 10.0),
    (16.0, 1.82 * 16.0 - 0.05, 1e4),
]

WELL = {f"rand{s}_n{n}_m{m}": random_qp(s, n, m) for s, (n, m) in enumerate([(2, 3), (3, 4), (3, 6), (4, 7), (4, 5)])}
WELL.update(
    {
        f"inactive{s}_n{n}_m{m}": random_qp(100 + s, n, m, k)
        for s, (n, m, k) in enumerate([(2, 4, 1), (3, 5, 2), (4, 7, 3)])
    }
)
WELL["all_inactive"] = random_qp(200, 3, 3, 3)
BAD = {f"acc_vf{v:g}_D{D:.3f}_g{g:g}": acc_qp(v, D, g) for v, D, g in ACC_STATES}


def _infeasible_qps() -> dict[str, QP]:
    box = QP(
        np.eye(2),
        np.zeros(2),
        np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]]),
        np.array([-1.0, -1.0, np.inf]),
        ["x", "y"],
        ["a", "b", "c"],
    )
    # ACC exactly on the safety boundary (h_s = 0) at speed: the safety row needs
    # u <= -13,300 N, beyond the input bound -4,046.6 N.
    boundary = acc_qp(25.0, 1.82 * 25.0, 1.0)
    return {"box": box, "acc_boundary": boundary}


INFEASIBLE = _infeasible_qps()
REF = {k: reference_solve(qp) for k, qp in {**WELL, **BAD, **INFEASIBLE}.items()}


def close(z: np.ndarray, z_ref: np.ndarray, rtol: float) -> bool:
    return float(np.abs(z - z_ref).max()) <= rtol * (1.0 + float(np.abs(z_ref).max()))


def test_reference_itself() -> None:
    """The reference is right: feasible sets found, infeasible ones not, KKT holds."""
    for key in {**WELL, **BAD}:
        assert REF[key] is not None, key
    for key in INFEASIBLE:
        assert REF[key] is None, key
    ref = REF["rand0_n2_m3"]
    assert ref is not None
    z, y = ref
    qp = WELL["rand0_n2_m3"]
    assert np.allclose(qp.H @ z + qp.q + qp.A.T @ y, 0.0, atol=1e-9)
    # Cross-check one against an unconstrained solve when nothing binds.
    free = QP(np.diag([2.0, 4.0]), np.array([-2.0, -4.0]), np.array([[1.0, 1.0]]), np.array([10.0]), ["a", "b"], ["r"])
    ref_free = reference_solve(free)
    assert ref_free is not None and np.allclose(ref_free[0], [1.0, 1.0])


# ---------------------------------------------------------------------------------
# Accuracy
# ---------------------------------------------------------------------------------
@pytest.mark.parametrize("cls", EXACT, ids=_ids(EXACT))
@pytest.mark.parametrize("key", [*WELL, *BAD])
def test_exact_backends_match_reference(cls: type[SolverBackend], key: str) -> None:
    qp = {**WELL, **BAD}[key]
    ref = REF[key]
    assert ref is not None
    sol = make(cls).solve(qp)
    assert sol.status is Status.OPTIMAL, (sol.raw_status, sol.residuals)
    assert close(sol.z, ref[0], 1e-6), (sol.z, ref[0])
    assert sol.y is not None and np.all(sol.y[~qp.active] == 0.0)


@pytest.mark.parametrize("cls", BACKENDS, ids=_ids(BACKENDS))
@pytest.mark.parametrize("key", list(INFEASIBLE))
def test_infeasible(cls: type[SolverBackend], key: str) -> None:
    sol = make(cls, profile="matched").solve(INFEASIBLE[key])
    assert not sol.found
    if cls.exact:
        assert sol.status is Status.PRIMAL_INFEASIBLE, sol.raw_status


@pytest.mark.parametrize("cls", ITERATIVE, ids=_ids(ITERATIVE))
@pytest.mark.parametrize("key", list(WELL))
def test_iterative_backends_well_conditioned(cls: type[SolverBackend], key: str) -> None:
    qp = WELL[key]
    ref = REF[key]
    assert ref is not None
    sol = make(cls, profile="matched").solve(qp)
    assert sol.found, (sol.raw_status, sol.residuals)
    assert close(sol.z, ref[0], 1e-4), (sol.z, ref[0])


@pytest.mark.parametrize("cls", ITERATIVE, ids=_ids(ITERATIVE))
@pytest.mark.parametrize("profile", ["matched", "default"])
@pytest.mark.parametrize("key", list(BAD))
def test_badly_scaled_never_wrongly_found(cls: type[SolverBackend], profile: str, key: str) -> None:
    """Success is not required on the ACC QPs; a *claimed* success must be right."""
    qp = BAD[key]
    ref = REF[key]
    assert ref is not None
    sol = make(cls, profile=profile).solve(qp)
    if sol.found:
        assert close(sol.z, ref[0], 1e-4), (sol.z, ref[0], sol.residuals)
    else:
        assert sol.status is not Status.OPTIMAL


# ---------------------------------------------------------------------------------
# Persistent sessions
# ---------------------------------------------------------------------------------
def _sequence_well() -> list[QP]:
    """Same structure, changing data (H, q, A, b), rows switching on and off."""
    base = random_qp(7, 3, 5)
    rng = np.random.default_rng(8)
    out = []
    for k in range(6):
        M = rng.normal(size=(3, 3))
        H = base.H + 0.3 * (M @ M.T)
        A = base.A + 0.2 * rng.normal(size=base.A.shape)
        A[0, 1] = 0.0  # a value that becomes zero must still update
        b = base.b + 0.1 * k
        if k % 2:
            b[[1, 3]] = np.inf
        out.append(QP(H, base.q + 0.5 * rng.normal(size=3), A, b, base.var_names, base.row_names))
    return out


def _sequence_acc() -> list[QP]:
    return [acc_qp(v, 150.0, 10.0) for v in (30.0, 29.5, 29.0, 28.0, 26.0)]


@pytest.mark.parametrize("cls", BACKENDS, ids=_ids(BACKENDS))
@pytest.mark.parametrize("warm", [True, False])
def test_persistent_session_matches_fresh(cls: type[SolverBackend], warm: bool) -> None:
    seqs = [_sequence_well()] + ([_sequence_acc()] if cls.exact else [])
    rtol = 1e-7 if cls.exact else 1e-4
    for seq in seqs:
        session = make(cls, profile="matched", warm_start=warm)
        for qp in seq:
            sol = session.solve(qp)
            fresh = make(cls, profile="matched", warm_start=warm).solve(qp)
            ref = reference_solve(qp)
            assert ref is not None
            assert sol.found and fresh.found, (sol.raw_status, fresh.raw_status)
            assert close(sol.z, fresh.z, rtol) and close(sol.z, ref[0], max(rtol, 1e-6))
        assert session.n_setups == 1


def test_structure_change_sets_up_again() -> None:
    session = make(QuadprogBackend)
    session.solve(WELL["rand1_n3_m4"])
    session.solve(WELL["rand2_n3_m6"])  # same names for the first rows, but more rows
    assert session.n_setups == 2


def test_clarabel_updates_in_place_and_rebuilds_when_rows_switch() -> None:
    switching = make(ClarabelBackend, profile="matched")
    assert isinstance(switching, ClarabelBackend)
    for qp in _sequence_well():
        assert switching.solve(qp).found
    assert switching.n_setups == 1 and switching.n_rebuilds == 5
    steady = make(ClarabelBackend, profile="matched")
    assert isinstance(steady, ClarabelBackend)
    for qp in _sequence_well()[::2]:  # the same rows active throughout: data updates only
        sol = steady.solve(qp)
        ref = reference_solve(qp)
        assert ref is not None and sol.found and close(sol.z, ref[0], 1e-4)
    assert steady.n_setups == 1 and steady.n_rebuilds == 0


# ---------------------------------------------------------------------------------
# The check catches a lie
# ---------------------------------------------------------------------------------
def _liar(cls: type[SolverBackend]) -> type[SolverBackend]:
    def _solve(self: SolverBackend, qp: QP) -> RawResult:
        raw = cls._solve(self, qp)
        assert raw.z is not None
        z = raw.z + 1e-2 * (1.0 + np.abs(raw.z))
        return RawResult(z, raw.y, Status.OPTIMAL, "solved (perturbed by the test)", raw.iterations)

    return type(f"Lying{cls.__name__}", (cls,), {"_solve": _solve})


@pytest.mark.parametrize("cls", BACKENDS, ids=_ids(BACKENDS))
def test_wrong_answer_is_caught(cls: type[SolverBackend]) -> None:
    make(cls)  # skip if unavailable
    sol = _liar(cls)(profile="matched").solve(WELL["rand3_n4_m7"])
    assert sol.claimed is Status.OPTIMAL
    assert sol.status is Status.INACCURATE and not sol.found
    assert not sol.status_correct


# ---------------------------------------------------------------------------------
# Settings
# ---------------------------------------------------------------------------------
@pytest.mark.parametrize("cls", BACKENDS, ids=_ids(BACKENDS))
def test_unknown_setting_raises(cls: type[SolverBackend]) -> None:
    make(cls)
    with pytest.raises(InvalidArgument, match="no_such_setting"):
        cls({"no_such_setting": 1})


def test_gi_max_iter_validated() -> None:
    with pytest.raises(InvalidArgument, match="max_iter must be an integer >= 1"):
        GIBackend({"max_iter": 0})
    for bad in (2.5, True, "10"):  # the wrong type is refused by the base class's setting-type check
        with pytest.raises(InvalidArgument, match="setting 'max_iter' expects an integer"):
            GIBackend({"max_iter": bad})


def test_gi_warm_start_reuses_the_active_set() -> None:
    qp = WELL["rand3_n4_m7"]
    warm, cold = make(GIBackend), make(GIBackend, warm_start=False)
    first = warm.solve(qp)
    again = warm.solve(qp)
    assert first.found and again.found and first.iterations > 0
    assert again.iterations == 0  # the previous active set was accepted
    assert cold.solve(qp).iterations == cold.solve(qp).iterations == first.iterations
    np.testing.assert_allclose(again.z, first.z, rtol=1e-12, atol=1e-12)


def test_cvxpy_inner_validated() -> None:
    make(CvxpyBackend)
    with pytest.raises(InvalidArgument, match="installed"):
        CvxpyBackend({"inner": "NO_SUCH_SOLVER"})
    b = CvxpyBackend({"inner": "osqp"}, profile="matched")
    assert b.version.startswith(CvxpyBackend.availability().version) and "(OSQP" in b.version
    assert b.solve(WELL["rand1_n3_m4"]).found


@pytest.mark.parametrize(
    ("cls", "settings", "check"),
    [
        (OSQPBackend, {"max_iter": 1}, lambda s: s.status is Status.MAX_ITER),
        (ClarabelBackend, {"max_iter": 1}, lambda s: s.status is Status.MAX_ITER),
        (ProxsuiteBackend, {"max_iter": 1}, lambda s: s.status is Status.MAX_ITER),
        (DAQPBackend, {"iter_limit": 1}, lambda s: s.status is Status.MAX_ITER),
        (GIBackend, {"max_iter": 1}, lambda s: s.status is Status.MAX_ITER),
    ],
    ids=["osqp", "clarabel", "proxsuite", "daqp", "gi"],
)
def test_settings_reach_the_solver(
    cls: type[SolverBackend], settings: dict[str, Any], check: Callable[[Any], bool]
) -> None:
    sol = make(cls, settings=settings).solve(WELL["rand3_n4_m7"])
    assert check(sol), (sol.status, sol.raw_status)
    assert not sol.found


def test_proxsuite_enum_setting_by_name() -> None:
    b = make(ProxsuiteBackend, settings={"initial_guess": "NO_INITIAL_GUESS"}, warm_start=False)
    assert b.solve(WELL["rand1_n3_m4"]).found
    with pytest.raises(InvalidArgument, match="initial_guess"):
        ProxsuiteBackend({"initial_guess": "NOPE"})
