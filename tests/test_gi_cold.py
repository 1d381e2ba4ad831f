"""The gi kernel's compile on a cold numba cache (issue 14): each piece compiled once, no wrappers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any

import pytest

from ptzcbf_bench.solvers import _gi_kernel as gi

PIECES = [
    name
    for name, obj in vars(gi).items()
    if name.startswith("_") and hasattr(obj, "targetoptions") and getattr(obj, "py_func", None) is not None
]


def test_the_pieces_are_plain_calls_without_runtime_or_wrappers() -> None:
    if not gi.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    assert "_cold_start" in PIECES and "_refine" in PIECES
    for name in PIECES:
        opts: dict[str, Any] = getattr(gi, name).targetoptions
        assert opts.get("inline", "never") == "never", name  # numba-IR inlining: ~2 s more compile
        assert opts.get("forceinline") is True, name  # LLVM inlines it into gi_range
        assert opts.get("_nrt") is False, name
        assert opts.get("no_cpython_wrapper") is True and opts.get("no_cfunc_wrapper") is True, name
    entry = gi.gi_range.targetoptions
    assert entry.get("_nrt") is False and not entry.get("no_cpython_wrapper", False)


SOLVE = """
import json, sys
import numpy as np
from ptzcbf_bench.solvers import _gi_kernel as gi

nz, nc = 3, 6
rng = np.random.default_rng(0)
H = np.diag([2.0, 1.0, 50.0])[None].copy()
q, A, b = rng.normal(size=(8, nz)), rng.normal(size=(8, nc, nz)), rng.normal(size=(8, nc)) + 0.5
z, y = np.empty((8, nz)), np.empty((8, nc))
st, it, ws = np.empty(8, np.int8), np.empty(8, np.int32), np.zeros((8, nc), np.int8)
for warm in (False, True):  # the cold start, then warm starts from its active sets
    opts = (gi.FEAS_TOL, gi.EPS_DEP, 100, gi.REFINE, True, warm)
    gi.gi_range(0, 8, (gi.scaling(H), H, q, A, b), (z, y, st, it), ws, gi.workspace(nz, nc), opts)
names = sys.argv[1].split(",")
print("SIGS " + json.dumps({n: [[str(t) for t in s] for s in getattr(gi, n).signatures] for n in names}))
"""


@pytest.mark.slow  # one cold compile of gi_range in a fresh cache (~6 s of CPU)
def test_a_cold_compile_types_each_piece_once_without_literals(tmp_path: Any) -> None:
    if not gi.HAVE_NUMBA:
        pytest.skip("numba is not installed")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    argv = [sys.executable, "-c", SOLVE, ",".join(PIECES)]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=600, env=env, check=False)
    assert proc.returncode == 0, proc.stderr
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("SIGS "))
    sigs: dict[str, list[list[str]]] = json.loads(line[len("SIGS ") :])
    for name, got in sigs.items():
        # _tri: Lt[li] and its transpose (C and F layouts); every other piece one signature
        assert len(got) == (2 if name == "_tri" else 1), (name, got)
        assert not any("Literal" in t for s in got for t in s), (name, got)
