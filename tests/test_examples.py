"""The README's example of a user's own system and scenario runs, and says what it should.

``examples/own_system.py`` registers a system and a scenario through the public API, simulates,
verifies and certifies them. The checks below hold figures that follow from the model, not from
a previous run: ``h_s = p + tau v - p_wall`` with ``tau = 2``, ``c = 0.2``, ``u_max = 3`` gives
``dh_s/dt = (1 - tau c) v - tau u_max`` at the best input, so Assumption 2 fails exactly for
``v >= 10`` m/s on ``h_s = 0``.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.e2e

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "own_system.py"


@pytest.fixture(scope="module")
def printed() -> str:
    done = subprocess.run([sys.executable, str(EXAMPLE)], capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_the_run_stays_safe(printed: str) -> None:
    m = re.search(r"max h_s = (\S+) m", printed)
    assert m is not None, printed
    assert float(m.group(1)) < 0.0


def test_the_sampled_verdicts(printed: str) -> None:
    assert "verify forward_invariance: holds" in printed
    assert "verify convergence_by_T: holds" in printed
    # the sampled check finds the analytic failure (v >= 10 on h_s = 0) with its cause
    assert re.search(r"verify control_sharing: fails \(Assumption 2 fails", printed), printed


def test_certify_refutes_exactly_above_the_analytic_edge(printed: str) -> None:
    m = re.search(r"certify control_sharing on .*: fails, refuted (\S+)%, undecided (\S+)%", printed)
    assert m is not None, printed
    assert float(m.group(2)) < 1.0
    lo = float(re.search(r"lowest refuted speed: v = (\S+) m/s", printed).group(1))  # type: ignore[union-attr]
    width = 20.0 / 256  # the default min width 2^-8 of the v range
    assert 10.0 <= lo <= 10.0 + width
