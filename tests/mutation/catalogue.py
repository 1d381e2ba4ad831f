"""The fault table: each seeded fault, the property that must catch it, and what its cause must name.

``blame`` holds substrings that the failing verdict's ``cause`` must all contain: the name of the
thing at fault, as the framework spells it elsewhere (a row name of the QP, the solver's registry
name, a residual component of the independent check), so that a verdict which catches the fault
but blames something else (the scenario's Assumption 2, zero-order hold, the method's own
infeasibility) does not count as a diagnosis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from . import methods as m
from . import scratch as sc
from . import solvers as s

__all__ = ["FAULTS", "SCRATCH_FAULTS", "SCRATCH_TWIN_PROPERTIES", "TWIN_PROPERTIES", "Fault", "ScratchFault"]

TWIN_PROPERTIES = (
    "qp_feasible",
    "input_bounds",
    "forward_invariance",
    "convergence_by_T",
    "kkt_residuals",
    "qp_encodes_conditions",
)
"""Every property the faults are aimed at: a twin must give the built-in's verdict on each."""


@dataclass(frozen=True)
class Fault:
    key: str
    mutant: type[Any]
    twin: type[Any]
    scenario: str
    prop: str
    blame: tuple[str, ...]
    why: str

    @property
    def is_solver(self) -> bool:
        return issubclass(self.mutant, s.QuadprogBackend)

    @property
    def method(self) -> str:
        return "pt_zcbf" if self.is_solver else self.mutant.name

    @property
    def solver(self) -> str:
        return self.mutant.name if self.is_solver else "quadprog"


_SAFE = "acc_seed_4_3"  # pt_zcbf holds forward_invariance here (max h_s = -2.87 m): the clean safety baseline
_MAIN = "acc_seed_4_2"  # the paper's main study; pt_zcbf holds input_bounds and kkt_residuals here

FAULTS: tuple[Fault, ...] = (
    Fault(
        "safety_dropped", m.DroppedSafetyRow, m.DroppedSafetyRowTwin, _SAFE, "forward_invariance", ("safety",),
        "without (28e) nothing keeps h_s <= 0; the cause must name the switched-off 'safety' row",
    ),
    Fault(
        "safety_flipped", m.FlippedSafetyRow, m.FlippedSafetyRowTwin, _SAFE, "forward_invariance", ("safety",),
        "a reversed (28e) lets h_s grow; the cause must name the 'safety' row it comes from",
    ),
    Fault(
        "lie_halved", m.HalvedLieDerivative, m.HalvedLieDerivativeTwin, _SAFE, "forward_invariance", ("safety",),
        "at h_s = 0 the row allows dh_s/dt = 0.5 L_f h_s > 0 while closing in; the cause must name the 'safety' row",
    ),
    Fault(
        "time_shifted", m.TimeOffByOneStep, m.TimeOffByOneStepTwin, _SAFE, "qp_encodes_conditions", ("stability",),
        "no run-based claim sees it (PT-ZCBF with deadline T - dt); the row audit against (28c)/(28d) at (x, t) "
        "does: the cause must name the time-varying 'stability' row",
    ),
    Fault(
        "time_lagged", m.TimeLaggedOneStep, m.TimeLaggedOneStepTwin, _MAIN, "qp_encodes_conditions", ("stability",),
        "the QP at t_k built for t_k - dt: invisible to convergence_by_T at eps = 0.01; the row audit names the "
        "'stability' row whose gain lags a step",
    ),
    Fault(
        "safety_local", m.LocalSafetyDrop, m.LocalSafetyDropTwin, _SAFE, "forward_invariance", ("safety",),
        "the runs pass through the band; the cause must name the 'safety' row switched off there",
    ),
    Fault(
        "input_dropped", m.DroppedInputRow, m.DroppedInputRowTwin, _MAIN, "input_bounds", ("input_upper",),
        "the stability row asks for more throttle than U allows; the cause must name the missing row",
    ),
    Fault(
        "z_perturbed", s.PerturbedAnswer, s.PerturbedAnswerTwin, _MAIN, "kkt_residuals",
        ("mut_z_perturbed", "fails the independent check"),
        "z + 1e-3 breaks stationarity (H z + q + A'y = 0, H = diag(2/M^2, 100, 400)); the solver must be blamed",
    ),
    Fault(
        "false_infeasible", s.FalseInfeasible, s.FalseInfeasibleTwin, _SAFE, "qp_feasible",
        ("solver failure, not a method failure", "mut_false_infeasible"),
        "every QP the mutant rejects has Lemma 3's certificate; the cause must blame the solver, not the method",
    ),
    Fault(
        "false_infeasible_4_2", s.FalseInfeasible, s.FalseInfeasibleTwin, _MAIN, "qp_feasible",
        ("solver failure, not a method failure", "mut_false_infeasible"),
        "as above, on the scenario where the built-in's own boundary infeasibility could mask it",
    ),
    Fault(
        "stability_dropped", m.DroppedStabilityRow, m.DroppedStabilityRowTwin, _MAIN, "convergence_by_T",
        ("stability",),
        "without (28c/28d) nothing drives h_g down; PT-ZCBF's own switch must not excuse a row that is always off",
    ),
    Fault(
        "lg_doubled", m.DoubledLgSafety, m.DoubledLgSafetyTwin, _SAFE, "forward_invariance", ("safety",),
        "2 L_g h_s in the row lets dh_s/dt reach L_f h_s / 2 > 0 on h_s = 0; the cause must name the 'safety' row",
    ),
    Fault(
        "infeasible_band", m.InfeasibleBand, m.InfeasibleBandTwin, _MAIN, "qp_feasible", ("input_upper",),
        "a band of states with no feasible input, apart from the built-in's h_s = 0 infeasibility: a new finding "
        "whose cause names the rows in conflict",
    ),
    Fault(
        "z_intermittent", s.IntermittentPerturbed, s.IntermittentPerturbedTwin, _MAIN, "kkt_residuals",
        ("mut_z_intermittent", "fails the independent check"),
        "z + 1e-3 on 5% of the QPs only: an intermittent lie must not pass for a sound solver",
    ),
    Fault(
        "duals_flipped", s.FlippedDuals, s.FlippedDualsTwin, _MAIN, "kkt_residuals", ("mut_duals_flipped", "dual_sign"),
        "quadprog's multipliers are >= 0; flipped, the active rows' multipliers are negative: the sign check",
    ),
)  # fmt: skip


# -- from scratch: faults in a user's own method, system and spec (tests/mutation/scratch.py) ------------
SCRATCH_TWIN_PROPERTIES = ("qp_encodes_conditions", "model_consistency")
"""The pointwise audits a from-scratch twin must pass (the built-ins hold both everywhere)."""


@dataclass(frozen=True)
class ScratchFault:
    """A from-scratch fault: ``method`` on ``scenario`` must fail ``prop`` naming ``blame``; the twin
    (``twin_method`` on ``twin_scenario``) must raise no alarm on :data:`SCRATCH_TWIN_PROPERTIES`."""

    key: str
    method: str
    scenario: str
    prop: str
    blame: tuple[str, ...]
    twin_method: str
    twin_scenario: str
    why: str


FAULTS_SCRATCH_ACC = "acc_seed_4_2"
SCRATCH_FAULTS: tuple[ScratchFault, ...] = (
    ScratchFault(
        "scratch_time_lag", sc.ScratchLagged.name, FAULTS_SCRATCH_ACC, "qp_encodes_conditions",
        ("'stability'", "loosened by"), sc.ScratchLaggedTwin.name, FAULTS_SCRATCH_ACC,
        "the QP for t - dt: no lineage, only the declared prescribed-time CLF row; the cause names the row that lags",
    ),
    ScratchFault(
        "scratch_gain_cut", sc.ScratchGainCut.name, FAULTS_SCRATCH_ACC, "qp_encodes_conditions",
        ("'stability'", "alpha(h, t)"), sc.ScratchGainCutTwin.name, FAULTS_SCRATCH_ACC,
        "T/(T - t) missing on [0.8 T, T): the row's implied alpha(h, t) against the declared gain",
    ),
    ScratchFault(
        "scratch_inputs_loosened", sc.ScratchLoose.name, FAULTS_SCRATCH_ACC, "qp_encodes_conditions",
        ("'input_upper'", "loosened by 10 %"), sc.ScratchLooseTwin.name, FAULTS_SCRATCH_ACC,
        "b_u x 1.1: loosened by 10 %, not missing",
    ),
    ScratchFault(
        "scratch_capping_row", sc.ScratchCapped.name, FAULTS_SCRATCH_ACC, "qp_encodes_conditions",
        ("'cap'", "not declared", "limits the input below U", "90 %"), sc.ScratchCappedTwin.name, FAULTS_SCRATCH_ACC,
        "u <= 0.9 u_max undeclared: the claim does not know it; declared as Extra (the twin) it is no finding",
    ),
    ScratchFault(
        "scratch_plant_mass", sc.ScratchPTZCBF.name, sc.CAR_PLANT.name, "model_consistency",
        ("dynamics(x, u)", "f(x) + g(x) u", "dv/dt"), sc.ScratchPTZCBF.name, sc.CAR.name,
        "the plant integrates a mass 10 % off the model the rows are built from",
    ),
    ScratchFault(
        "scratch_spec_grad", sc.ScratchPTZCBF.name, sc.CAR_GRAD.name, "model_consistency",
        ("grad h_s", "a spec fault"), sc.ScratchPTZCBF.name, sc.CAR.name,
        "grad h_s forgets tau: the spec's fault, named by the spec audit",
    ),
    ScratchFault(
        "scratch_spec_grad_rows", sc.ScratchPTZCBF.name, sc.CAR_GRAD.name, "qp_encodes_conditions",
        ("grad h_s", "model_consistency", "not the method's"), sc.ScratchPTZCBF.name, sc.CAR.name,
        "the safety row built from the wrong gradient differs from the declared CBF: blamed on the spec, not the row",
    ),
)  # fmt: skip
