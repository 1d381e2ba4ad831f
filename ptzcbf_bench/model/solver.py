"""The contract every QP solver backend fulfils.

A backend knows QPs only. It keeps a persistent session: the first :meth:`SolverBackend.solve` sets
the solver up, later calls with the same structure update the data (warm-started where supported).
Every answer goes through :func:`ptzcbf_bench.model.solution.finalize`, the independent check.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.metadata
import importlib.util
import io
import numbers
import os
import sys
import tempfile
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np

from ptzcbf_bench.model._validation import FloatArray
from ptzcbf_bench.model.errors import InvalidArgument, SolverUnavailable
from ptzcbf_bench.model.qp import QP, Tolerance
from ptzcbf_bench.model.solution import Solution, Status, finalize

__all__ = ["BIG", "COMMON_SETTING_KINDS", "Availability", "RawResult", "SettingKind", "SolverBackend"]

BIG = 1e20
"""Finite stand-in for ``+inf`` for solvers that need finite bounds."""


SettingKind = Literal["number", "int", "bool", "str"]
"""The kind of a solver setting's value: a real number (ints too), an integer, a bool, text."""

COMMON_SETTING_KINDS: Mapping[str, SettingKind] = {
    **dict.fromkeys(
        (
            "eps_abs", "eps_rel", "eps_prim_inf", "eps_dual_inf", "eps_duality_gap_abs", "eps_duality_gap_rel",
            "rho", "sigma", "alpha", "time_limit", "tol_gap_abs", "tol_gap_rel", "tol_feas", "primal_tol",
            "dual_tol",
        ),
        "number",
    ),
    "max_iter": "int",
    "iter_limit": "int",
    "verbose": "bool",
    "polishing": "bool",
    "check_duality_gap": "bool",
}  # fmt: skip
"""Kinds of the settings that mean the same in every solver that has them (OSQP, Clarabel, ProxQP, DAQP)."""

_KIND_WORDS: Mapping[SettingKind, str] = {
    "number": "a number",
    "int": "an integer",
    "bool": "true or false",
    "str": "text",
}


def _kind_of(value: Any) -> SettingKind | None:
    if isinstance(value, bool | np.bool_):
        return "bool"
    if isinstance(value, numbers.Integral):
        return "int"
    if isinstance(value, numbers.Real):
        return "number"
    if isinstance(value, str):
        return "str"
    return None


def _fits(kind: SettingKind, value: Any) -> bool:
    have = _kind_of(value)
    return have == kind or (kind == "number" and have == "int")


@dataclass(frozen=True)
class Availability:
    """Whether a backend can run here, its package version, and why not.

    ``checked``: ``"metadata"`` (found installed, nothing imported) or ``"import"`` (imported too).
    """

    name: str
    available: bool
    version: str
    reason: str
    checked: Literal["metadata", "import"] = "metadata"


@dataclass
class RawResult:
    """What a backend's ``_solve`` hands to the common check."""

    z: FloatArray | None
    y: FloatArray | None
    claimed: Status
    raw_status: str
    iterations: int = -1


class SolverBackend(ABC):
    """Base class of the QP solver backends (one file each under ``solvers/``).

    Parameters
    ----------
    settings : mapping, optional
        Passed through to the solver (names as the solver spells them). Unknown
        keys raise :class:`~ptzcbf_bench.model.errors.InvalidArgument`.
    profile : {"default", "matched"}, default "default"
        ``"default"``: the solver's shipped defaults. ``"matched"``: comparable
        accuracy across solvers (``eps_abs = 1e-6``, ``eps_rel = 0`` or the
        solver's equivalent). ``settings`` override the profile.
    warm_start : bool, default True
        Warm-start from the previous solution where the solver supports it.
    tolerance : Tolerance, optional
        Tolerance of the independent check.
    """

    name: ClassVar[str]
    """Registry name (``"osqp"``)."""
    module: ClassVar[str]
    """Import name of the solver package (``"osqp"``)."""
    distribution: ClassVar[str]
    """Distribution to ``pip install`` (``"osqp"``)."""
    exact: ClassVar[bool] = False
    """An active-set solver whose answers are exact up to rounding."""
    loop_kernel: ClassVar[str] = ""
    """The compiled kernel the closed loop may call in this backend's place (``"gi"``), or ``""``; used only while
    the class that declares it also defines every solving method."""
    profiles: ClassVar[Mapping[str, Mapping[str, Any]]] = {"default": {}, "matched": {}}
    known_settings: ClassVar[frozenset[str] | None] = None
    """Setting names the backend accepts (``None``: the solver validates them)."""
    setting_kinds: ClassVar[Mapping[str, SettingKind]] = {}
    """The kind of a setting's value by name (``"number"``, ``"int"``, ``"bool"``, ``"str"``), beyond
    :data:`COMMON_SETTING_KINDS` and the kinds of the profiles' values (see :meth:`kinds`)."""

    def __init__(
        self,
        settings: Mapping[str, Any] | None = None,
        *,
        profile: str = "default",
        warm_start: bool = True,
        tolerance: Tolerance | None = None,
    ) -> None:
        avail = self.import_check()  # the solver package is imported here, when the backend is first used
        if not avail.available:
            fix = "pip install --force-reinstall" if avail.version else "pip install"
            raise SolverUnavailable(f"solver {self.name!r} is not available: {avail.reason}; {fix} {self.distribution}")
        if profile not in self.profiles:
            raise InvalidArgument("profile", profile, f"expected one of {sorted(self.profiles)}")
        merged = {**self.profiles[profile], **(settings or {})}
        known = self.setting_names()
        if known is not None:
            unknown = sorted(set(merged) - known)
            if unknown:
                raise InvalidArgument(
                    "settings",
                    dict(settings or {}),
                    f"unknown setting(s) {unknown} for solver {self.name!r}; known: {sorted(known)}",
                )
        self._check_setting_types(merged)
        self.settings: dict[str, Any] = merged
        self.profile = profile
        self.warm_start = bool(warm_start)
        self.tolerance = tolerance or Tolerance()
        self.version = avail.version
        self._key: tuple[Any, ...] | None = None
        self._last_z: FloatArray | None = None
        self._last_y: FloatArray | None = None
        self.n_setups = 0
        self._post_init()
        if settings:  # the user's own settings: the solver judges them once, before any run
            self._probe_settings(dict(settings))

    def _probe_settings(self, given: dict[str, Any]) -> None:
        """Solve a trivial QP with these settings; InvalidArgument with the solver's own words (captured from
        stdout/stderr, not printed) where it refuses them (status ``error``: ``eps_abs=-1``, ``max_iter=0`` ...)."""
        qp = QP(np.eye(1), np.zeros(1), np.ones((1, 1)), np.ones(1), ("z",), ("r",), validate=False)
        err = ""
        sol: Solution | None = None
        with _captured_fds() as said:
            try:
                sol = self.solve(qp)
            except Exception as exc:  # noqa: BLE001 - a solver refusing its settings may raise anything
                err = f"{type(exc).__name__}: {exc}"
        self.reset()
        if sol is not None and sol.status is not Status.ERROR:
            return
        words = " / ".join(dict.fromkeys(ln.strip() for ln in said[0].splitlines() if ln.strip()))
        why = err if sol is None else f"status {sol.raw_status!r}"
        raise InvalidArgument(
            "settings",
            given,
            f"solver {self.name!r} refuses these settings on a trivial QP ({why})"
            + (f": {words[:300]}" if words else ""),
        )

    @classmethod
    def setting_names(cls) -> frozenset[str] | None:
        """Names of the settings the solver accepts (``None``: the backend checks them itself)."""
        return cls.known_settings

    @classmethod
    def kinds(cls) -> dict[str, SettingKind]:
        """Every setting whose kind is known: common names, then the profiles' values, then :attr:`setting_kinds`."""
        out: dict[str, SettingKind] = dict(COMMON_SETTING_KINDS)
        for profile in cls.profiles.values():
            for key, value in profile.items():
                kind = _kind_of(value)
                if kind == "int" and out.get(key) != "int":
                    kind = "number"  # eps_rel = 0 in a profile does not make eps_rel an integer
                if kind is not None:
                    out[key] = kind
        out.update(cls.setting_kinds)
        return out

    def _check_setting_types(self, settings: Mapping[str, Any]) -> None:
        """A setting of the wrong type (``eps_abs="tiny"``) raises InvalidArgument naming it, before any solve."""
        kinds = self.kinds()
        for key, value in settings.items():
            kind = kinds.get(key)
            if kind is None or value is None or _fits(kind, value):
                continue
            raise InvalidArgument(
                key,
                value,
                f"solver {self.name!r} setting {key!r} expects {_KIND_WORDS[kind]}, got {type(value).__name__}",
            )

    def _post_init(self) -> None:
        """Hook: the backend's own state and setting checks, after the common ones."""

    # -- availability --------------------------------------------------------------
    @classmethod
    def availability(cls, *, check_import: bool = False) -> Availability:
        """Whether the solver package is installed, and its version; never raises.

        From package metadata only, importing nothing (``list`` asks every backend); ``check_import=True``
        also imports it (:meth:`import_check`), as constructing a backend does.
        """
        try:  # a module already imported counts (find_spec refuses one without a __spec__)
            found = sys.modules.get(cls.module) is not None or importlib.util.find_spec(cls.module) is not None
        except Exception as exc:  # noqa: BLE001 - a dotted name imports its parents; they can be broken too
            return Availability(cls.name, False, "", f"finding module {cls.module!r} failed: {exc!r}")
        if not found:
            return Availability(cls.name, False, "", f"No module named {cls.module!r} (not installed)")
        try:
            version = importlib.metadata.version(cls.distribution)
        except importlib.metadata.PackageNotFoundError:
            version = "unknown"
        avail = Availability(cls.name, True, version, "")
        return cls.import_check(avail) if check_import else avail

    @classmethod
    def import_check(cls, found: Availability | None = None) -> Availability:
        """Import the solver package: ``found`` (default :meth:`availability`) if it imports; never raises.

        An install that fails to import gives ``available=False`` with the import error as the reason.
        """
        avail = cls.availability() if found is None else found
        if not avail.available or avail.checked == "import":
            return avail
        try:
            importlib.import_module(cls.module)
        except Exception as exc:  # noqa: BLE001 - an install can be broken in many ways; report, don't crash
            why = f"installed (version {avail.version!r} per package metadata) but import {cls.module} failed: {exc!r}"
            return Availability(cls.name, False, avail.version, why, "import")
        return Availability(avail.name, True, avail.version, "", "import")

    # -- the per-step entry point --------------------------------------------------
    def solve(self, qp: QP) -> Solution:
        """Solve ``qp`` (set up on the first call or when the structure changes)."""
        raw, build_ns, solve_ns = self.solve_raw(qp)
        return self._finish(qp, raw, build_ns, solve_ns)

    def solve_raw(self, qp: QP) -> tuple[RawResult, int, int]:
        """Update (or set up) and solve ``qp`` *without* the independent check.

        The caller must check the answer and call :meth:`accept` with every answer that passes.

        Returns
        -------
        raw : RawResult
            The solver's answer and status, unchecked.
        build_ns, solve_ns : int
            Setup/update time and solve time, nanoseconds (``perf_counter_ns``).
        """
        key = (qp.var_names, qp.row_names)
        t0 = time.perf_counter_ns()
        try:
            if key != self._key:
                self._setup(qp)
                self._key = key
                self.n_setups += 1
            else:
                self._update(qp)
        except Exception as exc:  # noqa: BLE001 - the solver rejected the data: an error status
            self._key = None
            t1 = time.perf_counter_ns()
            return RawResult(None, None, Status.ERROR, f"setup failed: {exc}"), t1 - t0, 0
        t1 = time.perf_counter_ns()
        try:
            raw = self._solve(qp)
        except Exception as exc:  # noqa: BLE001 - a backend raising anything is a solver error, recorded as such
            raw = RawResult(None, None, Status.ERROR, f"solve raised: {exc}")
        return raw, t1 - t0, time.perf_counter_ns() - t1

    def accept(self, z: FloatArray, y: FloatArray | None) -> None:
        """Record a checked answer (the warm start of backends that seed from it)."""
        self._last_z, self._last_y = z, y

    def _finish(self, qp: QP, raw: RawResult, build_ns: int, solve_ns: int) -> Solution:
        sol = finalize(
            qp,
            _flat(raw.z),
            _flat(raw.y),
            raw.claimed,
            raw.raw_status,
            iterations=raw.iterations,
            build_time_s=build_ns * 1e-9,
            solve_time_s=solve_ns * 1e-9,
            solver=self.name,
            solver_version=self.version,
            tol=self.tolerance,
        )
        if sol.found:
            self.accept(sol.z, sol.y)
        return sol

    def reset(self) -> None:
        """Forget the session (the next solve sets up from scratch)."""
        self._key = None
        self._last_z = None
        self._last_y = None

    # -- what a backend implements -------------------------------------------------
    @abstractmethod
    def _setup(self, qp: QP) -> None:
        """Create the solver session for ``qp``'s structure and load its data."""

    def _update(self, qp: QP) -> None:
        """Load new data into the existing session (default: set up again)."""
        self._setup(qp)

    @abstractmethod
    def _solve(self, qp: QP) -> RawResult:
        """Solve the loaded problem; map the status; return primal and duals."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}(profile={self.profile!r}, settings={self.settings!r})"


def _flat(v: FloatArray | None) -> FloatArray | None:
    """``v`` as a 1-D float64 array (itself when it is one already), or None."""
    if v is None or (type(v) is np.ndarray and v.dtype == np.float64 and v.ndim == 1):
        return v
    return np.asarray(v, dtype=np.float64).reshape(-1)


@contextlib.contextmanager
def _captured_fds() -> Iterator[list[str]]:
    """File descriptors 1, 2 and ``sys.stdout``/``sys.stderr`` captured for the block; yields ``[text]`` (filled)."""
    out = [""]
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    py = io.StringIO()  # an extension printing through Python's sys.stdout (PySys_WriteStdout) lands here
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        try:
            os.dup2(tmp.fileno(), 1)
            os.dup2(tmp.fileno(), 2)
            with contextlib.redirect_stdout(py), contextlib.redirect_stderr(py):
                yield out
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            _flush_c_streams()  # a C library's buffered stdout (a pipe or file is fully buffered) goes here too
            for fd, old in zip((1, 2), saved):
                os.dup2(old, fd)
                os.close(old)
            tmp.seek(0)
            out[0] = py.getvalue() + tmp.read().decode(errors="replace")


def _flush_c_streams() -> None:
    """``fflush(NULL)`` of the C library: every C stdio stream's buffer written out now (best effort)."""
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C library to ask (not POSIX): nothing to flush
        pass
