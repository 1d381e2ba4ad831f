"""The viability ground truth (issue 29): the grid kernel against closed forms and an independent braking run.

The default tier computes coarse grids (a few seconds each); the default-grid ACC target (>= 99.5 %
agreement with the full-braking envelope on 10,000 uniform points of S_s) is ``slow``.
"""

from __future__ import annotations

import subprocess
import sys
import time
from typing import ClassVar

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.model.scenario import Case
from ptzcbf_bench.model.spec import InputSet, SetFunction, Spec
from ptzcbf_bench.model.system import ControlAffineSystem
from ptzcbf_bench.viability import (
    AVOIDABLE,
    MAX_STATES,
    UNAVOIDABLE,
    UNDECIDED,
    ViabilitySettings,
    kernel_for_case,
    spec_envelope,
)

COARSE = ViabilitySettings(grid=(21, 6, 41))


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("viability_cache")


@pytest.fixture
def use_cache(cache, monkeypatch):
    monkeypatch.setenv("PTZCBF_BENCH_VIABILITY_DIR", str(cache))
    return cache


def _acc_case() -> Case:
    return registry().scenario("acc_seed_4_2").cases()[0]


def _safe_uniform(count: int, seed: int = 0) -> np.ndarray:
    """``count`` uniform points of S_s = {1.82 v_f - D <= 0} in v_f in [0, 40], v_l in [0, 30], D in [0, 200]."""
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    while sum(len(p) for p in out) < count:
        X = rng.uniform([0.0, 0.0, 0.0], [40.0, 30.0, 200.0], size=(2 * count, 3))
        out.append(X[1.82 * X[:, 0] - X[:, 2] <= 0.0])
    return np.concatenate(out)[:count]


def braking_max_h(case: Case, x0: np.ndarray) -> float:
    """Independent of the grid and of ``ACC.viability_envelope``: scipy's adaptive solver, full braking until
    ``v_f <= v_l``, the largest ``h_s`` on the dense output (m)."""
    p, ex = case.system.params, case.spec.extras
    M, u_max, tau = p["M"], ex["u_max"], ex["tau_d"]
    vl = float(x0[1])

    def rhs(_t, y):
        v = y[0]
        return [(-(p["f0"] + p["f1"] * v + p["f2"] * v * v) - u_max) / M, vl - v]

    def caught_up(_t, y):
        return y[0] - vl

    caught_up.terminal = True
    caught_up.direction = -1
    h0 = tau * x0[0] - x0[2]
    if x0[0] <= vl:
        return float(h0)
    sol = solve_ivp(rhs, (0.0, 60.0), [x0[0], x0[2]], events=caught_up, dense_output=True, rtol=1e-10, atol=1e-10)
    ts = np.linspace(0.0, sol.t[-1], 2001)
    y = sol.sol(ts)
    return float(max(h0, np.max(tau * y[0] - y[1])))


@pytest.fixture(scope="module")
def coarse_kernel(cache):
    import os

    old = os.environ.get("PTZCBF_BENCH_VIABILITY_DIR")
    os.environ["PTZCBF_BENCH_VIABILITY_DIR"] = str(cache)
    try:
        return kernel_for_case(_acc_case(), COARSE)
    finally:
        if old is None:
            del os.environ["PTZCBF_BENCH_VIABILITY_DIR"]
        else:
            os.environ["PTZCBF_BENCH_VIABILITY_DIR"] = old


def test_coarse_acc_kernel_agrees_with_full_braking(coarse_kernel):
    """Even a coarse grid agrees with the envelope on 99 % of S_s; every disagreement is undecided."""
    case = _acc_case()
    X = _safe_uniform(2000, seed=1)
    V, bound, inside = coarse_kernel.evaluate(X)
    env = spec_envelope(case, X)
    assert env is not None and inside.all()
    agree = (V >= 0) == (env >= 0)
    assert agree.mean() >= 0.99, agree.mean()
    assert np.all(np.abs(V[~agree]) <= bound[~agree])
    labels = coarse_kernel.labels(X)
    assert not np.any((labels == AVOIDABLE) & (env < 0))
    assert not np.any((labels == UNAVOIDABLE) & (env >= 0))
    share = coarse_kernel.viable_share()
    # the issue's measurement: about 12 % of S_s in this box is not viable (constant leader speed)
    assert 0.80 <= share["viable"] <= 0.92, share


def test_labels_reproduced_by_an_independent_braking_run(coarse_kernel):
    case = _acc_case()
    X = _safe_uniform(150, seed=2)
    labels = coarse_kernel.labels(X)
    decided = [i for i, lab in enumerate(labels) if lab != UNDECIDED]
    assert len(decided) >= 100
    for i in decided:
        h = braking_max_h(case, X[i])
        assert (h <= 0.0) == (labels[i] == AVOIDABLE), (X[i], labels[i], h)


def test_assumption_2_failures_at_a_stopped_leader_are_unavoidable(coarse_kernel):
    """On h_s = 0 with v_l = 0 and v_f of 15..35 m/s, no braking can keep h_s <= 0 (Assumption 2 fails there)."""
    vf = np.linspace(15.0, 35.0, 5)
    X = np.stack([vf, np.zeros_like(vf), 1.82 * vf], axis=1)
    assert list(coarse_kernel.labels(X)) == [UNAVOIDABLE] * len(vf)
    for x in X:
        assert braking_max_h(_acc_case(), x) > 0.0
    # and the seed's start (30, 10, 150) is avoidable with a margin of metres
    gt = coarse_kernel.query(np.array([30.0, 10.0, 150.0]))
    assert gt.label == AVOIDABLE and gt.margin > 1.0 and gt.value > gt.bound


def test_queries_outside_the_box_are_undecided(coarse_kernel):
    gt = coarse_kernel.query(np.array([45.0, 10.0, 150.0]))
    assert gt.label == UNDECIDED and "box" in gt.reason
    assert gt.to_dict()["value"] is None


def test_warm_cache_is_fast_and_imports_no_jax(coarse_kernel, cache):
    """The same content gives the same key; a second process loads it in well under a second, without jax."""
    code = (
        "import sys, time; t = time.perf_counter()\n"
        "from ptzcbf_bench.model.registry import registry\n"
        "from ptzcbf_bench.viability import ViabilitySettings, kernel_for_case\n"
        "case = registry().scenario('acc_seed_4_2').cases()[0]\n"
        "t = time.perf_counter()\n"
        "k = kernel_for_case(case, ViabilitySettings(grid=(21, 6, 41)), compute=False)\n"
        "print(k.key, k.meta['from_cache'], 'jax' in sys.modules, time.perf_counter() - t)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={**__import__("os").environ, "PTZCBF_BENCH_VIABILITY_DIR": str(cache)},
    ).stdout.split()
    assert out[0] == coarse_kernel.key
    assert out[1] == "True" and out[2] == "False"
    assert float(out[3]) < 1.0


def test_the_key_follows_the_content(coarse_kernel, use_cache):
    """Another input bound, horizon or grid is another key; nothing is computed with compute=False."""
    sc = registry().scenario("acc_seed_4_2")
    other = sc.cases({"u_max_g": 0.3})[0]
    assert kernel_for_case(other, COARSE, compute=False) is None
    assert kernel_for_case(_acc_case(), ViabilitySettings(grid=(21, 6, 41), horizon=5.0), compute=False) is None
    assert kernel_for_case(_acc_case(), ViabilitySettings(grid=(21, 6, 43)), compute=False) is None
    same = kernel_for_case(sc.cases({"v_f0": 20.0})[0], COARSE, compute=False)  # x0 is not part of the content
    assert same is not None and same.key == coarse_kernel.key


def test_importing_the_package_imports_no_jax():
    code = "import sys, ptzcbf_bench, ptzcbf_bench.viability, ptzcbf_bench.cli; print('jax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


# -- a user's system: nothing but f, g, an input box and h_s ------------------------------------
class Cart(ControlAffineSystem):
    """``x = (p, v)``, ``pddot = u``: the double integrator on a line (a user's system, no hooks)."""

    name: ClassVar[str] = "cart"
    state_names: ClassVar[tuple[str, ...]] = ("p", "v")
    input_names: ClassVar[tuple[str, ...]] = ("a",)

    def f(self, x):
        x = np.asarray(x)
        out = np.zeros(x.shape)
        out[..., 0] = x[..., 1]
        return out

    def g(self, x):
        out = np.zeros((*np.shape(x), 1))
        out[..., 1, 0] = 1.0
        return out


def _wall_case(a_max: float = 2.0, p_max: float = 4.0) -> Case:
    spec = Spec(
        goal=SetFunction("h_g", lambda x: x[..., 0] * 0.0, lambda x: np.zeros(np.shape(x))),
        safe=SetFunction("h_s", lambda x: x[..., 0] - p_max, lambda x: np.broadcast_to([1.0, 0.0], np.shape(x))),
        inputs=InputSet.box([-a_max], [a_max]),
        T=1.0,
    )
    return Case("wall", "wall", {}, Cart(), spec, np.array([0.0, 1.0]), 0.01, 6.0)


def test_a_users_system_gets_the_braking_distance(use_cache):
    """A wall at p_max: viable iff v^2 / (2 a_max) <= p_max - p (v > 0), the double integrator's closed form.

    The box reaches past the wall: values are propagated from the unsafe side (a box whose edge is
    {h_s = 0} would see no state outside S_s).
    """
    case = _wall_case()
    kernel = kernel_for_case(case, ViabilitySettings(grid=(101, 81)), box={"p": (-4.0, 6.0), "v": (-4.0, 4.0)})
    rng = np.random.default_rng(3)
    X = rng.uniform([-4.0, -4.0], [4.0, 4.0], size=(3000, 2))
    X = X[X[:, 0] <= 4.0]
    truth = np.where(X[:, 1] > 0, X[:, 1] ** 2 / 4.0 <= 4.0 - X[:, 0], True)
    labels = kernel.labels(X)
    assert not np.any((labels == AVOIDABLE) & ~truth)
    assert not np.any((labels == UNAVOIDABLE) & truth)
    V, _, _ = kernel.evaluate(X)
    assert ((V >= 0) == truth).mean() >= 0.98


class Big(ControlAffineSystem):
    name: ClassVar[str] = "big"
    state_names: ClassVar[tuple[str, ...]] = ("a", "b", "c", "d", "e")
    input_names: ClassVar[tuple[str, ...]] = ("u",)

    def f(self, x):
        return np.zeros(np.shape(x))

    def g(self, x):
        return np.ones((*np.shape(x), 1))


def test_more_than_four_states_are_refused_naming_the_limit():
    spec = Spec(
        goal=SetFunction("h_g", lambda x: x[..., 0], lambda x: np.ones(np.shape(x))),
        safe=SetFunction("h_s", lambda x: x[..., 0], lambda x: np.ones(np.shape(x))),
        inputs=InputSet.box([-1.0], [1.0]),
        T=1.0,
    )
    case = Case("big", "big", {}, Big(), spec, np.ones(5), 0.01, 1.0)
    with pytest.raises(InvalidArgument, match=f"limited to {MAX_STATES} states"):
        kernel_for_case(case, compute=False)


def test_a_polytope_input_set_is_refused():
    case = _wall_case()
    poly = Spec(case.spec.goal, case.spec.safe, InputSet.polytope([[1.0], [-1.0]], [1.0, 1.0]), 1.0)
    bad = Case("wall", "wall", {}, Cart(), poly, np.zeros(2), 0.01, 1.0)
    with pytest.raises(InvalidArgument, match="box input set"):
        kernel_for_case(bad, compute=False)


def test_robust_needs_a_declared_disturbance_and_shrinks_the_kernel(coarse_kernel, use_cache):
    with pytest.raises(InvalidArgument, match="declares no bounded disturbance"):
        kernel_for_case(_wall_case(), ViabilitySettings(robust=True), compute=False)
    robust = kernel_for_case(_acc_case(), ViabilitySettings(grid=(21, 6, 41), robust=True, horizon=10.0))
    assert robust.key != coarse_kernel.key
    assert robust.viable_share()["viable"] < coarse_kernel.viable_share()["viable"]


# -- the targets ------------------------------------------------------------------------------
@pytest.mark.slow
def test_default_grid_acc_kernel_meets_the_issue_target(use_cache):
    """Issue 29: >= 99.5 % of 10,000 uniform points of S_s agree with full braking; every disagreement in the band."""
    case = _acc_case()
    start = time.perf_counter()
    kernel = kernel_for_case(case, ViabilitySettings(), cache=False)
    assert time.perf_counter() - start < 120.0  # the 60 s target is measured by benchmarks/viability_acc.py
    X = _safe_uniform(10_000, seed=0)
    V, bound, inside = kernel.evaluate(X)
    env = spec_envelope(case, X)
    assert inside.all()
    agree = (V >= 0) == (env >= 0)
    assert agree.mean() >= 0.995, agree.mean()
    assert np.all(np.abs(V[~agree]) <= bound[~agree]), np.abs(V[~agree]) - bound[~agree]
