"""DAQP's C API called directly (numba): the workspace ``daqp.Model`` keeps, with the same calls.

The Python ``daqp.Model`` (Cython) costs about 9 us per step around a C solve of about 0.2 us
(issue 19). Here the same C functions of the installed DAQP (``setup_daqp_main``,
``daqp_update_ldp``, ``daqp_solve``, the ``free_*`` pair) are called from numba, on a workspace
whose memory is a numpy buffer, with the data, update masks and warm-start rules of
``Model.setup`` / ``Model.update`` / ``Model.solve`` (daqp 0.11's ``daqp.pyx``). The DAQP backend
(:mod:`ptzcbf_bench.solvers.daqp_`) runs its steps through :func:`raw_setup`, :func:`raw_update`
and :func:`raw_solve`, and the compiled closed loop (:mod:`ptzcbf_bench.engine.loop_daqp`)
calls the same three functions on the same buffers: both give ``daqp.Model``'s answers bit for
bit (``tests/test_daqp_c.py``), and a run can move between them.

The C structs are laid out by hand, so this applies only to a DAQP whose layout is known
(:data:`LAYOUTS`: sizes and offsets measured with ``offsetof`` on that version's ``types.h`` and
``api.h``). Any other version, or a self-test that does not give ``daqp.Model``'s answers
bit for bit, makes :data:`REASON` say why, and the backend keeps ``daqp.Model``.

Memory (int64 words, little-endian: two int32 fields share a word): ``work`` (``WORK_BYTES / 8``),
``prob`` (10: ``DAQPProblem``), ``res``
(8 int64: ``DAQPResult``), ``settings`` (17 float64: ``DAQPSettings``). DAQP mallocs the rest
(factorisations, working set) and :func:`raw_free` frees it; ``work->settings`` points at the
numpy ``settings`` buffer and is set to NULL before DAQP's ``free_daqp_workspace`` runs.
"""

from __future__ import annotations

import ctypes
import importlib.metadata
import sys
import weakref
from typing import Any

import numpy as np

from ptzcbf_bench.solvers._gi_kernel import njit

__all__ = ["LAYOUTS", "REASON", "RawDAQP", "raw_free", "raw_setup", "raw_solve", "raw_update"]

LAYOUTS: dict[str, dict[str, int]] = {
    # daqp 0.11.0 (x86-64 / aarch64 LP64): gcc, offsetof on csrc/include/types.h and api.h
    "0.11.0": {"work_size": 328, "work_sense": 64, "work_settings": 224, "settings_size": 136},
}
"""Known DAQP versions: ``sizeof(DAQPWorkspace)`` and the byte offsets of its ``sense`` and
``settings`` fields, ``sizeof(DAQPSettings)``. ``DAQPProblem`` (80 bytes) and ``DAQPResult``
(64 bytes) are the same in all of them."""

WORK_BYTES = 1024
"""The workspace buffer (larger than any known ``sizeof(DAQPWorkspace)``; zeroed like ``calloc``)."""

# DAQP_UPDATE_* (constants.h)
UPDATE_RINV, UPDATE_M, UPDATE_V, UPDATE_D, UPDATE_SENSE = 1, 2, 4, 8, 16
DAQP_INF = 1e30

# DAQPSettings field order (types.h); ints are int32, the rest float64, C alignment
_SETTINGS_FIELDS = (
    ("primal_tol", ctypes.c_double), ("dual_tol", ctypes.c_double), ("zero_tol", ctypes.c_double),
    ("pivot_tol", ctypes.c_double), ("progress_tol", ctypes.c_double), ("cycle_tol", ctypes.c_int),
    ("iter_limit", ctypes.c_int), ("fval_bound", ctypes.c_double), ("eps_prox", ctypes.c_double),
    ("eta_prox", ctypes.c_double), ("rho_soft", ctypes.c_double), ("rel_subopt", ctypes.c_double),
    ("abs_subopt", ctypes.c_double), ("sing_tol", ctypes.c_double), ("refactor_tol", ctypes.c_double),
    ("time_limit", ctypes.c_double), ("w_soft", ctypes.c_double), ("eq_reduction", ctypes.c_int),
    ("presolve", ctypes.c_int),
)  # fmt: skip


class _Settings(ctypes.Structure):
    _fields_ = _SETTINGS_FIELDS


_SYMBOLS = ("setup_daqp_main", "daqp_update_ldp", "daqp_solve", "free_daqp_workspace", "free_daqp_ldp")


def _register() -> tuple[str, Any]:
    """Register DAQP's C functions with LLVM (numba links them by name); ``(reason, lib)``."""
    try:
        version = importlib.metadata.version("daqp")
    except importlib.metadata.PackageNotFoundError:
        return "daqp is not installed", None
    if sys.byteorder != "little" or ctypes.sizeof(ctypes.c_void_p) != 8:
        return "the C path packs two int32 fields per int64 word: little-endian 64-bit only", None
    layout = LAYOUTS.get(version)
    if layout is None:
        return f"daqp {version}: struct layout not known (known: {', '.join(LAYOUTS)})", None
    if ctypes.sizeof(_Settings) != layout["settings_size"]:
        return f"DAQPSettings is {ctypes.sizeof(_Settings)} bytes here, not {layout['settings_size']}", None
    try:
        import daqp
        import llvmlite.binding as llvm

        lib = ctypes.CDLL(daqp.__file__)
        for name in (*_SYMBOLS, "daqp_default_settings"):
            llvm.add_symbol(name, ctypes.cast(getattr(lib, name), ctypes.c_void_p).value)
    except Exception as exc:  # noqa: BLE001 - an install without these symbols: keep daqp.Model
        return f"daqp's C functions are not reachable: {exc!r}", None
    return "", lib


REASON, _LIB = _register()
"""Why the C path is off (``""``: on, pending :func:`c_api_reason`'s self-test)."""

_LAYOUT = LAYOUTS.get(importlib.metadata.version("daqp") if _LIB is not None else "", {})
_WSENSE = _LAYOUT.get("work_sense", 64) // 8
_WSETTINGS = _LAYOUT.get("work_settings", 224) // 8

try:  # numba: the C functions as external symbols (resolved when a function calling them is linked)
    from numba import types as _nt

    _i32, _ip = _nt.int32, _nt.intp
    _c_setup: Any = _nt.ExternalFunction("setup_daqp_main", _i32(_ip, _ip, _ip, _i32))
    _c_update: Any = _nt.ExternalFunction("daqp_update_ldp", _i32(_i32, _ip, _ip))
    _c_solve: Any = _nt.ExternalFunction("daqp_solve", _nt.void(_ip, _ip))
    _c_free_work: Any = _nt.ExternalFunction("free_daqp_workspace", _nt.void(_ip))
    _c_free_ldp: Any = _nt.ExternalFunction("free_daqp_ldp", _nt.void(_ip))
except ImportError:  # pragma: no cover - numba is a dependency
    REASON = "numba is not installed"


@njit(cache=True, nogil=True)
def raw_free(work: Any, st: Any) -> None:  # pragma: no cover - compiled
    """Free what DAQP allocated in ``work`` (``Model.__dealloc__``), never ``work->settings`` (ours)."""
    if st[2] == 0:
        return
    work[_WSETTINGS] = 0
    _c_free_work(work.ctypes.data)
    _c_free_ldp(work.ctypes.data)
    st[2] = 0


@njit(cache=True, nogil=True)
def raw_setup(work: Any, prob: Any, bufs: Any, settings: Any, pristine: Any, st: Any) -> int:  # pragma: no cover
    """``Model.setup(H, f, A, bupper, blower, sense)`` on the data in ``bufs``; DAQP's exit flag.

    ``bufs = (H (n, n), f (n,), A (m, n), bupper (m,), blower (m,), sense (m,) int32)``, C order;
    ``settings`` (17,) float64 holds the ``DAQPSettings`` DAQP reads (reset from ``pristine``
    after the setup, as ``Model.setup`` restores them); ``st`` = ``[has_model, has_solved,
    allocated, setup_time_bits]``.
    """
    H, f, A, bu, bl, sense = bufs
    raw_free(work, st)
    for i in range(work.shape[0]):
        work[i] = 0
    n, m = f.shape[0], bu.shape[0]
    prob[0] = n | (m << 32)  # n, m
    prob[1] = 0  # ms = 0 (no simple bounds), padding
    prob[2] = H.ctypes.data
    prob[3] = f.ctypes.data
    prob[4] = A.ctypes.data if m > 0 else 0
    prob[5] = bu.ctypes.data if m > 0 else 0
    prob[6] = bl.ctypes.data if m > 0 else 0
    prob[7] = sense.ctypes.data if m > 0 else 0
    prob[8] = 0
    prob[9] = 0  # nh = 0, problem_type = 0 (a QP)
    for i in range(settings.shape[0]):
        settings[i] = pristine[i]
    work[_WSETTINGS] = settings.ctypes.data
    st[2] = 1
    # setup_time (written only by a DAQP built with PROFILING) goes to st[3]
    flag: int = _c_setup(prob.ctypes.data, work.ctypes.data, st.ctypes.data + 24, 0)
    for i in range(settings.shape[0]):
        settings[i] = pristine[i]
    st[0] = 1 if flag >= 0 else 0
    st[1] = 0
    return flag


@njit(cache=True, nogil=True)
def raw_update(work: Any, prob: Any, sense: Any, st: Any, mask: int) -> int:  # pragma: no cover - compiled
    """``Model.update`` of the data whose ``DAQP_UPDATE_*`` bits are in ``mask``; DAQP's exit flag.

    The data are already in the buffers ``prob`` points at (``sense`` is the model's own
    ``sense`` buffer, given with ``UPDATE_SENSE`` as ``update(sense=...)`` gives it). As in
    ``Model.update``: without ``sense``, an update of ``H`` or ``A`` carries the working set of
    the last solve over (``work->sense``), or the setup's ``sense`` before any solve.
    """
    if mask & UPDATE_SENSE:
        prob[7] = sense.ctypes.data
    elif mask & (UPDATE_RINV | UPDATE_M):
        prob[7] = work[_WSENSE] if st[1] != 0 else sense.ctypes.data
        mask |= UPDATE_SENSE
    flag: int = _c_update(mask, work.ctypes.data, prob.ctypes.data)
    return flag


@njit(cache=True, nogil=True)
def raw_solve(work: Any, res: Any, x: Any, lam: Any, st: Any) -> tuple[int, int]:  # pragma: no cover - compiled
    """``Model.solve``: ``x`` (n,) and ``lam`` (m,) written; returns ``(exitflag, iterations)``."""
    res[0] = x.ctypes.data
    res[1] = lam.ctypes.data if lam.shape[0] > 0 else 0
    for i in range(2, 8):
        res[i] = 0
    _c_solve(res.ctypes.data, work.ctypes.data)
    st[1] = 1
    word = res[4]  # exitflag (low half), iter (high half)
    flag = word & 0xFFFFFFFF
    return (flag - (1 << 32) if flag >= (1 << 31) else flag), word >> 32


def default_settings(values: dict[str, Any] | None = None) -> np.ndarray:
    """A ``DAQPSettings`` (17,) float64 buffer: DAQP's defaults with ``values`` written over them."""
    if _LIB is None:
        raise RuntimeError(REASON)
    buf = np.zeros(ctypes.sizeof(_Settings) // 8)
    s = _Settings.from_address(buf.ctypes.data)
    _LIB.daqp_default_settings(ctypes.c_void_p(buf.ctypes.data))
    names = {name for name, _t in _SETTINGS_FIELDS}
    for key, value in (values or {}).items():
        if key in names:
            setattr(s, key, value)
    return buf


class RawDAQP:
    """One DAQP workspace and its data buffers (what ``daqp.Model`` holds), for ``n`` variables, ``m`` rows.

    ``H`` (n, n), ``f`` (n,), ``A`` (m, n), ``bupper``, ``blower`` (m,), ``sense`` (m,) int32
    are the buffers DAQP reads (write data into them, then :meth:`setup` or :meth:`update`);
    ``x`` (n,), ``lam`` (m,) receive each :meth:`solve`'s answer.
    """

    def __init__(self, n: int, m: int, settings: dict[str, Any] | None = None) -> None:
        self.work = np.zeros(WORK_BYTES // 8, dtype=np.int64)
        self.prob = np.zeros(10, dtype=np.int64)
        self.res = np.zeros(8, dtype=np.int64)
        self.H, self.f, self.A = np.zeros((n, n)), np.zeros(n), np.zeros((m, n))
        self.bupper, self.blower = np.zeros(m), np.full(m, -DAQP_INF)
        self.sense = np.zeros(m, dtype=np.int32)
        self.x, self.lam = np.zeros(n), np.zeros(m)
        self.pristine = default_settings(settings)
        self.settings = self.pristine.copy()
        self.st = np.zeros(4, dtype=np.int64)
        self.bufs = (self.H, self.f, self.A, self.bupper, self.blower, self.sense)
        self._finalizer = weakref.finalize(self, raw_free, self.work, self.st)
        self._finalizer.atexit = False  # at exit the process's memory goes anyway; numba may be gone

    def __reduce__(self) -> Any:
        raise TypeError("a DAQP workspace holds C pointers and cannot be pickled (reset() the backend first)")

    def setup(self) -> int:
        """``Model.setup`` on the buffers' data (``sense`` as it is); DAQP's flag (< 0: failed)."""
        return int(raw_setup(self.work, self.prob, self.bufs, self.settings, self.pristine, self.st))

    def update(self, mask: int) -> int:
        """``Model.update`` of the buffers named by ``mask`` (``UPDATE_*`` bits)."""
        return int(raw_update(self.work, self.prob, self.sense, self.st, mask))

    def solve(self) -> tuple[int, int]:
        """``Model.solve``; ``(exitflag, iterations)``, the answer in ``x`` and ``lam``."""
        flag, iters = raw_solve(self.work, self.res, self.x, self.lam, self.st)
        return int(flag), int(iters)


_SELF_TEST: list[str] = []


def c_api_reason() -> str:
    """``""`` when the C path is usable here: known layout, and a self-test equal to ``daqp.Model`` bit for bit."""
    if REASON:
        return REASON
    if not _SELF_TEST:
        try:
            _SELF_TEST.append(_self_test())
        except Exception as exc:  # noqa: BLE001 - anything wrong here: keep daqp.Model
            _SELF_TEST.append(f"the C path's self-test raised {exc!r}")
    return _SELF_TEST[0]


def _self_test() -> str:
    """Twenty warm-started updates of a 3-variable, 4-row QP through both paths; where they differ."""
    import daqp

    rng = np.random.default_rng(7)
    n, m = 3, 4
    H = np.array([[2.0, 0.3, 0.0], [0.3, 1.5, 0.1], [0.0, 0.1, 1.0]])
    raw, model = RawDAQP(n, m), daqp.Model()
    for k in range(20):
        f, A, b = rng.normal(size=n), rng.normal(size=(m, n)), rng.normal(size=m) + 0.5
        raw.f[:], raw.A[:], raw.bupper[:] = f, A, b
        if k == 0:
            raw.H[:] = H
            got_flag = raw.setup()
            want_flag, _t = model.setup(H, f, A, b, np.full(m, -DAQP_INF), np.zeros(m, dtype=np.int32))
        else:
            got_flag = raw.update(UPDATE_M | UPDATE_V | UPDATE_D)
            want_flag = model.update(f=f, A=A, bupper=b)
        x, _fv, exitflag, info = model.solve()
        flag, iters = raw.solve()
        same = (got_flag >= 0) == (want_flag >= 0) and flag == exitflag and iters == info["iterations"]
        if not (same and raw.x.tobytes() == x.tobytes() and raw.lam.tobytes() == info["lam"].tobytes()):
            return f"the C path differs from daqp.Model at self-test step {k}"
    return ""
