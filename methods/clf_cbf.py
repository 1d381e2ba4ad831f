"""The classic CLF-CBF QP of Ames, Xu, Grizzle and Tabuada (IEEE TAC 2017)."""

from __future__ import annotations

from typing import Any, ClassVar

from ptzcbf_bench.methods._common import SlackedCLFCBF
from ptzcbf_bench.model._validation import FloatArray, positive_float
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.rows import Gain, cubic, linear

__all__ = ["ALPHAS", "CLFCBF"]

ALPHAS = ("linear", "cubic")


class CLFCBF(SlackedCLFCBF):
    """Exponential CLF + zeroing CBF QP: ``z = (u, delta)``.

    Cost ``1/2 (u - u_ref)' W_u (u - u_ref) + 1/2 p delta^2`` (so ``q = (-W_u u_ref, 0)``).
    Rows, by name: the spec's input rows, then

    - ``clf``: ``L_f V + L_g V u + c V <= delta`` with ``V = h_g`` (soft, through ``delta``);
    - ``cbf``: ``L_f h_s + L_g h_s u + alpha(h_s) <= 0`` (hard).

    The TAC 2017 condition ``Lf h + Lg h u >= -alpha(h)`` on ``h = -h_s >= 0`` is the ``cbf`` row for odd ``alpha``.

    Parameters
    ----------
    c : float, default 5
        CLF rate, 1/s (> 0).
    alpha : {"linear", "cubic"}, default "linear"
        ``alpha(r) = gamma r`` (zeroing CBF) or ``gamma r^3``: the reciprocal barrier
        ``B = -1/h_s`` of the same paper, ``Bdot <= gamma/B``, written in zeroing form.
    gamma : float, default 5
        CBF gain (> 0); units 1/s for ``"linear"``.
    p : float, default 2e-2
        Weight of the CLF slack ``delta`` (> 0) (the CBF-CLF-Helper ACC demo's).
    w_u : float or sequence of float, default 1.0
        Diagonal input weights ``W_u`` (one, or one per input; > 0).
    u_ref : float, sequence, str or callable, default 0.0
        Reference input: constant, the name of a system method ``x -> (..., m)``
        (``"resistance_input"`` on ``acc_ames``) or a callable; see
        :func:`ptzcbf_bench.methods._common.resolve_u_ref`.
    """

    name: ClassVar[str] = "clf_cbf"
    defaults: ClassVar[dict[str, Any]] = {
        "c": 5.0,
        "alpha": "linear",
        "gamma": 5.0,
        "p": 2e-2,
        "w_u": 1.0,
        "u_ref": 0.0,
    }

    def _validate_params(self) -> None:
        p = self.params
        for key in ("c", "gamma", "p"):
            p[key] = positive_float(key, p[key])
        if p["alpha"] not in ALPHAS:
            raise InvalidArgument("alpha", p["alpha"], f"expected one of {ALPHAS}")
        self._init_structure()

    cbf_reference: ClassVar[str] = "the ZCBF condition (Ames et al. 2017)"

    def alpha_gain(self) -> Gain:
        """``gamma h_s`` or ``gamma h_s^3``, declared."""
        g = self.params["gamma"]
        return linear(g) if self.params["alpha"] == "linear" else cubic(g)

    def alpha_fn(self, h: FloatArray) -> FloatArray:
        """``alpha(h_s)``: ``gamma h_s`` or ``gamma h_s^3``."""
        g = self.params["gamma"]
        return g * h if self.params["alpha"] == "linear" else g * h * h * h
