"""Method mutants: the built-in PT-ZCBF QP (28) with ONE seeded fault each, and a correct twin of each.

Written as a third party writes a method plugin: subclass the public built-in
:class:`~ptzcbf_bench.methods.pt_zcbf.PTZCBF` (so the scenario's ``pt_zcbf`` parameters —
``s_bar``, gains, weights — still apply, through :func:`ptzcbf_bench.model.scenario.method_lineage`),
edit the QP in ``_build`` using only public names (``row_names``, ``spec``, ``system``,
:func:`ptzcbf_bench.lie_derivatives`), and give the class its own registry ``name``.

Each fault is a class attribute, so the twin is the *same code path* with the fault set to its
neutral value (``DROP = False``, ``SIGN = 1.0``, ``LF_SCALE = 1.0``, ``TIME_SHIFT = 0.0``,
``LG_SCALE = 1.0``): the
twin's QP is bit-identical to the built-in's, which is what ``tests/test_mutation.py`` holds it to.
``_build`` works on states with leading batch axes (``x`` (..., n), ``t`` (...)), like every method.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench import lie_derivatives
from ptzcbf_bench.methods.pt_zcbf import PTZCBF

__all__ = [
    "DoubledLgSafety",
    "DoubledLgSafetyTwin",
    "DroppedInputRow",
    "DroppedInputRowTwin",
    "DroppedSafetyRow",
    "DroppedSafetyRowTwin",
    "DroppedStabilityRow",
    "DroppedStabilityRowTwin",
    "FlippedSafetyRow",
    "FlippedSafetyRowTwin",
    "HalvedLieDerivative",
    "HalvedLieDerivativeTwin",
    "InfeasibleBand",
    "InfeasibleBandTwin",
    "LocalSafetyDrop",
    "LocalSafetyDropTwin",
    "TimeLaggedOneStep",
    "TimeLaggedOneStepTwin",
    "TimeOffByOneStep",
    "TimeOffByOneStepTwin",
]

Arrays = tuple[Any, Any, Any]


class DroppedSafetyRow(PTZCBF):
    """Fault: the safety row (28e) is switched off everywhere (``b = +inf``): no CBF at all."""

    name: ClassVar[str] = "mut_safety_dropped"
    DROP: ClassVar[bool] = True

    def _build(self, x: Any, t: Any) -> Arrays:
        q, A, b = super()._build(x, t)
        if self.DROP:
            b[..., self.row_names.index("safety")] = np.inf
        return q, A, b


class DroppedSafetyRowTwin(DroppedSafetyRow):
    name: ClassVar[str] = "twin_safety_dropped"
    DROP: ClassVar[bool] = False


class FlippedSafetyRow(PTZCBF):
    """Fault: the safety row's inequality is reversed (``>=``), the ``h >= 0 is safe`` convention mixed in.

    ``L_f h_s + L_g h_s u + delta2 h_s >= 0``, i.e. both sides of (28e) multiplied by -1.
    """

    name: ClassVar[str] = "mut_safety_flipped"
    SIGN: ClassVar[float] = -1.0

    def _build(self, x: Any, t: Any) -> Arrays:
        q, A, b = super()._build(x, t)
        rh = self.row_names.index("safety")
        A[..., rh, :] *= self.SIGN
        b[..., rh] *= self.SIGN
        return q, A, b


class FlippedSafetyRowTwin(FlippedSafetyRow):
    name: ClassVar[str] = "twin_safety_flipped"
    SIGN: ClassVar[float] = 1.0


class HalvedLieDerivative(PTZCBF):
    """Fault: the safety row's drift term uses ``0.5 L_f h_s`` (a wrong Lie derivative).

    The row's right-hand side is recomputed from the public :func:`ptzcbf_bench.lie_derivatives`
    (the same arithmetic as the built-in), scaled by ``LF_SCALE``.
    """

    name: ClassVar[str] = "mut_lie_halved"
    LF_SCALE: ClassVar[float] = 0.5

    def _build(self, x: Any, t: Any) -> Arrays:
        q, A, b = super()._build(x, t)
        _h, lf_s, _lg = lie_derivatives(self.system, self.spec.safe, x)
        b[..., self.row_names.index("safety")] = -(self.LF_SCALE * lf_s)
        return q, A, b


class HalvedLieDerivativeTwin(HalvedLieDerivative):
    name: ClassVar[str] = "twin_lie_halved"
    LF_SCALE: ClassVar[float] = 1.0


class TimeOffByOneStep(PTZCBF):
    """Fault: the QP at ``t_k`` is built for ``t_k + dt`` (an off-by-one step index; dt = the seed's 0.01 s).

    Only the time-varying stability row changes: its gain ``T/(T - t)`` is one step ahead and
    the switch from (28c) to (28d) happens one step before ``T``.
    """

    name: ClassVar[str] = "mut_time_shifted"
    TIME_SHIFT: ClassVar[float] = 0.01

    def _build(self, x: Any, t: Any) -> Arrays:
        return super()._build(x, t + self.TIME_SHIFT)


class TimeOffByOneStepTwin(TimeOffByOneStep):
    name: ClassVar[str] = "twin_time_shifted"
    TIME_SHIFT: ClassVar[float] = 0.0


class TimeLaggedOneStep(PTZCBF):
    """Fault: the QP at ``t_k`` is built for ``t_k - dt`` (the step index one behind; dt = the seed's 0.01 s).

    The mirror of :class:`TimeOffByOneStep`: the gain ``T/(T - t)`` lags one step, and on
    ``[T, T + dt)`` the row still carries the (capped) prescribed-time gain instead of ``gamma2``.
    """

    name: ClassVar[str] = "mut_time_lagged"
    TIME_SHIFT: ClassVar[float] = -0.01

    def _build(self, x: Any, t: Any) -> Arrays:
        return super()._build(x, t + self.TIME_SHIFT)


class TimeLaggedOneStepTwin(TimeLaggedOneStep):
    name: ClassVar[str] = "twin_time_lagged"
    TIME_SHIFT: ClassVar[float] = 0.0


class LocalSafetyDrop(PTZCBF):
    """Fault: the safety row is switched off only while the gap ``D`` is in ``[D_LO, D_HI]`` (m).

    A local fault: correct everywhere else. The band, 25-30 m, is the seed runs' following
    distance (the leader at 10 m/s, h_s = 1.82 v_f - D between -9 and -3 m there): chosen
    before looking at any verdict, as a fault the scenario's own runs pass through.
    """

    name: ClassVar[str] = "mut_safety_local"
    D_LO: ClassVar[float] = 25.0
    D_HI: ClassVar[float] = 30.0
    DROP: ClassVar[bool] = True

    def _build(self, x: Any, t: Any) -> Arrays:
        q, A, b = super()._build(x, t)
        gap = x[..., self.system.state_names.index("D")]
        in_band = (gap >= self.D_LO) & (gap <= self.D_HI)
        rh = self.row_names.index("safety")
        b[..., rh] = np.where(in_band & self.DROP, np.inf, b[..., rh])
        return q, A, b


class LocalSafetyDropTwin(LocalSafetyDrop):
    name: ClassVar[str] = "twin_safety_local"
    DROP: ClassVar[bool] = False


class DroppedInputRow(PTZCBF):
    """Fault: the input row ``input_upper`` (28b, ``u <= u_max``) is switched off: nothing bounds the throttle."""

    name: ClassVar[str] = "mut_input_dropped"
    DROP: ClassVar[bool] = True

    def _build(self, x: Any, t: Any) -> Arrays:
        q, A, b = super()._build(x, t)
        if self.DROP:
            b[..., self.row_names.index("input_upper")] = np.inf
        return q, A, b


class DroppedInputRowTwin(DroppedInputRow):
    name: ClassVar[str] = "twin_input_dropped"
    DROP: ClassVar[bool] = False


class DoubledLgSafety(PTZCBF):
    """Fault: the safety row's input coefficients are ``LG_SCALE L_g h_s`` (a wrong ``L_g h_s``, e.g. a unit slip).

    ``2 L_g h_s u <= -L_f h_s - delta2 h_s`` lets ``dh_s/dt`` reach ``L_f h_s / 2 > 0`` on ``h_s = 0``
    while closing in.
    """

    name: ClassVar[str] = "mut_lg_doubled"
    LG_SCALE: ClassVar[float] = 2.0

    def _build(self, x: Any, t: Any) -> Arrays:
        q, A, b = super()._build(x, t)
        A[..., self.row_names.index("safety"), : self.system.m] *= self.LG_SCALE
        return q, A, b


class DoubledLgSafetyTwin(DoubledLgSafety):
    name: ClassVar[str] = "twin_lg_doubled"
    LG_SCALE: ClassVar[float] = 1.0


class InfeasibleBand(PTZCBF):
    """Fault: ``input_upper`` is set below ``input_lower`` while ``v_f`` is in ``[V_LO, V_HI]`` (m/s): no input there.

    A method with an infeasible band of its own, away from the built-in's h_s = 0 infeasibility:
    a wrong lookup in a speed-scheduled bound. The band, 20-21 m/s, is crossed by every seed run
    (from v_f(0) >= 14 down to the leader's 10 m/s or up to v_d); chosen before any verdict was seen.
    """

    name: ClassVar[str] = "mut_infeasible_band"
    V_LO: ClassVar[float] = 20.0
    V_HI: ClassVar[float] = 21.0
    DROP: ClassVar[bool] = True

    def _build(self, x: Any, t: Any) -> Arrays:
        q, A, b = super()._build(x, t)
        v = x[..., self.system.state_names.index("v_f")]
        band = (v >= self.V_LO) & (v <= self.V_HI) & self.DROP
        up, lo = self.row_names.index("input_upper"), self.row_names.index("input_lower")
        b[..., up] = np.where(band, -b[..., lo] - 1.0, b[..., up])
        return q, A, b


class InfeasibleBandTwin(InfeasibleBand):
    name: ClassVar[str] = "twin_infeasible_band"
    DROP: ClassVar[bool] = False


class DroppedStabilityRow(PTZCBF):
    """Fault: the stability row (28c/28d) is switched off everywhere (``b = +inf``): nothing drives ``h_g`` down.

    PT-ZCBF's own switch drops this row while ``h_s > s_bar``; the fault drops it always, so a
    check that excuses every switched-off row would never judge it.
    """

    name: ClassVar[str] = "mut_stability_dropped"
    DROP: ClassVar[bool] = True

    def _build(self, x: Any, t: Any) -> Arrays:
        q, A, b = super()._build(x, t)
        if self.DROP:
            b[..., self.row_names.index("stability")] = np.inf
        return q, A, b


class DroppedStabilityRowTwin(DroppedStabilityRow):
    name: ClassVar[str] = "twin_stability_dropped"
    DROP: ClassVar[bool] = False
