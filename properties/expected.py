"""The reviewed verdict matrix of the property suite (:mod:`ptzcbf_bench.properties.test_suite`).

Every method x scenario x property that ``property_cases()`` yields is listed
here with the verdict measured with the ``ci`` profile and quadprog
(``CI=true pytest properties --ptzcbf-verdicts verdicts.json``)::

    "holds" | "not_applicable" | "fails: <cause>"

A ``fails`` entry carries a one-line cause taken from the verdict (its
counterexample's key quantity). ``convergence_by_T`` judges every method on one footing
(issue 13: after ``T`` where ``h_s <= s_bar``, every row on and the safety row not shaping
``u``), so the ACC slow-down behind the leader is no longer a finding for clf_cbf, ft_cbf or
fxt_clf_cbf either; the ``x0`` in a cause was drawn from the scenario's initial set.
A case that is missing, or listed but no longer registered, fails the suite
(:func:`matrix_problems`); so does a verdict that differs: review the change, then edit
the entry here.

Kept as a Python module (not a data file) so that it ships with the installed
``ptzcbf_bench.properties`` package like ``test_suite.py`` does.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = ["EXPECTED", "NOT_BUILT", "PROPERTIES", "VERDICTS", "expected_verdict", "matrix_problems", "parse_entry"]

VERDICTS = ("holds", "fails", "not_applicable")
"""The verdicts an entry may expect (an ``error`` is never expected)."""

PROPERTIES = (
    "qp_feasible",
    "input_bounds",
    "forward_invariance",
    "convergence_by_T",
    "slack_sign",
    "control_sharing",
    "solution_continuity",
    "kkt_residuals",
    "sampled_data_gap",
    "settling_bound",
    "qp_encodes_conditions",
    "model_consistency",
)
"""The property keys reviewed (a newly registered one is missing from every row until it is reviewed)."""

NOT_BUILT = dict.fromkeys(PROPERTIES, "not_applicable")
"""The row of a method that cannot be built for the scenario's system: every property is ``not_applicable``."""

EXPECTED: dict[tuple[str, str], dict[str, str]] = {
    ("clf_cbf", "acc_ames"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "fails: h_g = 99.71 > 0.01 at t = 20 s, stability row on (never entered)",
        "slack_sign": "not_applicable",
        "control_sharing": "holds",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("clf_cbf", "acc_seed_4_2"): {
        "qp_feasible": "fails: QP infeasible: LP s* = 0.1277 > 0, rows input_lower, cbf conflict (h_s = -0.08)",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "holds",  # one footing: the slow-down behind the leader is safety shaping u
        "slack_sign": "not_applicable",
        "control_sharing": "fails: Assumption 2: min_U dh_s/dt = +0.5019 >= 0 on h_s = 0 (u = -4046.62 at input_lower)",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("clf_cbf", "acc_seed_4_3"): {
        "qp_feasible": "fails: QP infeasible: LP s* = 0.1277 > 0, rows input_lower, cbf conflict (h_s = -0.08)",
        "input_bounds": "holds",
        "forward_invariance": "fails: max_t h_s = +0.104: h_s grew between samples (ZOH) at t = 16.78 s",
        "convergence_by_T": "holds",  # one footing: the slow-down behind the leader is safety shaping u
        "slack_sign": "not_applicable",
        "control_sharing": "fails: Assumption 2: min_U dh_s/dt = +0.1472 >= 0 on h_s = 0 (u = -4046.62 at input_lower)",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    (
        "clf_cbf",
        "double_integrator_obstacle",
    ): NOT_BUILT,  # h_s has relative degree 2, the method's h_s row is first order
    ("clf_cbf", "fig1_single_integrator"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "holds",
        "slack_sign": "not_applicable",
        "control_sharing": "holds",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("clf_cbf", "fig1_unicycle"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "holds",
        "slack_sign": "not_applicable",
        "control_sharing": "holds",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("clf_cbf", "pendulum_angle_limit"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "fails: max_t h_s = +0.000454: ZOH growth at t = 0.12 s (Monte Carlo draw)",
        "convergence_by_T": "holds",
        "slack_sign": "not_applicable",
        "control_sharing": "fails: Assumption 2: min_U dh_s/dt = +0 >= 0 on h_s = 0 (u = 0 inside U)",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "fails: gap 0.002311 > 0.001539: max h_s -0.008476 at dt = 0.01, limit ~ -0.01079",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("ecbf", "acc_ames"): NOT_BUILT,  # h_s has relative degree 1, ecbf needs 2
    ("ecbf", "acc_seed_4_2"): NOT_BUILT,  # h_s has relative degree 1, ecbf needs 2
    ("ecbf", "acc_seed_4_3"): NOT_BUILT,  # h_s has relative degree 1, ecbf needs 2
    ("ecbf", "double_integrator_obstacle"): {
        "qp_feasible": "fails: QP infeasible: LP s* = 0.04463 > 0, rows input_upper:ay, ecbf conflict (h_s = -0.6085)",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "fails: h_g = 0.01771 > 0.01 at t = 10 s, stability row on (entered at t = 11.1 s)",
        "slack_sign": "not_applicable",
        "control_sharing": "fails: Assumption 2: min_U dh_s/dt = +0 >= 0 on h_s = 0 (ax = 0, ay = 0 inside U)",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("ecbf", "fig1_single_integrator"): NOT_BUILT,  # h_s has relative degree 1, ecbf needs 2
    ("ecbf", "fig1_unicycle"): NOT_BUILT,  # h_s has relative degree 1, ecbf needs 2
    ("ecbf", "pendulum_angle_limit"): NOT_BUILT,  # h_s has relative degree 1, ecbf needs 2
    ("ft_cbf", "acc_ames"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "fails: max_t h_s = +0.00253: h_s grew between samples (ZOH) at t = 5.7 s",
        "convergence_by_T": "fails: h_g = 99.74 > 0.01 at t = 20 s, stability row on (never entered)",
        "slack_sign": "not_applicable",
        "control_sharing": "holds",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "fails: gap 0.002526 > 0.001: max h_s +0.002527 at dt = 0.02, limit ~ +8.374e-07",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("ft_cbf", "acc_seed_4_2"): {
        "qp_feasible": "fails: QP infeasible: LP s* = 0.1779 > 0, rows input_lower, cbf conflict (h_s = -0.44)",
        "input_bounds": "holds",
        "forward_invariance": "fails: max_t h_s = +9.81e-05: h_s grew between samples (ZOH) at t = 13.35 s",
        "convergence_by_T": "holds",  # one footing: the slow-down behind the leader is safety shaping u
        "slack_sign": "not_applicable",
        "control_sharing": "fails: Assumption 2: min_U dh_s/dt = +0.1472 >= 0 on h_s = 0 (u = -4046.62 at input_lower)",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("ft_cbf", "acc_seed_4_3"): {
        "qp_feasible": "fails: QP infeasible: LP s* = 0.1285 > 0, rows input_lower, cbf conflict (h_s = -0.26)",
        "input_bounds": "holds",
        "forward_invariance": "fails: max_t h_s = +9.98e-05: h_s grew between samples (ZOH) at t = 11.15 s",
        "convergence_by_T": "holds",  # one footing: the slow-down behind the leader is safety shaping u
        "slack_sign": "not_applicable",
        "control_sharing": "fails: Assumption 2: min_U dh_s/dt = +0.1472 >= 0 on h_s = 0 (u = -4046.62 at input_lower)",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    (
        "ft_cbf",
        "double_integrator_obstacle",
    ): NOT_BUILT,  # h_s has relative degree 2, the method's h_s row is first order
    ("ft_cbf", "fig1_single_integrator"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "holds",
        "slack_sign": "not_applicable",
        "control_sharing": "holds",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("ft_cbf", "fig1_unicycle"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "fails: max_t h_s = +3.2e-05: h_s grew between samples (ZOH) from x0 = (0, 0, -0.5)",
        "convergence_by_T": "holds",
        "slack_sign": "not_applicable",
        "control_sharing": "holds",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("ft_cbf", "pendulum_angle_limit"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "fails: max_t h_s = +0.000874: h_s grew between samples (ZOH) at t = 0.11 s",
        "convergence_by_T": "holds",
        "slack_sign": "not_applicable",
        "control_sharing": "fails: Assumption 2: min_U dh_s/dt = +0 >= 0 on h_s = 0 (u = 0 inside U)",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("fxt_clf_cbf", "acc_ames"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "fails: max_t h_s = +0.0284: h_s grew between samples (ZOH) from x0 = (0, 22, 81)",
        "convergence_by_T": "holds",  # one footing: the cbf row shapes u where h_g stayed > eps
        "slack_sign": "fails: delta1* = 4.736 > 0 with no input bound active",
        "control_sharing": "holds",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "fails: gap 0.009835 > 0.001326: max h_s -0.003324 at dt = 0.02, limit ~ +0.006511",
        "settling_bound": "holds",  # a run from an initial-set x0 has a finite T_bar and meets it
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("fxt_clf_cbf", "acc_seed_4_2"): {
        "qp_feasible": "fails: solver failure: quadprog says primal_infeasible on a QP certified feasible by LP",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "holds",  # one footing: the slow-down behind the leader is safety shaping u
        "slack_sign": "fails: delta1* = 5.865 > 0 with no input bound active",
        "control_sharing": "fails: Assumption 2: min_U dh_s/dt = +0.5019 >= 0 on h_s = 0 (u = -4046.62 at input_lower)",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "fails: gap 20.67 > 0.3637: max h_s -13.42 at dt = 0.01, limit ~ +7.254",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("fxt_clf_cbf", "acc_seed_4_3"): {
        "qp_feasible": "fails: QP infeasible: LP s* = 0.01461 > 0, rows input_lower, cbf conflict (h_s = 0)",
        "input_bounds": "holds",
        "forward_invariance": "fails: max_t h_s = +0.00712: ZOH growth at t = 19.99 s (optimisation search)",
        "convergence_by_T": "holds",  # one footing: the slow-down behind the leader is safety shaping u
        "slack_sign": "fails: delta1* = 5.865 > 0 with no input bound active",
        "control_sharing": "fails: Assumption 2: min_U dh_s/dt = +0.1472 >= 0 on h_s = 0 (u = -4046.62 at input_lower)",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "fails: gap 16.26 > 0.08515: max h_s -14.57 at dt = 0.01, limit ~ +1.683",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    (
        "fxt_clf_cbf",
        "double_integrator_obstacle",
    ): NOT_BUILT,  # h_s has relative degree 2, the method's h_s row is first order
    ("fxt_clf_cbf", "fig1_single_integrator"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "holds",
        "slack_sign": "fails: delta1* = 1.207 > 0 with no input bound active",
        "control_sharing": "holds",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "holds",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("fxt_clf_cbf", "fig1_unicycle"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "holds",
        "slack_sign": "fails: delta1* = 1.254 > 0 while the input saturates (input_upper:omega active)",
        "control_sharing": "holds",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "holds",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("fxt_clf_cbf", "pendulum_angle_limit"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "fails: h_g = 0.01123 > 0.01 at t = 3.22 s, stability row on (entered at t = 2.54 s)",
        "slack_sign": "fails: delta1* = 1.834e-05 > 0 with no input bound active",
        "control_sharing": "fails: Assumption 2: min_U dh_s/dt = +0 >= 0 on h_s = 0 (u = 0 inside U)",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "holds",  # a run from an initial-set x0 has a finite T_bar and meets it
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("pt_zcbf", "acc_ames"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "fails: h_g = 106 > 0.01 at t = 19.68 s, input_upper active (x0 = (0, 16, 80))",
        "slack_sign": "fails: delta1* = 5.759e+05 > 0 while the input saturates (input_upper active)",
        "control_sharing": "holds",
        "solution_continuity": "fails: z* jumps (relative 1) where the stability row switches off at h_s = -10 (s_bar)",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("pt_zcbf", "acc_seed_4_2"): {
        "qp_feasible": "fails: QP infeasible: LP s* = 0.01461 > 0, rows input_lower, safety conflict (h_s = 0)",
        "input_bounds": "holds",
        "forward_invariance": "fails: max_t h_s = +0.313 m: input saturated at t = 11.86 s, no u in U stops it",
        "convergence_by_T": "holds",
        "slack_sign": "fails: delta1* = 4.839e+05 > 0 while the input saturates (input_upper active)",
        "control_sharing": "fails: Assumption 2: min_U dh_s/dt = +0.1472 >= 0 on h_s = 0 (u = -4046.62 at input_lower)",
        "solution_continuity": "fails: z* jumps (relative 1) where the stability row switches off at h_s = -10 (s_bar)",
        "kkt_residuals": "holds",
        "sampled_data_gap": "fails: gap 0.02995 > 0.01513: max h_s +0.3125 at dt = 0.01, limit ~ +0.2826",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("pt_zcbf", "acc_seed_4_3"): {
        "qp_feasible": "fails: QP infeasible: LP s* = 0.01461 > 0, rows input_lower, safety conflict (h_s = 0)",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "holds",
        "slack_sign": "fails: delta1* = 4.839e+05 > 0 while the input saturates (input_upper active)",
        "control_sharing": "fails: Assumption 2: min_U dh_s/dt = +0.1472 >= 0 on h_s = 0 (u = -4046.62 at input_lower)",
        "solution_continuity": "fails: z* jumps (relative 1) where the stability row switches off at h_s = -20 (s_bar)",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    (
        "pt_zcbf",
        "double_integrator_obstacle",
    ): NOT_BUILT,  # h_s has relative degree 2, the method's h_s row is first order
    ("pt_zcbf", "fig1_single_integrator"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "holds",
        "slack_sign": "fails: delta1* = 0.3436 > 0 while the input saturates (input_upper:uy active)",
        "control_sharing": "holds",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("pt_zcbf", "fig1_unicycle"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "holds",
        "slack_sign": "fails: delta1* = 2.53 > 0 while the input saturates (input_upper:v, input_upper:omega active)",
        "control_sharing": "holds",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("pt_zcbf", "pendulum_angle_limit"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "fails: max_t h_s = +0.00116: ZOH growth at t = 0.09 s (Monte Carlo draw)",
        "convergence_by_T": "holds",  # one footing: h_g = 0.0118 at t = 3 s is safety shaping u
        "slack_sign": "fails: delta1* = 5.044e-05 > 0 while the safety row is active",
        "control_sharing": "fails: Assumption 2: min_U dh_s/dt = +0 >= 0 on h_s = 0 (u = 0 inside U)",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "fails: gap 0.00396 > 0.003389: max h_s -0.04383 at dt = 0.01, limit ~ -0.04779",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("segmented", "acc_ames"): NOT_BUILT,  # segmented needs a SegmentedSpec (goal segments with deadlines)
    ("segmented", "acc_seed_4_2"): NOT_BUILT,  # segmented needs a SegmentedSpec (goal segments with deadlines)
    ("segmented", "acc_seed_4_3"): NOT_BUILT,  # segmented needs a SegmentedSpec (goal segments with deadlines)
    (
        "segmented",
        "double_integrator_obstacle",
    ): NOT_BUILT,  # segmented needs a SegmentedSpec (goal segments with deadlines)
    ("segmented", "fig1_single_integrator"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "holds",
        "slack_sign": "fails: delta1* = 0.2921 > 0 while the safety row is active",
        "control_sharing": "holds",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("segmented", "fig1_unicycle"): {
        "qp_feasible": "holds",
        "input_bounds": "holds",
        "forward_invariance": "holds",
        "convergence_by_T": "holds",
        "slack_sign": "fails: delta1* = 0.7536 > 0 while the input saturates (input_lower:omega active)",
        "control_sharing": "holds",
        "solution_continuity": "holds",
        "kkt_residuals": "holds",
        "sampled_data_gap": "holds",
        "settling_bound": "not_applicable",
        "qp_encodes_conditions": "holds",
        "model_consistency": "holds",
    },
    ("segmented", "pendulum_angle_limit"): NOT_BUILT,  # segmented needs a SegmentedSpec (goal segments with deadlines)
}


def parse_entry(entry: str) -> tuple[str, str]:
    """``"fails: cause"`` -> ``("fails", "cause")``; ``"holds"`` -> ``("holds", "")``."""
    verdict, _, cause = entry.partition(":")
    return verdict.strip(), cause.strip()


def expected_verdict(method: str, scenario: str, key: str) -> tuple[str, str] | None:
    """``(verdict, cause)`` reviewed for this case, or None when the matrix does not list it."""
    entry = EXPECTED.get((method, scenario), {}).get(key)
    return None if entry is None else parse_entry(entry)


def matrix_problems(case_ids: Iterable[str]) -> list[str]:
    """What keeps the matrix from listing exactly ``case_ids`` (``method-scenario-property``), well formed."""
    listed = {f"{m}-{s}-{p}": entry for (m, s), row in EXPECTED.items() for p, entry in row.items()}
    ids = set(case_ids)
    problems = [f"not in the matrix: {cid}" for cid in sorted(ids - set(listed))]
    problems += [f"in the matrix but no such case: {cid}" for cid in sorted(set(listed) - ids)]
    for cid, entry in sorted(listed.items()):
        verdict, cause = parse_entry(entry)
        if verdict not in VERDICTS:
            problems.append(f"{cid}: unknown verdict {verdict!r} (expected one of {VERDICTS})")
        elif (verdict == "fails") != bool(cause):
            problems.append(f"{cid}: {entry!r}: a 'fails' needs its cause, other verdicts take none")
    return problems
