"""The fixed-time CLF-CBF QP of Garg, Arabi and Panagou (arXiv:1906.10091; CDC 2019)."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.methods._common import BarrierQP
from ptzcbf_bench.model._validation import FloatArray, finite_float, positive_float
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.rows import CBF, CLF, Row, SlackSign, fixed_time, input_rows
from ptzcbf_bench.model.spec import lie_derivatives

__all__ = ["FxTCLFCBF", "fxt_settling_bound"]


def fxt_settling_bound(mu: float, alpha1: float, alpha2: float, delta1: float = 0.0) -> float:
    """Upper bound ``T_bar`` (s) on the settling time of ``Vdot <= delta1 V - alpha1 V^g1 - alpha2 V^g2``.

    ``g1 = 1 + 1/mu``, ``g2 = 1 - 1/mu``; with ``y = V^(1/mu)``, ``mu ydot <= -alpha1 y^2 + delta1 y - alpha2``,
    so ``T_bar = mu pi / (2 sqrt(alpha1 alpha2))`` at ``delta1 = 0``, else
    ``mu / (alpha1 k1) (pi/2 - atan k2)`` with ``k1 = sqrt(4 alpha1 alpha2 - delta1^2) / (2 alpha1)``,
    ``k2 = -delta1 / sqrt(4 alpha1 alpha2 - delta1^2)``; ``inf`` for ``delta1 >= 2 sqrt(alpha1 alpha2)``.
    """
    if mu <= 1 or alpha1 <= 0 or alpha2 <= 0:
        raise InvalidArgument("mu, alpha1, alpha2", (mu, alpha1, alpha2), "need mu > 1, alpha1 > 0, alpha2 > 0")
    if delta1 == 0.0:
        return mu * math.pi / (2.0 * math.sqrt(alpha1 * alpha2))
    disc = 4.0 * alpha1 * alpha2 - delta1 * delta1
    if delta1 >= 2.0 * math.sqrt(alpha1 * alpha2) or disc <= 0.0:
        return math.inf
    root = math.sqrt(disc)
    k1 = root / (2.0 * alpha1)
    k2 = -delta1 / root
    return mu / (alpha1 * k1) * (math.pi / 2.0 - math.atan(k2))


class FxTCLFCBF(BarrierQP):
    """Fixed-time CLF-CBF QP: ``z = (u, delta1, delta2)``.

    Cost ``1/2 (u - u_ref)' W_u (u - u_ref) + 1/2 p1 delta1^2 + 1/2 p2 delta2^2 + q1 delta1``.
    Rows, by name: the spec's input rows, then

    - ``fxt_clf``: ``L_f V + L_g V u <= delta1 V - alpha1 max(0,V)^g1 - alpha2 max(0,V)^g2``,
      ``V = h_g``, i.e. ``[L_g V, -V, 0] z <= -L_f V - alpha1 max(0,V)^g1 - alpha2 max(0,V)^g2``;
    - ``cbf``: ``L_f h_s + L_g h_s u <= -delta2 h_s``, i.e. ``[L_g h_s, 0, h_s] z <= -L_f h_s``
      (``delta2`` free, as in the paper);
    - ``delta2_nonneg`` (only with ``delta2_nonneg=True``): ``-delta2 <= 0``.

    ``g1 = 1 + 1/mu``, ``g2 = 1 - 1/mu``; ``q1 > 0`` rewards ``delta1 < 0``, shortening :meth:`settling_bound`.

    Parameters
    ----------
    mu : float, default 5
        ``> 1``.
    alpha1, alpha2 : float or None, default None
        Fixed-time gains (> 0); give both, or neither and set ``T_ud``.
    T_ud : float or None, default None
        User-defined settling time (s): ``alpha1 = alpha2 = mu pi / (2 T_ud)``, so
        ``T_bar = T_ud`` at ``delta1 = 0``. ``None`` with no alphas: the spec's ``T``.
    p1, p2 : float, default 1, 1
        Weights of ``delta1`` and ``delta2`` (> 0).
    q1 : float, default 1
        Linear weight of ``delta1`` (>= 0).
    w_u : float or sequence of float, default 1.0
        Diagonal input weights ``W_u`` (> 0).
    u_ref : float, sequence, str or callable, default 0.0
        Reference input (see ``clf_cbf``); the paper's cost has ``u_ref = 0``.
    delta2_nonneg : bool, default False
        Add ``delta2 >= 0``: outside (``h_s > 0``) a free ``delta2 < 0`` lets a run leave further; with
        ``delta2 >= 0`` the row forbids ``hdot_s > 0`` there (and may be infeasible).
    """

    name: ClassVar[str] = "fxt_clf_cbf"
    defaults: ClassVar[dict[str, Any]] = {
        "mu": 5.0,
        "alpha1": None,
        "alpha2": None,
        "T_ud": None,
        "p1": 1.0,
        "p2": 1.0,
        "q1": 1.0,
        "w_u": 1.0,
        "u_ref": 0.0,
        "delta2_nonneg": False,
    }

    def _validate_params(self) -> None:
        p = self.params
        p["mu"] = finite_float("mu", p["mu"])
        if p["mu"] <= 1.0:
            raise InvalidArgument("mu", p["mu"], "must be > 1 (gamma2 = 1 - 1/mu must lie in (0, 1))")
        given = [p["alpha1"] is not None, p["alpha2"] is not None]
        if any(given) and not all(given):
            raise InvalidArgument("alpha1, alpha2", (p["alpha1"], p["alpha2"]), "give both alphas, or neither")
        if all(given):
            if p["T_ud"] is not None:
                raise InvalidArgument("T_ud", p["T_ud"], "give either T_ud or alpha1 and alpha2, not both")
            p["alpha1"] = positive_float("alpha1", p["alpha1"])
            p["alpha2"] = positive_float("alpha2", p["alpha2"])
        else:
            T_ud = positive_float("T_ud", self.spec.T if p["T_ud"] is None else p["T_ud"])
            p["T_ud"] = T_ud
            p["alpha1"] = p["alpha2"] = p["mu"] * math.pi / (2.0 * T_ud)
        for key in ("p1", "p2"):
            p[key] = positive_float(key, p[key])
        p["q1"] = positive_float("q1", p["q1"], allow_zero=True)
        self._init_weights()
        self.gamma1 = 1.0 + 1.0 / p["mu"]
        self.gamma2 = 1.0 - 1.0 / p["mu"]
        p["delta2_nonneg"] = bool(p["delta2_nonneg"])
        n_in = self._init_rows([p["p1"], p["p2"]], 3 if p["delta2_nonneg"] else 2)
        if p["delta2_nonneg"]:
            self._A0[n_in + 2, self.system.m + 1] = -1.0
        self._row_clf, self._row_cbf = n_in, n_in + 1

    def _var_names(self) -> tuple[str, ...]:
        return (*self.system.input_names, "delta1", "delta2")

    def _row_names(self) -> tuple[str, ...]:
        rows = (*self.spec.inputs.row_names, "fxt_clf", "cbf")
        return (*rows, "delta2_nonneg") if self.params["delta2_nonneg"] else rows

    def row_meanings(self) -> dict[str, Row]:
        """The input rows, ``fxt_clf`` (rate ``alpha1 V+^g1 + alpha2 V+^g2``, relaxed by ``delta1 V``) and ``cbf``
        (``L_f h_s + L_g h_s u <= -delta2 h_s``), as declarations."""
        p = self.params
        rows: dict[str, Row] = {
            **input_rows(self.spec),
            "fxt_clf": CLF(
                "goal",
                rate=fixed_time(p["alpha1"], p["alpha2"], p["mu"]),
                slack="delta1",
                slack_scaled=True,
                reference="the fixed-time CLF condition (Garg et al.)",
            ),
            "cbf": CBF("safe", gain_variable="delta2", reference="the CBF condition (Garg et al.)"),
        }
        if p["delta2_nonneg"]:
            rows["delta2_nonneg"] = SlackSign("delta2", 1.0, "delta2 >= 0 (option)")
        return rows

    def settling_bound(self, delta1: float = 0.0) -> float:
        """``T_bar`` (s) for this method's ``mu, alpha1, alpha2`` at a constant ``delta1``."""
        p = self.params
        return fxt_settling_bound(p["mu"], p["alpha1"], p["alpha2"], delta1)

    def _build(self, x: FloatArray, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        p = self.params
        m = self.system.m
        V, lf_v, lg_v = lie_derivatives(self.system, self.spec.goal, x)
        h, lf_h, lg_h = lie_derivatives(self.system, self.spec.safe, x)
        Vp = np.maximum(V, 0.0)
        A, b = self._constant_rows(x.shape[:-1])
        rv, rh = self._row_clf, self._row_cbf
        A[..., rv, :m] = lg_v
        A[..., rv, m] = -V
        b[..., rv] = -lf_v - p["alpha1"] * Vp**self.gamma1 - p["alpha2"] * Vp**self.gamma2
        A[..., rh, :m] = lg_h
        A[..., rh, m + 1] = h
        b[..., rh] = -lf_h
        q = self._reference_cost(x, m + 2)
        q[..., m] = p["q1"]
        return q, A, b
