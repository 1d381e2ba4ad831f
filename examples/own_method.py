"""Your own method, written from scratch on the public ``Method`` API, compiled as a built-in is.

``MyPTZCBF`` is the PT-ZCBF QP (28) of the seed paper written the way a user writes it: no built-in
is subclassed or imported, only ``ptzcbf_bench.Method`` and numpy. ``z = (u, delta1, delta2)``, cost
``1/2 z' diag(w_u, w1, w2) z``; rows: the input box, the stability row
``L_g h_g u - delta1 <= -L_f h_g - gamma h_g min(T/(T - t), cap)`` (``gamma2 h_g`` for ``t >= T``) and the
safety row ``L_g h_s u + h_s delta2 <= -L_f h_s``. The time switch is written with ``np.where`` and
``np.minimum``, so the engines trace ``_build`` into a numba kernel and run it on the compiled loop
(solver ``gi``; any other solver runs on the generic loop), exactly as they run the built-in ``pt_zcbf``.

Run: ``python examples/own_method.py`` (prints the engine, the run's worst ``h_s`` and the compiled
loop's time per step). ``tests/test_own_method.py`` checks it against the built-in ``pt_zcbf``, and that
``qp_encodes_conditions`` audits it from its declared rows (``row_meanings``) and catches a one-step lag.
"""

from __future__ import annotations

import time
from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench import CBF, CLF, Method, OffWhile, QPController, input_rows, prescribed_time, registry, run_case

__all__ = ["MyPTZCBF"]


class MyPTZCBF(Method):
    """PT-ZCBF from scratch: ``gamma1``, ``gamma2``, ``w_u``, ``w1``, ``w2``, ``gain_cap``, ``s_bar`` as ``pt_zcbf``.

    ``s_bar`` (the paper's safety priority, Secs. 4.1/4.3): the stability row is off (``b = +inf``)
    while ``h_s > s_bar``; ``None``: never.
    """

    name: ClassVar[str] = "my_pt_zcbf"
    defaults: ClassVar[dict[str, Any]] = {
        "gamma1": 1000.0,
        "gamma2": 1000.0,
        "w_u": 1.0,
        "w1": 100.0,
        "w2": 400.0,
        "gain_cap": 1e4,
        "s_bar": None,
    }

    def _var_names(self) -> tuple[str, ...]:
        return (*self.system.input_names, "delta1", "delta2")

    def _row_names(self) -> tuple[str, ...]:
        return (*self.spec.inputs.row_names, "stability", "safety")

    def cost_matrix(self) -> Any:
        p, m = self.params, self.system.m
        return np.diag([*np.broadcast_to(np.asarray(p["w_u"], dtype=float), (m,)), p["w1"], p["w2"]])

    def row_meanings(self) -> dict[str, Any]:
        """What each row encodes (data beside ``_build``): ``qp_encodes_conditions`` audits the rows against
        these, rebuilt from ``f``, ``g`` and finite differences of ``h``, with no lineage to any built-in."""
        p, T = self.params, self.spec.T
        return {
            **input_rows(self.spec),
            "stability": CLF(
                "h_g",
                rate=prescribed_time(p["gamma1"], T, p["gain_cap"], p["gamma2"]),
                slack="delta1",
                off_while=None if p["s_bar"] is None else OffWhile("h_s", p["s_bar"], "s_bar"),
            ),
            "safety": CBF("h_s", gain_variable="delta2"),
        }

    def _build(self, x: Any, t: Any) -> tuple[Any, Any, Any]:
        p, m, T = self.params, self.system.m, self.spec.T
        A_u, b_u = self.spec.inputs.A_u, self.spec.inputs.b_u
        k = A_u.shape[0]
        lead = np.shape(x)[:-1]
        f, g = self.system.f(x), self.system.g(x)
        goal, safe = self.spec.goal, self.spec.safe
        dhg, dhs = goal.grad(x), safe.grad(x)
        hg, hs = goal.value(x), safe.value(x)
        lf_g, lf_s = np.einsum("...i,...i->...", dhg, f), np.einsum("...i,...i->...", dhs, f)
        lg_g, lg_s = np.einsum("...i,...ij->...j", dhg, g), np.einsum("...i,...ij->...j", dhs, g)
        before = t < T
        gain = np.minimum(T / np.where(before, T - t, 1.0), p["gain_cap"])
        rate = np.where(before, p["gamma1"] * gain, p["gamma2"])
        A = np.zeros((*lead, k + 2, m + 2))
        b = np.zeros((*lead, k + 2))
        A[..., :k, :m] = A_u
        b[..., :k] = b_u
        A[..., k, :m] = lg_g
        A[..., k, m] = -1.0
        b[..., k] = -lf_g - rate * hg
        A[..., k + 1, :m] = lg_s
        A[..., k + 1, m + 1] = hs
        b[..., k + 1] = -lf_s
        if p["s_bar"] is not None:
            b[..., k] = np.where(hs > p["s_bar"], np.inf, b[..., k])
        return np.zeros((*lead, m + 2)), A, b


def controller(case: Any, solver: str = "gi", **params: Any) -> QPController:
    """``MyPTZCBF`` on ``case`` with the parameters the scenario gives ``pt_zcbf`` (the seed's ``w_u = 2/M^2``,
    ``s_bar``), overridden by ``params``, and ``solver``."""
    given = case.params_for(registry().method("pt_zcbf"))
    method = MyPTZCBF(
        case.system, case.spec, **{**{k: v for k, v in given.items() if k in MyPTZCBF.defaults}, **params}
    )
    return QPController(method, registry().solver(solver)())


def main() -> None:
    case = registry().scenario("acc_seed_4_2").cases({"v_f0": 30.0})[0]
    for solver in ("gi", "quadprog"):
        tr = run_case(case, "my_pt_zcbf", solver, controller=controller(case, solver))
        print(f"{solver}: engine {tr.meta['engine']}")
        print(f"{solver}: max h_s = {float(np.max(tr.records['h_s'])):.4f} m over {len(tr)} samples")
    best, steps = min(_timed(case) for _ in range(5))  # compiled by the runs above: the loop alone
    print(f"compiled loop: {best * 1e6 / steps:.2f} us/step")


def _timed(case: Any) -> tuple[float, int]:
    ctrl = controller(case, "gi")
    t0 = time.perf_counter()
    tr = run_case(case, "my_pt_zcbf", "gi", controller=ctrl)
    return time.perf_counter() - t0, len(tr)


if __name__ == "__main__":
    main()
