"""The seed method: the Prescribed-Time Zeroing CBF QP, eq. (28) of Wang et al. (2023)."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.methods._common import BarrierQP
from ptzcbf_bench.model._validation import FloatArray, as_float_array, positive_float
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.rows import CBF, CLF, OffWhile, Row, SlackSign, input_rows, prescribed_time
from ptzcbf_bench.model.spec import lie_derivatives_at

__all__ = ["PTZCBF"]


class PTZCBF(BarrierQP):
    """PT-ZCBF QP (28): ``z = (u, delta1, delta2)``, cost ``1/2 z' diag(w_u, w1, w2) z``.

    Rows, by name: the input rows of the spec, then

    - ``stability``: ``L_f h_g + L_g h_g u + gamma1 h_g T/(T - t) <= delta1`` for ``t < T``
      (28c), ``L_f h_g + L_g h_g u + gamma2 h_g <= delta1`` for ``t >= T`` (28d);
    - ``safety``: ``L_f h_s + L_g h_s u + delta2 h_s <= 0`` (28e);
    - ``delta2_nonneg`` (only with ``delta2_nonneg=True``): ``-delta2 <= 0``.

    Refuses an ``h_s`` of relative degree >= 2: with ``L_g h_s = 0`` the free ``delta2`` satisfies (28e) alone.

    Parameters
    ----------
    gamma1, gamma2 : float, default 1000
        Gains of (28c) and (28d), > 0.
    w_u : float or sequence of float, default 1.0
        Input weights (one per input, or one for all), > 0. The ACC uses ``2/M^2``.
    w1, w2 : float, default 100, 400
        Weights of ``delta1`` and ``delta2``, > 0.
    s_bar : float or None, default None
        Safety-priority switch of the paper's Secs. 4.1/4.3: the stability row is
        switched off (``b = +inf``) while ``h_s(x) > s_bar``. ``None``: never.
    gain_cap : float, default 1e4
        Cap on the prescribed-time gain ``T/(T - t)`` (unbounded as ``t -> T``), >= 1. On a grid
        ``t_k = k dt`` with ``dt >= T / gain_cap`` it never engages; it keeps checks sampling ``t``
        close to ``T`` finite.
    delta2_nonneg : bool, default False
        Add ``delta2 >= 0`` (a true class-K gain). The paper leaves ``delta2`` free.
    """

    name: ClassVar[str] = "pt_zcbf"
    defaults: ClassVar[dict[str, Any]] = {
        "gamma1": 1000.0,
        "gamma2": 1000.0,
        "w_u": 1.0,
        "w1": 100.0,
        "w2": 400.0,
        "s_bar": None,
        "gain_cap": 1e4,
        "delta2_nonneg": False,
    }

    def _validate_params(self) -> None:
        p = self.params
        for key in ("gamma1", "gamma2", "w1", "w2", "gain_cap"):
            p[key] = positive_float(key, p[key])
        self._init_weights(with_u_ref=False)
        if p["s_bar"] is not None:
            p["s_bar"] = float(as_float_array("s_bar", p["s_bar"], ()))
        if p["gain_cap"] < 1.0:
            raise InvalidArgument("gain_cap", p["gain_cap"], "must be >= 1 (T/(T - t) >= 1 for t in [0, T))")
        p["delta2_nonneg"] = bool(p["delta2_nonneg"])
        m = self.system.m
        n_in = self._init_rows([p["w1"], p["w2"]], 3 if p["delta2_nonneg"] else 2)
        self._A0[n_in, m] = -1.0
        if p["delta2_nonneg"]:
            self._A0[n_in + 2, m + 1] = -1.0
        self._row_stab = n_in
        self._row_safe = n_in + 1

    def _var_names(self) -> tuple[str, ...]:
        return (*self.system.input_names, "delta1", "delta2")

    def _row_names(self) -> tuple[str, ...]:
        rows = (*self.spec.inputs.row_names, "stability", "safety")
        return (*rows, "delta2_nonneg") if self.params["delta2_nonneg"] else rows

    def row_meanings(self) -> dict[str, Row]:
        """(28b-e) as declarations: the input rows, ``stability`` a CLF row with the capped prescribed-time gain
        (``gamma1 h_g min(T/(T - t), gain_cap)`` before ``T``, ``gamma2 h_g`` after, off while ``h_s > s_bar``),
        ``safety`` a CBF row with the adaptive gain ``delta2``."""
        p, T = self.params, self.spec.T
        rows: dict[str, Row] = {
            **input_rows(self.spec, "(28b)"),
            "stability": CLF(
                "goal",
                rate=prescribed_time(p["gamma1"], T, p["gain_cap"], p["gamma2"]),
                slack="delta1",
                off_while=None if p["s_bar"] is None else OffWhile("safe", p["s_bar"], "s_bar"),
                reference=lambda t: "(28c)" if t < T else "(28d)",
            ),
            "safety": CBF("safe", gain_variable="delta2", reference="(28e)"),
        }
        if p["delta2_nonneg"]:
            rows["delta2_nonneg"] = SlackSign("delta2", 1.0, "delta2 >= 0 (option)")
        return rows

    def gain(self, t: FloatArray) -> FloatArray:
        """Prescribed-time gain ``min(T/(T - t), gain_cap)`` for ``t < T``; NaN for ``t >= T``."""
        T = self.spec.T
        t = np.asarray(t, dtype=np.float64)
        before = t < T
        denom = np.where(before, T - t, 1.0)
        return np.where(before, np.minimum(T / denom, self.params["gain_cap"]), np.nan)

    def _build(self, x: FloatArray, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        p = self.params
        m = self.system.m
        lead = x.shape[:-1]
        fx, gx = self.system.f(x), self.system.g(x)
        h_g, lf_g, lg_g = lie_derivatives_at(self.spec.goal, x, fx, gx)
        h_s, lf_s, lg_s = lie_derivatives_at(self.spec.safe, x, fx, gx)
        coef = np.where(t < self.spec.T, p["gamma1"] * self.gain(t), p["gamma2"])
        A, b = self._constant_rows(lead)
        rs, rh = self._row_stab, self._row_safe
        A[..., rs, :m] = lg_g
        b[..., rs] = -lf_g - coef * h_g
        A[..., rh, :m] = lg_s
        A[..., rh, m + 1] = h_s
        b[..., rh] = -lf_s
        if p["s_bar"] is not None:
            b[..., rs] = np.where(h_s > p["s_bar"], np.inf, b[..., rs])
        q = np.zeros((*lead, m + 2))
        return q, A, b
