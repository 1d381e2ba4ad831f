"""Your own system, spec and scenario, checked like the built-ins: simulate, verify, certify.

A planar robot with linear drag (``x = (p, v)``: ``p' = v``, ``v' = -c v + u``, ``|u| <= u_max``)
approaches a wall at ``p_wall``. Safety is a braking-distance barrier with relative degree 1,
``h_s = p + tau v - p_wall <= 0``; the goal is to cruise at ``v_d``, ``h_g = (v - v_d)^2 - eps``,
by the prescribed time ``T``. Everything is plain numpy on states with leading batch axes
(``x: (..., n)``), which is all ``ptzcbf_bench`` needs: the compiled loop traces this code into
numba kernels and ``certify`` runs it on interval arrays.

Run: ``python examples/own_system.py`` (about a minute on 2 cores, most of it the first numba
compilation). ``tests/test_examples.py`` runs it and checks what it prints.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench import ControlAffineSystem, InputSet, Registry, Scenario, SetFunction, Spec, run_case
from ptzcbf_bench.model.scenario import InitialSet
from ptzcbf_bench.verify.jobs import verify


class DragRobot(ControlAffineSystem):
    """``x = (p, v)`` (m, m/s), ``u`` (m/s^2): ``f = (v, -c v)``, ``g = (0, 1)``."""

    name: ClassVar[str] = "drag_robot"
    state_names: ClassVar[tuple[str, ...]] = ("p", "v")
    input_names: ClassVar[tuple[str, ...]] = ("u",)
    default_params: ClassVar[dict[str, float]] = {"c": 0.2}

    def f(self, x: Any) -> Any:
        x = np.asarray(x)
        out = np.zeros(np.shape(x))
        out[..., 0] = x[..., 1]
        out[..., 1] = -self.params["c"] * x[..., 1]
        return out

    def g(self, x: Any) -> Any:
        out = np.zeros((*np.shape(x), 1))
        out[..., 1, 0] = 1.0
        return out


def robot_spec(p_wall: float, tau: float, v_d: float, u_max: float, T: float) -> Spec:
    """The spec: ``h_s = p + tau v - p_wall`` (m), ``h_g = (v - v_d)^2 - 0.01`` (m^2/s^2), ``|u| <= u_max``."""

    def hs(x: Any) -> Any:
        return x[..., 0] + tau * x[..., 1] - p_wall

    def hs_grad(x: Any) -> Any:
        out = np.zeros(np.shape(x))
        out[..., 0] = 1.0
        out[..., 1] = tau
        return out

    def hg(x: Any) -> Any:
        return (x[..., 1] - v_d) ** 2 - 0.01

    def hg_grad(x: Any) -> Any:
        out = np.zeros(np.shape(x))
        out[..., 1] = 2.0 * (x[..., 1] - v_d)
        return out

    inputs = InputSet.box([-u_max], [u_max], ("u",))
    return Spec(SetFunction("h_g", hg, hg_grad), SetFunction("h_s", hs, hs_grad), inputs, T, {"u_max": u_max})


def factory(p: dict[str, Any]) -> dict[str, Any]:
    """One case from the scenario's parameters: system, spec, initial state and method parameters."""
    system = DragRobot(c=float(p["c"]))
    spec = robot_spec(float(p["p_wall"]), float(p["tau"]), float(p["v_d"]), float(p["u_max"]), float(p["T"]))
    return {
        "system": system,
        "spec": spec,
        "x0": np.array([float(p["p0"]), float(p["v0"])]),
        "method_params": {"pt_zcbf": {"gamma1": 1.0, "gamma2": 1.0, "w1": 10.0, "w2": 10.0, "s_bar": None}},
    }


ROBOT = Scenario(
    name="drag_robot_wall",
    description="A robot with drag cruising at v_d towards a wall; braking-distance barrier.",
    system="drag_robot",
    defaults={"c": 0.2, "p_wall": 50.0, "tau": 2.0, "v_d": 2.0, "u_max": 3.0, "T": 4.0,
              "p0": 0.0, "v0": 0.5, "dt": 0.01, "horizon": 30.0},
    factory=factory,
    initial_set=InitialSet(box={"p": (0.0, 20.0), "v": (0.0, 4.0)}),
    validity={"p": (-np.inf, 50.0)},
)  # fmt: skip


def main() -> None:
    reg = Registry()  # the installed plugins (methods, solvers) plus yours
    reg.register("systems", DragRobot.name, DragRobot)
    reg.register("scenarios", ROBOT.name, ROBOT)
    (case,) = ROBOT.cases()
    traj = run_case(case, "pt_zcbf", "quadprog", reg=reg)
    h_s = np.asarray(case.spec.safe.value(traj.x))
    print(f"simulate: {len(traj.t)} samples, max h_s = {float(h_s.max()):.4g} m, engine: {traj.meta.get('engine')}")
    props = ["qp_feasible", "forward_invariance", "convergence_by_T", "control_sharing"]
    for v in verify(["pt_zcbf"], [ROBOT.name], props, solver="quadprog", settings="ci", reg=reg):
        print(f"verify {v.property}: {v.verdict}" + (f" ({v.cause})" if v.cause else ""))
    # Assumption 2 on a whole box, proved or refuted with interval arithmetic: braking at u_max
    # keeps dh_s/dt < 0 on h_s = 0 only while (1 - tau c) v < tau u_max, i.e. v < 10 m/s here.
    box = {"p": (0.0, 50.0), "v": (0.0, 20.0)}
    cert = reg.get("properties", "control_sharing")("pt_zcbf", ROBOT.name, reg=reg, certify=True, box=box)
    stats = cert.statistics["certify"]
    print(
        f"certify control_sharing on {box}: {cert.verdict}, refuted {stats['refuted_fraction']:.2%}, "
        f"undecided {stats['undecided_fraction']:.2%}, {stats['elapsed_s']:.1f} s"
    )
    lo = min(b[0][1] for b in stats["refuted_boxes"]) if stats["refuted_boxes"] else float("nan")
    print(f"lowest refuted speed: v = {lo:.4f} m/s (analytic edge 10)")


if __name__ == "__main__":
    main()
