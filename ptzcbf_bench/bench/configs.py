"""Benchmark vocabulary: tiers, settings profiles, table columns and the solver configurations.

:func:`plan_configs` turns the CLI's name lists into validated :class:`BenchConfig` s; the
meaning of every column is documented in :mod:`ptzcbf_bench.bench.core`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from ptzcbf_bench.bench.scaling import scaling_preset
from ptzcbf_bench.model.errors import InvalidArgument, PtzcbfError
from ptzcbf_bench.model.registry import Registry, registry

__all__ = [
    "CLOSED_LOOP_COLUMNS",
    "CLOSED_LOOP_TIERS",
    "CVXPY_INNER",
    "QPSOLVERS_NAMES",
    "REFERENCES",
    "SETTINGS",
    "SHIFT_US",
    "SOLVES_COLUMNS",
    "SUMMARY_COLUMNS",
    "THREAD_ENV",
    "TIERS",
    "WARM_STARTABLE",
    "WARM_STARTS",
    "X_TOL",
    "BenchConfig",
    "Progress",
    "plan_configs",
    "unavailable_solvers",
]

TIERS = ("native", "cold", "qpsolvers", "cvxpy")
SETTINGS = ("default", "matched")
WARM_STARTS = ("on", "off")
SHIFT_US = 10.0
"""Shift of the shifted geometric mean, microseconds."""
X_TOL = 1e-5
"""Default tolerance on ``x_err_rel``."""
REFERENCES = ("quadprog", "daqp")
CVXPY_INNER = ("CLARABEL", "OSQP")
QPSOLVERS_NAMES: dict[str, str] = {
    "osqp": "osqp",
    "clarabel": "clarabel",
    "proxsuite": "proxqp",
    "quadprog": "quadprog",
    "daqp": "daqp",
}
"""Registry name -> qpsolvers name."""
WARM_STARTABLE = frozenset({"osqp", "proxsuite", "daqp", "cvxpy"})
"""Backends whose ``warm_start`` changes what they do (others run once, ``n/a``)."""
CLOSED_LOOP_TIERS = ("native", "cvxpy")
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

log = logging.getLogger(__name__)

_IDENTITY = ["tier", "config", "solver", "inner", "settings", "warm_start", "scaling"]
# fmt: off
SOLVES_COLUMNS = [
    *_IDENTITY,
    "version", "rep", "qp", "name", "status", "claimed", "raw_status", "found", "x_ok", "success",
    "status_correct", "r_p", "r_d", "r_g", "r_p_rel", "r_d_rel", "r_g_rel", "dual_sign", "x_err", "x_err_rel",
    "iterations", "setup", "build_us", "solve_us", "time_us", "scale_us",
]
SUMMARY_COLUMNS = [
    *_IDENTITY,
    "version", "n", "n_success", "success_rate", "n_fail", "check_pass_rate", "correct_status_rate",
    "n_claimed_optimal", "n_false_optimal", "n_false_infeasible", "n_admitted", "time_median_us", "time_p90_us",
    "time_p99_us", "time_max_us", "time_sgm_us", "time_sgm_ratio", "build_median_us", "solve_median_us",
    "scale_median_us",
    "r_p_p50", "r_p_p99", "r_p_max", "r_d_p50", "r_d_p99", "r_d_max", "r_g_p50", "r_g_p99", "r_g_max",
    "r_p_rel_max", "r_d_rel_max", "r_g_rel_max", "x_err_p50", "x_err_p99", "x_err_max", "x_err_rel_max",
    "iter_median", "repeat",
]
CLOSED_LOOP_COLUMNS = [
    *_IDENTITY,
    "scenario", "case", "steps", "check_pass_rate", "success_rate", "correct_status_rate", "claimed_optimal_rate",
    "claimed_infeasible_rate", "fallback_rate", "max_h_s", "ref_max_h_s", "h_g_at_T", "input_use", "max_dx_ref",
    "b_absmax", "time_median_us", "time_p99_us", "terminated",
]
# fmt: on
"""Columns of ``closed_loop.csv`` (``closed_loop_summary.csv`` has the same, without
``scenario`` and ``case``, plus ``cases``). Rates are per control step; ``max_dx_ref`` is
the largest ``|x - x_ref|`` over states and steps against the quadprog-driven run;
``input_use`` is ``max (A_u u)_i / b_u_i`` (1 = at the bound); times cover build + solve of
each step after the first five."""

Progress = Callable[[int], None]


# -- configurations ------------------------------------------------------------------
@dataclass(frozen=True)
class BenchConfig:
    """One solver configuration in one tier.

    Attributes
    ----------
    tier : str
        One of :data:`TIERS`.
    solver : str
        Registry name of the backend (``"osqp"``, ``"cvxpy"``).
    settings : str
        Profile, one of :data:`SETTINGS`.
    warm_start : str
        ``"on"``, ``"off"`` or ``"n/a"``.
    scaling : str
        A preset of :data:`ptzcbf_bench.bench.scaling.PRESETS`.
    inner : str
        cvxpy's inner solver (``"CLARABEL"``) or the qpsolvers name; ``""`` otherwise.
    """

    tier: str
    solver: str
    settings: str
    warm_start: str = "n/a"
    scaling: str = "none"
    inner: str = ""

    @property
    def label(self) -> str:
        """Unique within a tier: ``"osqp/matched/ws-on"``, ``"cvxpy:OSQP/default/ws-off/inputs"``."""
        parts = [self.solver + (f":{self.inner}" if self.inner and self.tier != "qpsolvers" else "")]
        parts.append(self.settings)
        if self.warm_start != "n/a":
            parts.append(f"ws-{self.warm_start}")
        if self.scaling != "none":
            parts.append(self.scaling)
        return "/".join(parts)


def _split(value: str | Sequence[str], name: str) -> list[str]:
    items = [s.strip() for s in value.split(",")] if isinstance(value, str) else [str(s).strip() for s in value]
    items = [s for s in items if s]
    if not items:
        raise InvalidArgument(name, value, "expected at least one name")
    return list(dict.fromkeys(items))


def _choices(value: str | Sequence[str], name: str, allowed: Sequence[str], what: str) -> list[str]:
    """:func:`_split`, each name checked against ``allowed`` (message ``what + "expected one of ..."``)."""
    items = _split(value, name)
    for item in items:
        if item not in allowed:
            raise InvalidArgument(name, item, f"{what}expected one of {list(allowed)}")
    return items


def unavailable_solvers(solver_list: Sequence[str], reg: Registry) -> dict[str, str]:
    """The registered solvers of ``solver_list`` that cannot run here, each with why (an unknown name raises)."""
    out: dict[str, str] = {}
    for s in solver_list:
        try:
            cls = reg.solver(s)
        except PtzcbfError as exc:
            raise InvalidArgument("--solvers", s, str(exc)) from None
        avail = cls.availability()
        if not avail.available:
            out[s] = f"not available: {avail.reason}; pip install {cls.distribution}"
    return out


def _check_solvers(solver_list: Sequence[str], reg: Registry) -> list[str]:
    """The solvers that run here: an unavailable one is skipped with a warning; none left raises."""
    missing = unavailable_solvers(solver_list, reg)
    for s, why in missing.items():
        log.warning("bench: skipping solver %r: %s", s, why)
    kept = [s for s in solver_list if s not in missing]
    if not kept:
        first = next(iter(missing))
        raise InvalidArgument("--solvers", ",".join(solver_list), f"no solver can run here ({first}: {missing[first]})")
    return kept


def _check_cvxpy_inner(inner_list: Sequence[str]) -> None:
    """Every cvxpy inner solver is installed."""
    import cvxpy

    installed = list(cvxpy.installed_solvers())
    for inner in inner_list:
        if inner not in installed:
            raise InvalidArgument("--cvxpy-inner", inner, f"not an installed cvxpy solver; installed: {installed}")


def _qpsolvers_available() -> list[str]:
    """The solvers qpsolvers finds here."""
    try:
        import qpsolvers
    except ImportError:
        raise InvalidArgument("--tiers", "qpsolvers", "qpsolvers is not installed; pip install qpsolvers") from None
    return list(qpsolvers.available_solvers)


def _tier_inners(tier: str, solver: str, inner_list: Sequence[str], qps_available: Sequence[str]) -> list[str]:
    """The ``inner`` values ``solver`` runs with in ``tier`` (``[]``: it does not run there)."""
    if tier == "cvxpy":
        return list(inner_list) if solver == "cvxpy" else []
    if solver == "cvxpy":
        return []
    if tier == "qpsolvers":
        name = QPSOLVERS_NAMES.get(solver, "")
        return [name] if name in qps_available else []
    return [""]


def plan_configs(
    solvers: str | Sequence[str],
    settings: str | Sequence[str] = SETTINGS,
    tiers: str | Sequence[str] = ("native",),
    scalings: str | Sequence[str] = ("none",),
    warm_starts: str | Sequence[str] = WARM_STARTS,
    cvxpy_inner: str | Sequence[str] = CVXPY_INNER,
    *,
    reg: Registry | None = None,
) -> list[BenchConfig]:
    """Every configuration of the given names, validated (errors name the CLI argument).

    A solver that cannot run here is left out with a warning; ``cvxpy`` runs only in the ``cvxpy``
    tier (once per inner solver), the ``qpsolvers`` tier runs the solvers of :data:`QPSOLVERS_NAMES`.

    Raises
    ------
    InvalidArgument
        Naming ``--solvers``, ``--settings``, ``--tiers``, ``--scaling``, ``--warm-start``
        or ``--cvxpy-inner``.
    """
    reg = reg or registry()
    solver_list = _check_solvers(_split(solvers, "--solvers"), reg)
    settings_list = _choices(settings, "--settings", SETTINGS, "unknown settings profile; ")
    tier_list = _choices(tiers, "--tiers", TIERS, "unknown tier; ")
    scaling_list = _split(scalings, "--scaling")
    for sc in scaling_list:
        scaling_preset(sc, "--scaling")
    warm_list = _choices(warm_starts, "--warm-start", WARM_STARTS, "")
    inner_list = [s.upper() for s in _split(cvxpy_inner, "--cvxpy-inner")]
    if "cvxpy" in tier_list and "cvxpy" in solver_list:
        _check_cvxpy_inner(inner_list)
    qps_available = _qpsolvers_available() if "qpsolvers" in tier_list else []

    out: list[BenchConfig] = []
    for tier in tier_list:
        for solver in solver_list:
            ws_list = warm_list if (tier in ("native", "cvxpy") and solver in WARM_STARTABLE) else ["n/a"]
            for inner in _tier_inners(tier, solver, inner_list, qps_available):
                for prof in settings_list:
                    for ws in ws_list:
                        for sc in scaling_list:
                            out.append(BenchConfig(tier, solver, prof, ws, sc, inner))
    return out
