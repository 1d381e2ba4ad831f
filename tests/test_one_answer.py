"""One claim, one answer: sampled ``control_sharing`` and ``--certify`` decide the same claim on a user's system.

A user's 1-D car written on the public API (:class:`ControlAffineSystem`, :class:`Spec`,
:class:`Scenario`, a private :class:`Registry`): position ``p``, speed ``v``, linear drag,
a wall at ``p = 10`` and the braking-distance barrier ``h_s = p - 10 + v |v| / (2 a)``. Its
gradient in ``v`` is ``|v| / a``, so ``L_g h_s = 0`` at ``v = 0`` and on the boundary point
``(10, 0)`` (at rest at the wall) no input acts: ``min_u dh_s/dt = 0``, which fails Assumption 2's
strict ``< 0`` there and nowhere else on the boundary (a set of measure zero). The sampled check
draws that point; the certified one must not call the claim ``holds`` because the boxes around it
stay undecided. A twin with a linear barrier ``h_s = p - 10 + 4 v`` (``L_g h_s = 4 / m`` everywhere)
meets the claim in both modes.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import pytest

from ptzcbf_bench import ControlAffineSystem, InputSet, Registry, Scenario, SetFunction, Spec
from ptzcbf_bench.verify.core import CheckContext

M, DRAG, U_MAX, WALL = 1000.0, 0.1, 5000.0, 10.0
A_BRAKE = U_MAX / M


class Car(ControlAffineSystem):
    """``p' = v``, ``v' = -k v + F / m``."""

    name: ClassVar[str] = "user_car"
    state_names: ClassVar[tuple[str, ...]] = ("p", "v")
    input_names: ClassVar[tuple[str, ...]] = ("F",)
    default_params: ClassVar[dict[str, float]] = {"m": M, "k": DRAG}

    def f(self, x: Any) -> Any:
        x = np.asarray(x)
        return np.stack([x[..., 1], -self.params["k"] * x[..., 1]], axis=-1)

    def g(self, x: Any) -> Any:
        out = np.zeros((*np.shape(x), 1))
        out[..., 1, 0] = 1.0 / self.params["m"]
        return out

    def state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return np.array([0.0, -5.0]), np.array([20.0, 15.0])


def _goal() -> SetFunction:  # cruise at 3 m/s (relative degree 1)
    return SetFunction(
        "h_g",
        lambda x: (x[..., 1] - 3.0) ** 2,
        lambda x: np.stack([0.0 * x[..., 0], 2.0 * (x[..., 1] - 3.0)], axis=-1),
    )


def braking_barrier() -> SetFunction:
    return SetFunction(
        "h_s",
        lambda x: x[..., 0] - WALL + x[..., 1] * np.abs(x[..., 1]) / (2.0 * A_BRAKE),
        lambda x: np.stack([np.ones_like(x[..., 0]), np.abs(x[..., 1]) / A_BRAKE], axis=-1),
    )


def linear_barrier() -> SetFunction:
    return SetFunction(
        "h_s",
        lambda x: x[..., 0] - WALL + 4.0 * x[..., 1],
        lambda x: np.stack([np.ones_like(x[..., 0]), 4.0 + 0.0 * x[..., 1]], axis=-1),
    )


def scenario(name: str, barrier: Any) -> Scenario:
    def factory(p: dict[str, Any]) -> dict[str, Any]:
        spec = Spec(_goal(), barrier(), InputSet.box(-U_MAX, U_MAX, ("F",)), 5.0)
        return {"system": Car(), "spec": spec, "x0": np.array([p["p0"], p["v0"]])}

    return Scenario(
        name=name,
        description="a user's 1-D car before a wall",
        system="user_car",
        defaults={"p0": 0.0, "v0": 2.0, "dt": 0.01, "horizon": 5.0},
        factory=factory,
        sweep="v0",
        sweep_values=(1.0, 2.0),
    )


WALL_CAR = scenario("user_car_wall", braking_barrier)
LINEAR_CAR = scenario("user_car_linear", linear_barrier)


@pytest.fixture(scope="module")
def reg() -> Registry:
    r = Registry()
    r.register("systems", "user_car", Car)
    for sc in (WALL_CAR, LINEAR_CAR):
        r.register("scenarios", sc.name, sc)
    return r


def both(reg: Registry, sc: Scenario) -> tuple[Any, Any]:
    prop = reg.get("properties", "control_sharing")
    sampled = prop("clf_cbf", sc, context=CheckContext("clf_cbf", sc, reg=reg, settings="ci"))
    certified = prop(
        "clf_cbf", sc, context=CheckContext("clf_cbf", sc, reg=reg, settings="ci"), certify=True, budget_s=30.0
    )
    return sampled, certified


def test_degenerate_point_one_answer(reg):
    sampled, certified = both(reg, WALL_CAR)
    assert sampled.verdict == certified.verdict == "fails", (sampled.note, certified.note)
    # the same point, and both say what it is: L_g h_s = 0, r* = 0, the strict claim
    assert sampled.counterexample.state == pytest.approx([WALL, 0.0], abs=1e-9)
    assert certified.counterexample.state == [WALL, 0.0]
    assert sampled.counterexample.value == certified.counterexample.value == 0.0
    assert "L_g h_s = 0" in sampled.cause and "strict" in sampled.cause and "measure zero" in sampled.cause
    assert "L_g h_s = 0 exactly" in certified.cause and "strict" in certified.cause
    assert "measure zero" in certified.cause and "no box is refuted" in certified.cause
    assert "with L_g h_s = 0" in sampled.note and "the claim is strict" in sampled.note
    cert = certified.statistics["certify"]
    assert cert["counts"]["refuted"] == 0 and cert["refuted_fraction"] == 0.0  # nothing of positive measure
    (w,) = cert["point_witnesses"]
    assert w["degenerate"] and w["equality"] and w["exact"] == ["5*2^1", "0*2^0"]
    assert 0.0 < cert["undecided_fraction"] < 1e-4  # the boxes around the point


def test_no_degenerate_set_one_answer(reg):
    sampled, certified = both(reg, LINEAR_CAR)
    assert sampled.verdict == "holds", sampled.note
    assert certified.verdict == "proved", certified.note
    assert not certified.statistics["certify"]["point_witnesses"]
    assert "strict" not in sampled.note  # nothing failed: nothing to say about equality
