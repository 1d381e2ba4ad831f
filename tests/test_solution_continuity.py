"""``solution_continuity``: segments across S_s, bisected on changes of z*.

A method with a jump of z* across a threshold in the state (the kind of fault the old
pair check missed: relative 1.2e-2 against ``jump_tol = 1e-4``) must be caught, with the
jump located and the rows whose data jump named; its smooth twin (the same change as a
steep but continuous ramp) must not raise an alarm. Both are written as a user writes a
method: a subclass of a built-in through the public API, used unregistered.
"""

from __future__ import annotations

import itertools
from typing import Any, ClassVar

import numpy as np
import pytest

from ptzcbf_bench.methods.clf_cbf import CLFCBF
from ptzcbf_bench.properties import solution_continuity as sc
from ptzcbf_bench.properties.solution_continuity import solution_continuity


class CapDropsAtSpeed(CLFCBF):
    """Fault: above ``v_f = 20`` m/s the input cap drops by 50 N, a step in the state (``WIDTH = 0``).

    The twin ramps the same 50 N in over ``WIDTH`` m/s: z* stays continuous (Lipschitz).
    """

    name: ClassVar[str] = "cap_drops_at_speed"
    THRESHOLD: ClassVar[float] = 20.0
    DROP: ClassVar[float] = 50.0
    WIDTH: ClassVar[float] = 0.0

    def _build(self, x: Any, t: Any) -> Any:
        q, A, b = super()._build(x, t)
        s = x[..., self.system.state_names.index("v_f")] - self.THRESHOLD
        w = (s > 0).astype(np.float64) if self.WIDTH == 0 else np.clip(s / self.WIDTH, 0.0, 1.0)
        b[..., self.row_names.index("input_upper")] -= self.DROP * w
        return q, A, b


class CapRampsWithSpeed(CapDropsAtSpeed):
    name: ClassVar[str] = "cap_ramps_with_speed"
    WIDTH: ClassVar[float] = 2.0


@pytest.mark.slow  # ~7 s: the search shrinks the failing segment
def test_a_jump_across_a_state_threshold_is_found_and_located():
    v = solution_continuity(CapDropsAtSpeed, "acc_seed_4_2", settings="ci")
    assert v.verdict == "fails", (v.verdict, v.message, v.note)
    ce = v.counterexample
    assert ce is not None and ce.state is not None
    assert ce.value > 1e-4  # the jump (relative), above jump_tol
    v_f = ce.state[ce.state_names.index("v_f")]
    assert abs(v_f - 20.0) < 1e-9  # bisected onto the threshold
    assert "input_upper" in v.cause and "QP data jump" in v.cause
    assert ce.details["rows_data_jump"] == ["input_upper"]
    left, right = ce.details["b_left"][0], ce.details["b_right"][0]
    assert abs(abs(left - right) - 50.0) < 1e-6


def test_the_smooth_twin_raises_no_alarm():
    v = solution_continuity(CapRampsWithSpeed, "acc_seed_4_2", settings="ci")
    assert v.verdict == "holds", (v.cause, v.message)
    assert v.statistics["lipschitz_max"] > 0  # the ramp's slope was measured, not jumped over


# -- the search on a segment, without a QP --------------------------------------------------------
def _z(jump_at: float | None, jump: float = 0.01) -> Any:
    """A piecewise smooth z*(s) (steep, with kinks) plus, optionally, a jump of ``jump`` (relative)."""

    def z_at(s: float) -> Any:
        base = np.array([np.sin(25 * s), abs(s - 0.61) * 40.0, max(0.0, s - 0.2) * 30.0])
        if jump_at is not None and s > jump_at:
            base = base + np.array([0.0, 0.0, jump * (1.0 + 40.0)])
        return base

    return z_at


def _grid(z_at: Any) -> list[Any]:
    s = np.linspace(0.0, 1.0, sc.GRID + 1)
    return [(float(a), float(b), z_at(float(a)), z_at(float(b))) for a, b in itertools.pairwise(s)]


@pytest.mark.parametrize("jump_at", [0.3717, 0.61 + 1e-7, 0.9999])
def test_bisection_follows_a_jump_under_larger_continuous_change(jump_at):
    z_at = _z(jump_at)
    found, decided = sc._bisect(z_at, _grid(z_at), 1e-4, 1.0)
    assert decided and found is not None
    a, b, za, zb = found
    assert b - a < sc.MIN_WIDTH and a <= jump_at <= b
    assert sc._dist(za, zb) > 1e-4


def test_bisection_passes_steep_continuous_change_with_kinks(monkeypatch):
    z_at = _z(None)
    found, _decided = sc._bisect(z_at, _grid(z_at), 1e-4, 1.0)
    assert found is None  # within the budget: no alarm (the search may be cut short, and says so)
    monkeypatch.setattr(sc, "MAX_SOLVES", 5000)
    found, decided = sc._bisect(z_at, _grid(z_at), 1e-4, 1.0)
    assert found is None and decided  # refined to the end: every interval shown continuous


def test_segments_stay_inside_the_box_and_the_safe_set():
    """Pairs, chords through two states and axis chords: both ends in the box and inside S_s."""
    from hypothesis import given, settings

    from ptzcbf_bench.verify.context import CheckContext

    ctx = CheckContext("clf_cbf", "acc_seed_4_2", settings="ci")

    @settings(max_examples=30, deadline=None, derandomize=True)
    @given(sc._segments(ctx))
    def inner(example: Any) -> None:
        overrides, xa, xb, t = example
        h = ctx.case(overrides).spec.safe
        assert ctx.box.contains(xa) and ctx.box.contains(xb)
        assert float(h.value(xa)) < 0 and float(h.value(xb)) < 0
        assert 0.0 <= t <= max(ctx.case(overrides).spec.T, ctx.case(overrides).horizon) + 1.0

    inner()
