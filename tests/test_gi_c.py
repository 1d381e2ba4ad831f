"""The C build of the gi kernel (issue 14's cold start): the numba kernel's bits, or the numba kernel.

The C kernel must give every output of :func:`~ptzcbf_bench.solvers._gi_kernel.gi_range` bit for
bit (z, y, status, iterations, the active set), on QPs hypothesis draws, cold and warm, and in
whole closed-loop runs; when it cannot be built, or is refused, everything runs on the numba
kernel and says why.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import sys
from operator import itemgetter
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_compiled import assert_same_run

from ptzcbf_bench.engine import loop_source as ls
from ptzcbf_bench.engine.run import run_case
from ptzcbf_bench.solvers import _gi_c as gc
from ptzcbf_bench.solvers import _gi_kernel as gk
from ptzcbf_bench.solvers._gi_c_source import SOURCE

ON = not gc.REASON
needs_c = pytest.mark.skipif(not ON, reason=f"the C build is off here: {gc.REASON}")
needs_cc = pytest.mark.skipif(gc._compiler() is None, reason="no C compiler")


def _batch(seed: int, nz: int, nc: int, B: int, diag: bool, shared: bool, inactive: float) -> tuple[Any, ...]:
    rng = np.random.default_rng(seed)
    qp = gc._qp(rng, nz, nc, B, diag, shared)
    Lt, H, q, A, b = qp
    b[rng.random(b.shape) < inactive] = np.inf
    return Lt, H, q, A, b


@needs_c
@given(
    seed=st.integers(0, 2**32 - 1),
    nz=st.integers(1, 6),
    nc=st.integers(0, 14),
    diag=st.booleans(),
    shared=st.booleans(),
    inactive=st.sampled_from([0.0, 0.2]),
    max_iter=st.sampled_from([1, 3, 200]),
)
def test_the_c_kernel_equals_the_numba_kernel_bit_for_bit(
    seed: int, nz: int, nc: int, diag: bool, shared: bool, inactive: float, max_iter: int
) -> None:
    qp = _batch(seed, nz, nc, 4, diag, shared, inactive)
    with np.errstate(all="ignore"):
        want = gc.cold_then_warm(gk.gi_range, qp, max_iter, diag)
        for fn in (gc._entry, gc._call_c(gc._LIB)):  # through numba (the loops' call) and ctypes
            assert gc.same_bits(gc.cold_then_warm(fn, qp, max_iter, diag), want)


@needs_c
def test_whole_batches_in_one_call_equal_the_numba_kernel() -> None:
    """Members ``lo..hi-1`` in one call, per-member ``H``: as the threaded batch solver calls it."""
    qp = _batch(7, 4, 10, 64, False, False, 0.1)
    B, nz, nc = 64, 4, 10
    got = []
    for fn in (gk.gi_range, gc._entry):
        out = (np.empty((B, nz)), np.empty((B, nc)), np.empty(B, np.int8), np.empty(B, np.int32))
        ws = np.zeros((B, nc), np.int8)
        fn(0, B, qp, out, ws, gk.workspace(nz, nc), (gk.FEAS_TOL, gk.EPS_DEP, 200, gk.REFINE, False, False))
        got.append([*out, ws])
    assert gc.same_bits(got[0], got[1])
    assert int((got[1][2] == 0).sum()) > 10  # the draw solves many members (the comparison is not vacuous)


def test_the_oracle_is_the_numba_kernel_run_as_python() -> None:
    """The self-test's reference: plain Python, no dispatcher, and the compiled kernel's bits."""
    fn = gc.oracle()
    assert not hasattr(fn, "py_func") and fn.__globals__["_cold_start"].__code__ is gk._cold_start.py_func.__code__
    with np.errstate(all="ignore"):
        for qp, max_iter, diag in gc.self_test_cases():
            want = gc.cold_then_warm(gk.gi_range, qp, max_iter, diag)
            assert gc.same_bits(gc.cold_then_warm(fn, qp, max_iter, diag), want)


def test_the_self_test_cases_reach_every_outcome() -> None:
    """Optimal, infeasible, iteration limit and bad data, cold and accepted warm starts."""
    seen: set[int] = set()
    warm_accepted = False
    with np.errstate(all="ignore"):
        for qp, max_iter, diag in gc.self_test_cases():
            s0, s1, i1, ws1 = itemgetter(2, 7, 8, 9)(gc.cold_then_warm(gk.gi_range, qp, max_iter, diag))
            seen |= set(s0.tolist())
            warm_accepted |= bool(((s1 == 0) & (i1 == 0) & (ws1.sum(1) > 0)).any())
    assert seen == {0, 1, 2, 3} and warm_accepted


@needs_cc
@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("W->v[jj] = acc - W->s[jj];", "W->v[jj] = acc + W->s[jj];"),  # the refinement's sign
        ("for (int _q = 0; _q < 2; _q++)", "for (int _q = 0; _q < 1; _q++)"),  # one Gram-Schmidt pass
        ("isnan(b[j]) || b[j] == -INFINITY", "isnan(b[j])"),  # b = -inf taken as data
        ("a_ += fabs(t_);", "a_ += t_;"),  # the violation's scale without |.|
    ],
)
def test_the_self_test_refuses_a_build_that_differs(tmp_path: Any, old: str, new: str) -> None:
    assert old in SOURCE
    src = tmp_path / "k.c"
    src.write_text(SOURCE.replace(old, new))
    lib = tmp_path / "k.so"
    cc = gc._compiler()
    assert cc is not None
    subprocess.run([*cc, *gc.FLAGS, "-o", str(lib), str(src)], check=True, capture_output=True)
    assert "self-test differs" in gc._self_test(ctypes.CDLL(str(lib)))


@needs_c
def test_a_strided_array_takes_the_numba_kernel_with_the_same_bits() -> None:
    """``gi_range_c`` calls C only for C-contiguous arrays (chosen when the caller compiles)."""
    Lt, H, q, A, b = _batch(3, 3, 5, 2, False, True, 0.0)
    wide = np.zeros((2, 6))
    wide[:, ::2] = q
    got = []
    for qq in (q, wide[:, ::2]):
        out = (np.empty((2, 3)), np.empty((2, 5)), np.empty(2, np.int8), np.empty(2, np.int32))
        ws = np.zeros((2, 5), np.int8)
        gc._entry(0, 2, (Lt, H, qq, A, b), out, ws, gk.workspace(3, 5), (gk.FEAS_TOL, gk.EPS_DEP, 50, 1, False, False))
        got.append([*out, ws])
    assert gc.same_bits(got[0], got[1])
    assert len(gc._entry.signatures) >= 2  # a second specialisation: the strided layout


def _fresh(env: dict[str, str], code: str) -> str:
    full = dict(os.environ, **env)
    proc = subprocess.run([sys.executable, "-c", code], env=full, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout


PROBE = (
    "from ptzcbf_bench.solvers import _gi_c as g; from ptzcbf_bench.engine import loop_source as ls; "
    "print(repr(g.REASON)); print(g.entry().__module__); print(ls.gi_prelude()[1])"
)


OFF = [
    ({"PTZCBF_BENCH_GI_KERNEL": "numba"}, "PTZCBF_BENCH_GI_KERNEL=numba"),
    ({"CC": "/nonexistent/cc"}, "no C compiler"),
    ({"CC": "cc --no-such-option-ptzcbf"}, "failed"),  # a compiler command that fails (its stderr quoted)
]


@pytest.mark.parametrize(("env", "why"), OFF)
def test_without_the_c_build_everything_runs_on_numba_and_says_why(tmp_path: Any, env: Any, why: str) -> None:
    if why == "failed" and shutil.which("cc") is None:
        pytest.skip("no cc")
    out = _fresh({**env, "PTZCBF_BENCH_KERNEL_DIR": str(tmp_path)}, PROBE).splitlines()
    assert why in out[0]
    assert out[1] == "ptzcbf_bench.solvers._gi_kernel"  # entry(): the numba kernel
    assert out[2] == "gi kernel (numba)"
    assert not list(tmp_path.glob("*.so"))


@needs_cc
def test_the_library_is_built_once_and_reused(tmp_path: Any) -> None:
    env = {"PTZCBF_BENCH_KERNEL_DIR": str(tmp_path)}
    first = _fresh(env, PROBE).splitlines()
    libs = list(tmp_path.glob("ptzcbf_gi_c_*.so"))
    assert first[0] == "''" and first[2] == "gi kernel (C build)" and len(libs) == 1
    stamp = libs[0].stat().st_mtime_ns
    assert _fresh(env, PROBE).splitlines() == first
    assert libs[0].stat().st_mtime_ns == stamp
    assert sorted(p.suffix for p in tmp_path.iterdir()) == [".sha256", ".so"]  # no source or temporary left


@needs_c
@pytest.mark.parametrize(("scenario", "method"), [("acc_seed_4_2", "pt_zcbf"), ("fig1_unicycle", "segmented")])
def test_a_compiled_run_on_the_c_kernel_equals_the_numba_kernels_run(monkeypatch: Any, scenario: str, method: str):
    """Whole runs of the compiled loop: the loop module over the C kernel and over numba's."""
    from ptzcbf_bench import registry

    case = registry().scenario(scenario).cases({"horizon": 3.0})[0]
    c = run_case(case, method, "gi", engine="compiled")
    assert "gi kernel (C build)" in c.meta["engine"]
    monkeypatch.setattr(ls, "gi_prelude", lambda: (ls.PRELUDE, "gi kernel (numba)"))
    n = run_case(case, method, "gi", engine="compiled")
    assert "gi kernel (numba)" in n.meta["engine"]
    assert len(c.t) > 100
    assert_same_run(c, n)


def test_the_c_text_is_the_numba_kernels_pieces() -> None:
    """Every numba piece has its C function (a piece added to one kernel and not the other fails)."""
    pieces = {n.lstrip("_") for n, o in vars(gk).items() if getattr(o, "py_func", None) is not None}
    pieces.discard("gi_range")
    names = {"refine": "refine_step"}
    for p in pieces:
        assert f" {names.get(p, p)}(" in SOURCE, p


@pytest.mark.skipif(os.environ.get("PTZCBF_BENCH_GI_KERNEL", "") == "numba", reason="opted out")
def test_with_a_c_compiler_the_c_build_is_on() -> None:
    """On a machine with a C compiler (CI's has gcc) a build that fails or is refused is a failure
    here, not a silent fall back to the slower cold start."""
    if gc._compiler() is None or shutil.which("cc") is None:
        pytest.skip("no C compiler")
    assert gc.REASON == ""


@needs_cc
@pytest.mark.parametrize("damage", ["truncated", "another kernel"])
def test_a_damaged_or_foreign_library_is_built_again(tmp_path: Any, damage: str) -> None:
    """The cached library is self-tested at every load: a file that fails is replaced, not used."""
    env = {"PTZCBF_BENCH_KERNEL_DIR": str(tmp_path)}
    _fresh(env, PROBE)
    (lib,) = tmp_path.glob("ptzcbf_gi_c_*.so")
    good = lib.read_bytes()
    if damage == "truncated":
        lib.write_bytes(good[: len(good) // 3])
    else:  # a build of other arithmetic under the same name and symbol
        src = tmp_path / "other.c"
        src.write_text(SOURCE.replace("W->v[jj] = acc - W->s[jj];", "W->v[jj] = acc + W->s[jj];"))
        cc = gc._compiler()
        assert cc is not None
        subprocess.run([*cc, *gc.FLAGS, "-o", str(lib), str(src)], check=True, capture_output=True)
        src.unlink()
    assert lib.read_bytes() != good
    out = _fresh(env, PROBE).splitlines()
    assert out[0] == "''" and out[2] == "gi kernel (C build)"
    assert lib.read_bytes() == good  # the same compiler and flags build the same file
