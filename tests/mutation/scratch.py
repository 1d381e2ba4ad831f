"""From-scratch faults: a user's own method, system and spec on the public APIs, one fault each, with twins.

Nothing here subclasses a built-in: :class:`ScratchPTZCBF` is the PT-ZCBF QP (28) written on
``ptzcbf_bench.Method`` alone (as ``examples/own_method.py``), declaring its rows with the public
vocabulary (``ptzcbf_bench.CBF``, ``CLF``, ``input_rows``, ``prescribed_time``, ``Extra``), so
``qp_encodes_conditions`` audits it with no lineage. :class:`ScratchCar` and :func:`car_spec` are
a user's 1-D car with drag and a wall (``ptzcbf_bench.ControlAffineSystem``, ``Spec``), for the
faults in the model rather than in the method.

Each fault is a class attribute (the twin is the same code with the neutral value):

=====================  ====================================================  ==============
class                  fault                                                 neutral value
=====================  ====================================================  ==============
``ScratchLagged``      the QP at ``t`` built for ``t - dt`` (one step late)    ``LAG = 0``
``ScratchGainCut``     the gain ``T/(T - t)`` missing from ``0.8 T`` to ``T``  ``CUT = None``
``ScratchLoose``       the input rows' ``b_u`` 10 % larger (loosened)          ``LOOSEN = 1``
``ScratchCapped``      an undeclared row ``u <= 0.9 u_max``                    declared (``Extra``)
``ScratchCar``         ``dynamics`` integrates with a mass 10 % off ``g``'s    ``MASS_ERROR = 1``
``car_spec``           ``grad h_s`` forgets the headway ``tau``                ``grad_fault = False``
``PostProcessing``     a controller that clips the QP's ``u`` to 0.9 ``u_max`` ``CLIP = None``
=====================  ====================================================  ==============
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench import (
    CBF,
    CLF,
    ControlAffineSystem,
    Extra,
    InputSet,
    Method,
    QPController,
    Scenario,
    SetFunction,
    Spec,
    input_rows,
    prescribed_time,
)
from ptzcbf_bench.model.scenario import InitialSet

__all__ = [
    "CAR",
    "CAR_GRAD",
    "CAR_PLANT",
    "PostProcessing",
    "ScratchCapped",
    "ScratchCappedTwin",
    "ScratchCar",
    "ScratchCarTwin",
    "ScratchGainCut",
    "ScratchGainCutTwin",
    "ScratchLagged",
    "ScratchLaggedTwin",
    "ScratchLoose",
    "ScratchLooseTwin",
    "ScratchPTZCBF",
    "car_spec",
]


class ScratchPTZCBF(Method):
    """PT-ZCBF (28) from scratch: ``z = (u, delta1, delta2)``; rows: the input box, ``stability``, ``safety``.

    The fault attributes default to their neutral values, so this class is every twin's code path.
    """

    name: ClassVar[str] = "scratch_pt_zcbf"
    defaults: ClassVar[dict[str, Any]] = {
        "gamma1": 1000.0,
        "gamma2": 1000.0,
        "w_u": 1.0,
        "w1": 100.0,
        "w2": 400.0,
        "gain_cap": 1e4,
    }
    LAG: ClassVar[float] = 0.0
    CUT: ClassVar[float | None] = None
    LOOSEN: ClassVar[float] = 1.0
    CAP: ClassVar[float | None] = None
    DECLARE_CAP: ClassVar[bool] = False

    def _var_names(self) -> tuple[str, ...]:
        return (*self.system.input_names, "delta1", "delta2")

    def _row_names(self) -> tuple[str, ...]:
        rows = (*self.spec.inputs.row_names, "stability", "safety")
        return (*rows, "cap") if self.CAP is not None else rows

    def cost_matrix(self) -> Any:
        p, m = self.params, self.system.m
        return np.diag([*np.broadcast_to(np.asarray(p["w_u"], dtype=float), (m,)), p["w1"], p["w2"]])

    def row_meanings(self) -> dict[str, Any]:
        """What the rows mean: the user's declaration, written from the paper, not from ``_build``."""
        p, T = self.params, self.spec.T
        rows: dict[str, Any] = {
            **input_rows(self.spec),
            "stability": CLF("h_g", rate=prescribed_time(p["gamma1"], T, p["gain_cap"], p["gamma2"]), slack="delta1",
                             reference="my (28c)/(28d)"),
            "safety": CBF("h_s", gain_variable="delta2", reference="my (28e)"),
        }  # fmt: skip
        if self.CAP is not None and self.DECLARE_CAP:
            rows["cap"] = Extra(f"comfort: |u| <= {self.CAP:g} u_max")
        return rows

    def _build(self, x: Any, t: Any) -> tuple[Any, Any, Any]:
        p, m, T = self.params, self.system.m, self.spec.T
        t = t - self.LAG
        A_u, b_u = self.spec.inputs.A_u, self.spec.inputs.b_u * self.LOOSEN
        k = A_u.shape[0]
        extra = 1 if self.CAP is not None else 0
        lead = np.shape(x)[:-1]
        f, g = self.system.f(x), self.system.g(x)
        goal, safe = self.spec.goal, self.spec.safe
        dhg, dhs = goal.grad(x), safe.grad(x)
        hg, hs = goal.value(x), safe.value(x)
        lf_g, lf_s = np.einsum("...i,...i->...", dhg, f), np.einsum("...i,...i->...", dhs, f)
        lg_g, lg_s = np.einsum("...i,...ij->...j", dhg, g), np.einsum("...i,...ij->...j", dhs, g)
        before = t < T
        gain = np.minimum(T / np.where(before, T - t, 1.0), p["gain_cap"])
        if self.CUT is not None:
            gain = np.where(t >= self.CUT * T, 1.0, gain)
        rate = np.where(before, p["gamma1"] * gain, p["gamma2"])
        A = np.zeros((*lead, k + 2 + extra, m + 2))
        b = np.zeros((*lead, k + 2 + extra))
        A[..., :k, :m] = A_u
        b[..., :k] = b_u
        A[..., k, :m] = lg_g
        A[..., k, m] = -1.0
        b[..., k] = -lf_g - rate * hg
        A[..., k + 1, :m] = lg_s
        A[..., k + 1, m + 1] = hs
        b[..., k + 1] = -lf_s
        if self.CAP is not None:
            A[..., k + 2, :m] = A_u[0]
            b[..., k + 2] = self.CAP * b_u[0]
        return np.zeros((*lead, m + 2)), A, b


class ScratchLagged(ScratchPTZCBF):
    """Fault: the QP at ``t_k`` is built for ``t_k - dt`` (dt = the seed's 0.01 s)."""

    name: ClassVar[str] = "scratch_lagged"
    LAG: ClassVar[float] = 0.01


class ScratchLaggedTwin(ScratchLagged):
    name: ClassVar[str] = "scratch_lagged_twin"
    LAG: ClassVar[float] = 0.0


class ScratchGainCut(ScratchPTZCBF):
    """Fault: from ``0.8 T`` on (until ``T``) the prescribed-time gain ``T/(T - t)`` is 1 (forgotten)."""

    name: ClassVar[str] = "scratch_gain_cut"
    CUT: ClassVar[float | None] = 0.8


class ScratchGainCutTwin(ScratchGainCut):
    name: ClassVar[str] = "scratch_gain_cut_twin"
    CUT: ClassVar[float | None] = None


class ScratchLoose(ScratchPTZCBF):
    """Fault: the input rows' right-hand sides 10 % larger than ``U``'s (``b_u`` scaled by 1.1)."""

    name: ClassVar[str] = "scratch_loose"
    LOOSEN: ClassVar[float] = 1.1


class ScratchLooseTwin(ScratchLoose):
    name: ClassVar[str] = "scratch_loose_twin"
    LOOSEN: ClassVar[float] = 1.0


class ScratchCapped(ScratchPTZCBF):
    """Fault: an extra row ``u <= 0.9 u_max`` the method does not declare (the claim does not know it)."""

    name: ClassVar[str] = "scratch_capped"
    CAP: ClassVar[float | None] = 0.9


class ScratchCappedTwin(ScratchCapped):
    """The same row, declared as ``Extra`` with its purpose."""

    name: ClassVar[str] = "scratch_capped_twin"
    DECLARE_CAP: ClassVar[bool] = True


# -- the model: a user's car, its spec, its scenarios -------------------------------------------
class ScratchCar(ControlAffineSystem):
    """Fault: ``dynamics`` integrates ``v' = (u - c v) / (1.1 M)``, while ``g`` (what the method sees) has ``1/M``.

    ``x = (p, v)`` (m, m/s), ``u`` (N): ``f = (v, -c v / M)``, ``g = (0, 1/M)``.
    """

    name: ClassVar[str] = "scratch_car_plant"
    state_names: ClassVar[tuple[str, ...]] = ("p", "v")
    input_names: ClassVar[tuple[str, ...]] = ("u",)
    default_params: ClassVar[dict[str, float]] = {"M": 2.0, "c": 0.4}
    MASS_ERROR: ClassVar[float] = 1.1

    def f(self, x: Any) -> Any:
        out = np.zeros(np.shape(x))
        out[..., 0] = x[..., 1]
        out[..., 1] = -self.params["c"] * x[..., 1] / self.params["M"]
        return out

    def g(self, x: Any) -> Any:
        out = np.zeros((*np.shape(x), 1))
        out[..., 1, 0] = 1.0 / self.params["M"]
        return out

    def dynamics(self, x: Any, u: Any) -> Any:
        """The plant, written out (a user's "faster equivalent" of ``f + g u``)."""
        M = self.params["M"] * self.MASS_ERROR
        out = np.zeros(np.shape(x))
        out[..., 0] = x[..., 1]
        out[..., 1] = (np.asarray(u)[..., 0] - self.params["c"] * x[..., 1]) / M
        return out


class ScratchCarTwin(ScratchCar):
    name: ClassVar[str] = "scratch_car"
    MASS_ERROR: ClassVar[float] = 1.0


def car_spec(p_wall: float, tau: float, v_d: float, u_max: float, T: float, grad_fault: bool = False) -> Spec:
    """``h_s = p + tau v - p_wall``, ``h_g = (v - v_d)^2 - 0.01``, ``|u| <= u_max``.

    ``grad_fault``: ``grad h_s`` returns ``(1, 1)``, the headway ``tau`` forgotten (the fault).
    """

    def hs(x: Any) -> Any:
        return x[..., 0] + tau * x[..., 1] - p_wall

    def hs_grad(x: Any) -> Any:
        out = np.zeros(np.shape(x))
        out[..., 0] = 1.0
        out[..., 1] = 1.0 if grad_fault else tau
        return out

    def hg(x: Any) -> Any:
        return (x[..., 1] - v_d) ** 2 - 0.01

    def hg_grad(x: Any) -> Any:
        out = np.zeros(np.shape(x))
        out[..., 1] = 2.0 * (x[..., 1] - v_d)
        return out

    inputs = InputSet.box([-u_max], [u_max], ("u",))
    return Spec(SetFunction("h_g", hg, hg_grad), SetFunction("h_s", hs, hs_grad), inputs, T, {"u_max": u_max})


def _factory(system_cls: type[ScratchCar], grad_fault: bool) -> Any:
    def factory(p: dict[str, Any]) -> dict[str, Any]:
        system = system_cls(M=float(p["M"]), c=float(p["c"]))
        spec = car_spec(float(p["p_wall"]), float(p["tau"]), float(p["v_d"]), float(p["u_max"]), float(p["T"]),
                        grad_fault)  # fmt: skip
        return {
            "system": system,
            "spec": spec,
            "x0": np.array([float(p["p0"]), float(p["v0"])]),
            "method_params": {"*": {"gamma1": 1.0, "gamma2": 1.0, "w1": 10.0, "w2": 10.0}},
        }

    return factory


def _scenario(name: str, system_cls: type[ScratchCar], grad_fault: bool = False) -> Scenario:
    return Scenario(
        name=name,
        description="A user's car with drag approaching a wall (from scratch, for the model faults).",
        system=system_cls.name,
        defaults={"M": 2.0, "c": 0.4, "p_wall": 50.0, "tau": 2.0, "v_d": 2.0, "u_max": 6.0, "T": 4.0,
                  "p0": 0.0, "v0": 0.5, "dt": 0.01, "horizon": 20.0},
        factory=_factory(system_cls, grad_fault),
        initial_set=InitialSet(box={"p": (0.0, 20.0), "v": (0.0, 4.0)}),
        validity={"p": (-np.inf, 50.0)},
    )  # fmt: skip


CAR = _scenario("scratch_car", ScratchCarTwin)
"""The twin scenario: the car whose plant is its model and whose spec's gradients are right."""
CAR_PLANT = _scenario("scratch_car_plant", ScratchCar)
"""Fault: the plant's mass 10 % off the model's."""
CAR_GRAD = _scenario("scratch_car_grad", ScratchCarTwin, grad_fault=True)
"""Fault: the spec's ``grad h_s`` without ``tau``."""


class PostProcessing(QPController):
    """A user's controller that clips the QP's input to ``CLIP * u_max`` (fault); ``CLIP = None``: the twin."""

    CLIP: ClassVar[float | None] = 0.9

    def __call__(self, x: Any, k: int, t: float) -> tuple[Any, dict[str, Any]]:
        u, rec = super().__call__(x, k, t)
        if self.CLIP is not None:
            cap = self.CLIP * self.method.spec.inputs.upper
            u = np.clip(u, -cap, cap)
        return u, rec
