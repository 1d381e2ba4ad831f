"""Disturbances written as plain numpy functions ``d(t, x)`` get generated kernels (``engine/codegen_disturbance.py``).

- A numpy disturbance without a kernel of its own (``math.sin`` of the time too) runs compiled
  (the fast engine with gi and daqp, the compiled loop with gi) and the run equals the pure-Python
  generic engine bit for bit.
- One that branches on ``t`` keeps the Python plant and ``meta`` says why; so does one returning
  the wrong size, and one calling a function numpy computes otherwise than the C library
  (``tanh`` on x86-64).
- The generated function itself equals the disturbance at sampled ``(t, x)`` bit for bit.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_compiled import assert_same_run

from ptzcbf_bench import registry
from ptzcbf_bench.engine.codegen_disturbance import NAME, traced_disturbance
from ptzcbf_bench.engine.run import run_case
from ptzcbf_bench.model.kernels import disturbance_kernel


def gust(t, x):
    d = np.zeros(np.shape(x))
    d[..., 0] = 0.02 * np.abs(x[..., 0] - 24.0)
    d[..., 1] = 0.5 * np.sin(0.3 * t) + 0.1 * np.cos(t) / (1.0 + 0.05 * t)
    return d


def one_state_only(t, x):
    return np.array([0.01 * x[0] ** 2, np.sin(t - 3.0), np.where(t > 2.0, 0.1, -0.1)])


def with_tanh(t, x):
    return np.array([0.0, np.tanh(t - 3.0), 0.0])


def leader_profile(t, x):
    """The seed's style: math on the time, numpy on a batch of states."""
    d = np.zeros(np.shape(x))
    d[..., 0] = 0.01 * np.abs(x[..., 0] - 20.0)
    d[..., 1] = 0.4 * math.sin(0.25 * t) + 0.05 * math.cos(2.0 * t)
    return d


def branchy(t, x):
    return np.array([0.0, 0.3 if t < 5 else -0.3, 0.0])


def too_short(t, x):
    return np.array([0.0 * t, 0.0])


def seed_with(disturbance, horizon=6.0):
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0, "horizon": horizon})[0]
    return type(case)(**{**case.__dict__, "disturbance": disturbance})


@pytest.mark.parametrize("disturbance", [gust, one_state_only, leader_profile])
def test_the_generated_kernel_equals_the_disturbance(disturbance):
    dk = traced_disturbance(disturbance, 3)
    assert not isinstance(dk, str) and dk.name == NAME
    rng = np.random.default_rng(3)
    out = np.zeros(3)
    for _ in range(50):
        t, x = float(rng.uniform(0, 30)), rng.uniform(-40, 40, 3)
        dk.d(t, x, dk.dp, out)
        assert out.tobytes() == np.asarray(disturbance(t, x), dtype=np.float64).tobytes()


@pytest.mark.parametrize(("solver", "disturbance"), [("gi", gust), ("daqp", gust), ("gi", leader_profile)])
def test_a_numpy_disturbance_runs_compiled_and_equals_the_python_engine(solver, disturbance):
    case = seed_with(disturbance)
    generic = run_case(case, "pt_zcbf", solver, engine="generic")
    loop = run_case(case, "pt_zcbf", solver)
    if solver == "gi":  # the compiled loop runs gi only
        assert loop.meta["engine"].startswith("compiled (") and f"{NAME} kernel" in loop.meta["engine"]
    else:
        assert loop.meta["engine"].startswith("generic (")
    assert_same_run(generic, loop)


def test_a_branching_disturbance_keeps_the_python_plant_and_says_why():
    why = disturbance_kernel(branchy, 3)
    assert isinstance(why, str) and "cannot be traced (the code branches on t or x" in why
    tr = run_case(seed_with(branchy, 2.0), "pt_zcbf", "gi")
    assert tr.meta["engine"].startswith("generic (") and "cannot be traced" in tr.meta["compiled_loop"]
    assert_same_run(run_case(seed_with(branchy, 2.0), "pt_zcbf", "gi", engine="generic"), tr)


def test_a_function_numpy_computes_otherwise_than_libm_is_not_compiled():
    from ptzcbf_bench.engine.codegen import Graph, libm_disagreement

    G = Graph()
    G.node("tanh", G.state(1)[0].idx)
    libm = libm_disagreement(G)
    why = traced_disturbance(with_tanh, 3)
    if libm:  # numpy's own tanh (x86-64 SIMD): a sampled kernel check would miss most of it
        assert isinstance(why, str) and "would not be bit for bit (numpy's tanh differs" in why
        tr = run_case(seed_with(with_tanh, 2.0), "pt_zcbf", "gi")
        assert tr.meta["engine"].startswith("generic (") and "numpy's tanh differs" in tr.meta["compiled_loop"]
    else:
        assert not isinstance(why, str)


def test_a_disturbance_of_the_wrong_size_is_not_compiled():
    why = traced_disturbance(too_short, 3)
    assert isinstance(why, str) and "d(t, x) has 2 entries, not n = 3" in why


def test_numba_calls_the_c_library_the_audit_compares_with():
    """The audit's premise: numba's ``math.*`` equal Python's (both the C library's) bit for bit."""
    import math

    from numba import njit

    from ptzcbf_bench.engine.codegen import _LIBM, _audit_sample

    s = _audit_sample()
    for name, (fn, domain) in _LIBM.items():
        compiled = njit(lambda v, fn=fn: fn(v))
        v = domain(s)
        got = np.array([compiled(float(a)) for a in v[::8]])
        want = np.array([fn(float(a)) for a in v[::8]])
        assert got.tobytes() == want.tobytes(), name
    atan2 = njit(lambda a, b: math.atan2(a, b))
    assert atan2(-0.0, -1.0) == math.atan2(-0.0, -1.0) and atan2(1.5, -2.5) == math.atan2(1.5, -2.5)
