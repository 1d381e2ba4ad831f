"""The ``gi`` kernel compiled as C: the same arithmetic as the numba kernel, built in under a second.

numba takes about 6 s to compile :func:`~ptzcbf_bench.solvers._gi_kernel.gi_range` on a cold cache
(issue 14: a first ``simulate --solver gi`` then took 12.7 s). The same kernel written in C
(:mod:`~ptzcbf_bench.solvers._gi_c_source`) compiles in about 0.4 s with the machine's C compiler,
and numba calls it as an external function, as :mod:`~ptzcbf_bench.solvers._daqp_c` calls DAQP.

- **Bit for bit.** Each C function is the numba piece of the same name, the same floating-point
  operations in the same order, compiled with ``-ffp-contract=off`` and no fast-math (every
  ``a * b + c`` rounds twice, as numba's code does). Before a built library is used, a self-test
  compares it with the numba kernel's own Python text run as plain Python (:func:`oracle`: no
  compiling) on :func:`self_test_cases`, every output bit for bit; ``tests/test_gi_c.py`` compares
  it with the compiled numba kernel on QPs that hypothesis draws, and whole runs.
- **Built once.** The library goes to :func:`~ptzcbf_bench.model.paths.kernel_dir`, named by a
  hash of the C text, the flags, the compiler, the machine and the numba kernel's text; it is
  renamed into place only after its self-test passed, beside its SHA-256 digest. Later processes
  load it (~1 ms) if its digest still matches; a damaged or replaced file is built anew.
- **Or not at all.** No C compiler, a failed build or self-test, a big-endian or 32-bit machine,
  or ``PTZCBF_BENCH_GI_KERNEL=numba``: :data:`REASON` says why, and every caller keeps the numba
  kernel (:func:`entry`, ``engine.loop_source.gi_prelude``).

:func:`gi_range_c` is the entry for compiled callers (the loops): it takes
:func:`~ptzcbf_bench.solvers._gi_kernel.gi_range`'s arguments and, for C-contiguous arrays, calls
the C kernel; with any other layout it calls the numba kernel (chosen when the caller compiles).
"""

from __future__ import annotations

import ctypes
import hashlib
import inspect
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import types as pytypes
from pathlib import Path
from typing import Any

import numpy as np

from ptzcbf_bench.model.paths import kernel_dir
from ptzcbf_bench.solvers import _gi_kernel as gk
from ptzcbf_bench.solvers._gi_c_source import SOURCE, SYMBOL

__all__ = ["FLAGS", "REASON", "entry", "gi_range_c", "oracle", "self_test_cases"]

FLAGS = ("-O2", "-fPIC", "-shared", "-std=c99", "-ffp-contract=off", "-fno-math-errno")
"""The compiler's flags: no contraction into fused multiply-adds, no fast-math (``-fno-math-errno``
only lets ``sqrt`` be the instruction; it changes no result)."""

_ARGTYPES = (
    [ctypes.c_int64] * 5 + [ctypes.c_void_p] * 22 + [ctypes.c_double] * 2 + [ctypes.c_int64] * 4
)  # fmt: skip


# -- the oracle: the numba kernel's text as plain Python ------------------------------------
def oracle() -> Any:
    """``gi_range`` of :mod:`~ptzcbf_bench.solvers._gi_kernel` as plain Python (its pieces too).

    Python floats and numpy's float64 round as the compiled code does (IEEE double, ``math.sqrt``
    correctly rounded, ``max(a, b)`` is ``b if b > a else a`` in both), so this gives the
    compiled kernel's bits, slowly, without compiling anything. Run it under
    ``np.errstate(all="ignore")``.
    """
    ns: dict[str, Any] = dict(vars(gk))
    for name, obj in vars(gk).items():
        fn = getattr(obj, "py_func", None)
        if fn is not None and getattr(fn, "__module__", "") == gk.__name__:
            ns[name] = pytypes.FunctionType(fn.__code__, ns, name, fn.__defaults__, fn.__closure__)
    return ns["gi_range"]


def _qp(rng: np.random.Generator, nz: int, nc: int, B: int, diag: bool, shared: bool) -> tuple[Any, ...]:
    """A random batch: ``(Lt, H, q, A, b)`` with some rows inactive (``b = +inf``) and tight ones."""
    nL = 1 if shared else B
    if diag:
        H = np.zeros((nL, nz, nz))
        for li in range(nL):
            H[li] = np.diag(rng.uniform(0.1, 10.0, nz))
    else:
        M = rng.normal(size=(nL, nz, nz))
        H = M @ np.swapaxes(M, 1, 2) + 0.1 * np.eye(nz)
        H = 0.5 * (H + np.swapaxes(H, 1, 2))
    q = rng.normal(size=(B, nz)) * 3.0
    A = rng.normal(size=(B, nc, nz))
    b = rng.uniform(-0.5, 2.0, size=(B, nc))
    if nc > 2:
        b[:, 1] = np.inf
    return gk.scaling(H), H, q, A, b


def self_test_cases() -> list[tuple[tuple[Any, ...], int, bool]]:
    """``[(qp, max_iter, diag)]``, each run cold and then warm (from the cold run's active sets):
    small QPs, an iteration limit, an infeasible pair of rows and non-finite data (deterministic)."""
    rng = np.random.default_rng(20261216)
    cases: list[tuple[tuple[Any, ...], int, bool]] = []
    for nz, nc, diag, shared in ((1, 2, True, True), (2, 3, True, True), (3, 5, False, True), (4, 9, False, False),
                                 (2, 0, True, True), (5, 12, False, True)):  # fmt: skip
        qp = _qp(rng, nz, nc, 3, diag, shared)
        cases.append((qp, 10 * (nz + nc) + 20, diag))
        if nc > 2:
            cases.append((qp, 1, diag))
    Lt, H, q, A, b = _qp(rng, 2, 4, 3, False, True)
    A[0, 2], b[0, 2], A[0, 3], b[0, 3] = A[0, 0], -1.0 - abs(b[0, 0]), -A[0, 0], -1.0 - abs(b[0, 0])
    q[1, 0], b[2, 0] = np.nan, -np.inf
    cases.append(((Lt, H, q, A, b), 40, False))
    return cases


def cold_then_warm(fn: Any, qp: tuple[Any, ...], max_iter: int, diag: bool) -> list[np.ndarray]:
    """``fn`` (``gi_range``'s signature) on ``qp`` cold, then warm from the cold active sets, one
    member per call on one workspace (as the engines call it): every output of both runs."""
    B, nz = qp[2].shape
    nc = qp[4].shape[1]
    wk, ws, got = gk.workspace(nz, nc), np.zeros((B, nc), dtype=np.int8), []
    for warm in (False, True):
        out = (np.empty((B, nz)), np.empty((B, nc)), np.empty(B, dtype=np.int8), np.empty(B, dtype=np.int32))
        opts = (gk.FEAS_TOL, gk.EPS_DEP, max_iter, gk.REFINE, diag, warm)
        for lo in range(B):
            fn(lo, lo + 1, qp, out, ws, wk, opts)
        got += [*out, ws.copy()]
    return got


def same_bits(a: list[np.ndarray], b: list[np.ndarray]) -> bool:
    """Every array of ``a`` equal to ``b``'s bit for bit (NaNs included)."""
    return len(a) == len(b) and all(x.shape == y.shape and x.tobytes() == y.tobytes() for x, y in zip(a, b))


def _call_c(lib: Any) -> Any:
    """``lib``'s kernel with ``gi_range``'s Python signature (through ctypes: tests and the self-test)."""
    fn = getattr(lib, SYMBOL)
    fn.argtypes, fn.restype = _ARGTYPES, None

    def call(lo: int, hi: int, qp: Any, out: Any, ws: Any, wk: Any, opts: Any) -> None:
        Lt, H, q, A, b = qp
        arrays = (Lt, H, q, A, b, *out, ws, *wk)
        if not all(a.flags.c_contiguous for a in arrays):
            raise ValueError("the C kernel takes C-contiguous arrays")
        feas_tol, eps_dep, max_iter, refine, diag, warm = opts
        fn(lo, hi, q.shape[1], b.shape[1], Lt.shape[0], *(a.ctypes.data for a in arrays),
           feas_tol, eps_dep, int(max_iter), int(refine), int(bool(diag)), int(bool(warm)))  # fmt: skip

    return call


# -- building and registering the library ---------------------------------------------------
def _compiler() -> list[str] | None:
    """The C compiler's command: ``$CC`` (split as a shell would, e.g. ``ccache gcc``), else the first
    of ``cc``, ``gcc``, ``clang`` on the path; None if there is none."""
    words = shlex.split(os.environ.get("CC", ""))
    if words:
        found = shutil.which(words[0])
        return [found, *words[1:]] if found else None
    found = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    return [found] if found else None


def _self_test(lib: Any) -> str:
    """``""`` if ``lib`` gives :func:`oracle`'s outputs bit for bit on every case, else which differs."""
    c_fn, py_fn = _call_c(lib), oracle()
    with np.errstate(all="ignore"):
        for i, (qp, max_iter, diag) in enumerate(self_test_cases()):
            if not same_bits(cold_then_warm(c_fn, qp, max_iter, diag), cold_then_warm(py_fn, qp, max_iter, diag)):
                return f"its self-test differs from the numba kernel's arithmetic (case {i})"
    return ""


def _build() -> tuple[str, Any, str]:
    """Build (once per machine) or load the library: ``(reason, lib, path)``; ``reason`` is ``""`` when on."""
    if os.environ.get("PTZCBF_BENCH_GI_KERNEL", "").strip().lower() == "numba":
        return "PTZCBF_BENCH_GI_KERNEL=numba", None, ""
    if not gk.HAVE_NUMBA:
        return "numba is not installed", None, ""
    if sys.byteorder != "little" or ctypes.sizeof(ctypes.c_void_p) != 8:
        return "the C kernel's calls assume a little-endian 64-bit machine", None, ""
    cc = _compiler()
    if cc is None:
        return "no C compiler (cc, gcc, clang or $CC) found", None, ""
    key = "\0".join((SOURCE, " ".join(FLAGS), " ".join(cc), platform.machine(), inspect.getsource(gk)))
    path = kernel_dir() / f"ptzcbf_gi_c_{hashlib.sha256(key.encode()).hexdigest()[:20]}.so"
    stamp = path.with_suffix(".sha256")
    try:  # the digest first: a truncated library would crash the process in dlopen (SIGBUS)
        if stamp.read_text() == hashlib.sha256(path.read_bytes()).hexdigest():
            return "", ctypes.CDLL(str(path)), str(path)
    except OSError:
        pass  # none yet, or damaged or replaced since: build it (again)
    try:
        with tempfile.TemporaryDirectory(prefix="ptzcbf_gi_c_", dir=path.parent) as tmpdir:
            return _compile(cc, Path(tmpdir), path, stamp)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"building the C kernel failed: {exc!r}", None, ""


def _compile(cc: list[str], tmpdir: Path, path: Path, stamp: Path) -> tuple[str, Any, str]:
    """Compile in ``tmpdir`` (fixed file names there: the same compiler builds the same bytes),
    self-test, then move the library to ``path`` and its digest to ``stamp``."""
    (tmpdir / "ptzcbf_gi.c").write_text(SOURCE)
    argv = [*cc, *FLAGS, "-o", "ptzcbf_gi.so", "ptzcbf_gi.c"]
    proc = subprocess.run(argv, cwd=tmpdir, capture_output=True, text=True, timeout=120, check=False)
    if proc.returncode != 0:
        return f"{' '.join(cc)} failed ({proc.returncode}): {proc.stderr.strip()[-300:]}", None, ""
    lib = ctypes.CDLL(str(tmpdir / "ptzcbf_gi.so"))
    why = _self_test(lib)
    if why:
        return why, None, ""
    (tmpdir / "digest").write_text(hashlib.sha256((tmpdir / "ptzcbf_gi.so").read_bytes()).hexdigest())
    os.replace(tmpdir / "ptzcbf_gi.so", path)  # the loaded mapping stays valid
    os.replace(tmpdir / "digest", stamp)
    return "", lib, str(path)


def _register() -> tuple[str, Any, str]:
    why, lib, path = _build()
    if why:
        return why, None, ""
    try:
        import llvmlite.binding as llvm

        llvm.add_symbol(SYMBOL, ctypes.cast(getattr(lib, SYMBOL), ctypes.c_void_p).value)
    except Exception as exc:  # noqa: BLE001 - keep the numba kernel
        return f"the C kernel could not be registered with LLVM: {exc!r}", None, ""
    return "", lib, path


REASON, _LIB, PATH = _register()
"""Why the C kernel is off (``""``: on); the loaded library; its file."""


# -- the entry points -----------------------------------------------------------------------
def gi_range_c(lo: int, hi: int, qp: Any, out: Any, ws: Any, wk: Any, opts: Any) -> None:
    """``gi_range``'s arguments; the C kernel for C-contiguous arrays (compiled callers only)."""
    raise TypeError("gi_range_c is called from compiled code; from Python use entry()")


if gk.HAVE_NUMBA and not REASON:
    from numba import types as _nt
    from numba.extending import overload

    _i64, _ip, _f64 = _nt.int64, _nt.intp, _nt.float64
    _c_gi: Any = _nt.ExternalFunction(SYMBOL, _nt.void(*([_i64] * 5 + [_ip] * 22 + [_f64] * 2 + [_i64] * 4)))

    @overload(gi_range_c, jit_options={"nogil": True, "error_model": "numpy"})
    def _ol_gi_range_c(lo, hi, qp, out, ws, wk, opts):  # type: ignore[no-untyped-def]  # numba: names as impl's
        arrays = (*qp.types, *out.types, ws, *wk.types)
        if not all(isinstance(a, _nt.Array) and a.layout == "C" for a in arrays):
            fallback = gk.gi_range

            def numba_impl(lo, hi, qp, out, ws, wk, opts):  # type: ignore[no-untyped-def]  # pragma: no cover
                fallback(lo, hi, qp, out, ws, wk, opts)

            return numba_impl

        def impl(lo, hi, qp, out, ws, wk, opts):  # type: ignore[no-untyped-def]  # pragma: no cover - compiled
            Lt, H, q, A, b = qp
            z, y, st, its = out
            G, Q, R, Wi, inW, c, w, yW, v, d, r, s = wk
            feas_tol, eps_dep, max_iter, refine, diag, warm = opts
            di = 1 if diag else 0
            wi = 1 if warm else 0
            _c_gi(lo, hi, q.shape[1], b.shape[1], Lt.shape[0], Lt.ctypes.data, H.ctypes.data, q.ctypes.data,
                  A.ctypes.data, b.ctypes.data, z.ctypes.data, y.ctypes.data, st.ctypes.data, its.ctypes.data,
                  ws.ctypes.data, G.ctypes.data, Q.ctypes.data, R.ctypes.data, Wi.ctypes.data, inW.ctypes.data,
                  c.ctypes.data, w.ctypes.data, yW.ctypes.data, v.ctypes.data, d.ctypes.data, r.ctypes.data,
                  s.ctypes.data, feas_tol, eps_dep, max_iter, refine, di, wi)  # fmt: skip

        return impl

    @gk.njit(cache=True, nogil=True)
    def _entry(lo: int, hi: int, qp: Any, out: Any, ws: Any, wk: Any, opts: Any) -> None:  # pragma: no cover
        gi_range_c(lo, hi, qp, out, ws, wk, opts)


def entry() -> Any:
    """The ``gi`` kernel for Python callers: the C build when on (:data:`REASON` empty), else numba's."""
    return _entry if not REASON else gk.gi_range
