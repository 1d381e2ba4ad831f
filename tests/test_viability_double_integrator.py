"""The double integrator's viability envelope (issue 29): exact for a wall, a bracket around a disc obstacle.

The envelope is checked here against simulations independent of it (a fine-step braking run; random input
signals), and against the grid (slow: the obstacle scenario's 21^4 kernel, about 30 s cold).
"""

from __future__ import annotations

import numpy as np
import pytest

from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.model.scenario import Case
from ptzcbf_bench.model.spec import InputSet, SetFunction, Spec
from ptzcbf_bench.systems.double_integrator import DoubleIntegrator
from ptzcbf_bench.viability import ViabilitySettings, envelope_agreement, kernel_for_case, spec_envelope

A_MAX = 2.0


def _wall_spec(n: np.ndarray, c: float, lo=(-A_MAX, -A_MAX), hi=(A_MAX, A_MAX)) -> Spec:
    def hs(x):
        return x[..., 0:2] @ n - c

    def grad(x):
        out = np.zeros(np.shape(x))
        out[..., 0:2] = n
        return out

    zero = SetFunction("h_g", lambda x: x[..., 0] * 0.0, lambda x: np.zeros(np.shape(x)))
    return Spec(zero, SetFunction("h_s", hs, grad), InputSet.box(list(lo), list(hi)), T=1.0)


def _rollout(x0: np.ndarray, u_of_t, t_end: float, dt: float = 1e-3, copies: int = 1) -> np.ndarray:
    """Positions (K, copies, 2) of ``pddot = u(t, p, v)`` (inputs (copies, 2)), exact for an input held over ``dt``."""
    p = np.tile(np.asarray(x0[:2], dtype=float), (copies, 1))
    v = np.tile(np.asarray(x0[2:], dtype=float), (copies, 1))
    out = [p.copy()]
    for k in range(round(t_end / dt)):
        u = np.broadcast_to(u_of_t(k * dt, p, v), p.shape)
        p = p + v * dt + 0.5 * u * dt * dt
        v = v + u * dt
        out.append(p.copy())
    return np.array(out)


def test_the_wall_envelope_is_full_braking_along_the_normal():
    """A diagonal wall with an asymmetric input box: the value is -max_t h_s along full braking, simulated here."""
    n = np.array([0.6, 0.8])
    spec = _wall_spec(n, 2.0, lo=(-1.0, -3.0), hi=(2.0, 1.5))
    rng = np.random.default_rng(4)
    X = rng.uniform([-5, -5, -2, -2], [5, 5, 2, 2], size=(40, 4))
    env = DoubleIntegrator().viability_envelope(X, spec)
    assert env is not None and env.shape == (40,)
    brake = np.array([-1.0, -3.0])  # the input minimising n . u: both components at their lower bound
    for x, e in zip(X, env):
        P = _rollout(x, lambda t, p, v: np.where((v @ n > 0)[:, None], brake, 0.0), 4.0)
        assert -np.max(P @ n - 2.0) == pytest.approx(e, abs=2e-3)
    # the SPEC's braking distance for a wall at p_max along x: v^2 / (2 a_max) <= p_max - p
    wall_x = _wall_spec(np.array([1.0, 0.0]), 3.0)
    x = np.array([[1.0, 0.0, 1.8, -0.4], [2.5, 4.0, 1.5, 0.0], [0.0, 0.0, -2.0, 1.0]])
    assert np.allclose(DoubleIntegrator().viability_envelope(x, wall_x), [2.0 - 0.81, 0.5 - 0.5625, 3.0])


def test_other_safe_sets_get_no_envelope():
    ring = _wall_spec(np.array([1.0, 0.0]), 0.0)
    speed = Spec(
        ring.goal, SetFunction("h_s", lambda x: x[..., 2] - 1.0, lambda x: np.zeros(np.shape(x))), ring.inputs, 1.0
    )
    assert DoubleIntegrator().viability_envelope(np.zeros((2, 4)), speed) is None


def test_the_disc_bracket_is_sound_by_simulation():
    """Where the bracket says viable, one of its constant inputs keeps the state out of the disc (simulated); where
    it says not viable, none of 300 random bang-bang input signals does; between, it says NaN."""
    case = registry().scenario("double_integrator_obstacle").cases()[0]
    system, spec = case.system, case.spec
    rng = np.random.default_rng(7)
    X = rng.uniform([-2.5, -2.5, -2, -2], [2.5, 2.5, 2, 2], size=(4000, 4))
    X = X[np.asarray(spec.safe.value(X)) <= 0]
    env = system.viability_envelope(X, spec)
    viable, doomed = X[env >= 0][:12], X[env < 0][:12]
    assert len(viable) == 12 and len(doomed) == 12
    assert np.isnan(env).mean() < 0.02  # the bracket leaves few states open

    def inside(P):  # (K, S, 2) -> (S,): each copy's path enters the open disc
        return np.any(np.linalg.norm(P, axis=-1) < 1.0 - 1e-6, axis=0)

    corners = np.array([(1, 1), (1, -1), (-1, 1), (-1, -1), (1, 0), (-1, 0), (0, 1), (0, -1)], dtype=float) * A_MAX
    # a constant input from the box's boundary (corners and edge midpoints; the bracket uses 17 such inputs)
    escaped = [not inside(_rollout(x, lambda t, p, v: corners, 6.0, 2e-3, copies=8)).all() for x in viable]
    assert np.mean(escaped) >= 0.75
    S = 300
    for x in doomed:  # one switch at a random time between two random corners of the box, 300 signals at once
        switch = rng.uniform(0.0, 2.0, S)[:, None]
        first, second = rng.choice([-A_MAX, A_MAX], (S, 2)), rng.choice([-A_MAX, A_MAX], (S, 2))
        P = _rollout(x, lambda t, p, v, s=switch, a=first, b=second: np.where(t < s, a, b), 2.5, 5e-3, copies=S)
        assert inside(P).all(), x


def test_agreement_skips_the_points_a_bracket_leaves_open(tmp_path, monkeypatch):
    """envelope_agreement compares only where the envelope gives a number, and says how many that was."""
    monkeypatch.setenv("PTZCBF_BENCH_VIABILITY_DIR", str(tmp_path))
    case = Case("wall", "wall", {}, DoubleIntegrator(), _wall_spec(np.array([1.0, 0.0]), 3.0), np.zeros(4), 0.01, 3.0)
    kernel = kernel_for_case(case, ViabilitySettings(grid=(21, 5, 21, 5), horizon=3.0))
    full = envelope_agreement(case, kernel, count=2000, cache=False)
    assert full is not None and full["envelope_decided"] == full["points"] == 2000
    assert full["agree"] >= 0.97 and full["disagree_outside_band"] == 0
    half = DoubleIntegrator.viability_envelope

    def open_half(self, x, spec):
        e = half(self, x, spec)
        return np.where(np.asarray(x)[:, 1] > 0, np.nan, e)

    monkeypatch.setattr(DoubleIntegrator, "viability_envelope", open_half)
    got = envelope_agreement(case, kernel, count=2000, cache=False)
    assert 800 < got["envelope_decided"] < 1200 and got["points"] == 2000
    assert got["disagree"] <= full["disagree"] and np.isfinite(got["max_abs_error"])


@pytest.mark.slow
def test_grid_and_disc_bracket_agree_on_the_obstacle_scenario(tmp_path, monkeypatch):
    """Issue 29's target for the double integrator: >= 99.5 % of 10,000 uniform points of S_s in the box agree
    with the envelope where it decides, every disagreement within the grid's declared error band."""
    monkeypatch.setenv("PTZCBF_BENCH_VIABILITY_DIR", str(tmp_path))
    case = registry().scenario("double_integrator_obstacle").cases()[0]
    kernel = kernel_for_case(case)
    assert kernel.shape == (21, 21, 21, 21)
    got = envelope_agreement(case, kernel, count=10_000)
    assert got["points"] == 10_000 and got["envelope_decided"] >= 9_900
    assert got["agree"] >= 0.995, got
    assert got["disagree_outside_band"] == 0, got
    X = np.random.default_rng(11).uniform(kernel.lower, kernel.upper, size=(3000, 4))
    X = X[np.asarray(case.spec.safe.value(X)) <= 0]
    env, labels = spec_envelope(case, X), kernel.labels(X)
    assert not np.any((labels == "avoidable") & (env < 0)) and not np.any((labels == "unavoidable") & (env >= 0))
