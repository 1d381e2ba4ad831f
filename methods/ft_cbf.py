"""A finite-time convergence CBF (FCBF, Li et al.) safety row with a CLF row, as a QP."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ptzcbf_bench.methods._common import SlackedCLFCBF
from ptzcbf_bench.model._validation import FloatArray, finite_float, positive_float
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.rows import Gain, signed_power

__all__ = ["FTCBF"]


class FTCBF(SlackedCLFCBF):
    """Finite-time CBF QP: ``z = (u, delta)``, cost as ``clf_cbf``.

    Rows, by name: the spec's input rows, then

    - ``clf``: ``L_f V + L_g V u + c V <= delta`` (``V = h_g``, as ``clf_cbf``);
    - ``cbf``: ``L_f h_s + L_g h_s u <= -gamma sign(h_s) |h_s|^rho`` (hard).

    The FCBF ``L_f b + L_g b u >= -gamma sign(b) |b|^rho`` on ``b = -h_s >= 0`` is this row, as
    ``alpha`` is odd. Outside it forces a return to ``{h_s <= 0}`` within
    ``h_s(0)^(1-rho) / (gamma (1-rho))`` s; ``alpha`` is not Lipschitz at 0 for ``rho < 1``, nor need the
    QP solution be.

    Parameters
    ----------
    c : float, default 5
        CLF rate (> 0).
    gamma : float, default 5
        FCBF gain (> 0).
    rho : float, default 0.5
        Exponent in ``[0, 1)``.
    p : float, default 2e-2
        Weight of the CLF slack ``delta`` (> 0).
    w_u : float or sequence of float, default 1.0
        Diagonal input weights (> 0).
    u_ref : float, sequence, str or callable, default 0.0
        Reference input (see ``clf_cbf``).
    """

    name: ClassVar[str] = "ft_cbf"
    defaults: ClassVar[dict[str, Any]] = {"c": 5.0, "gamma": 5.0, "rho": 0.5, "p": 2e-2, "w_u": 1.0, "u_ref": 0.0}

    def _validate_params(self) -> None:
        p = self.params
        for key in ("c", "gamma", "p"):
            p[key] = positive_float(key, p[key])
        p["rho"] = finite_float("rho", p["rho"])
        if not 0.0 <= p["rho"] < 1.0:
            raise InvalidArgument("rho", p["rho"], "must lie in [0, 1) (finite-time convergence)")
        self._init_structure()

    cbf_reference: ClassVar[str] = "the finite-time CBF condition"

    def alpha_gain(self) -> Gain:
        """``gamma sign(h_s) |h_s|^rho``, declared."""
        return signed_power(self.params["gamma"], self.params["rho"])

    def alpha_fn(self, h: FloatArray) -> FloatArray:
        """``alpha(h_s) = gamma sign(h_s) |h_s|^rho`` (finite-time class-K; 0 at ``h_s = 0``, also for ``rho = 0``)."""
        p = self.params
        return p["gamma"] * (np.sign(h) * np.abs(h) ** p["rho"])
