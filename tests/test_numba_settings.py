"""The package's numba settings (``ptzcbf_bench.model._numba``): loop vectorizer off unless the user says."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

CODE = "import numba, ptzcbf_bench.engine.loop_kernel; print(int(numba.config.LOOP_VECTORIZE))"


@pytest.mark.parametrize(("env", "want"), [(None, "0"), ("1", "1"), ("0", "0")])
def test_the_loop_vectorizer_is_off_unless_the_user_sets_it(env, want):
    e = {k: v for k, v in os.environ.items() if k != "NUMBA_LOOP_VECTORIZE"}
    if env is not None:
        e["NUMBA_LOOP_VECTORIZE"] = env
    out = subprocess.run([sys.executable, "-c", CODE], env=e, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == want


def test_every_module_that_compiles_kernels_imports_the_settings_first():
    """A numba module of the package that skipped the import would compile with numba's default."""
    from pathlib import Path

    import ptzcbf_bench

    root = Path(ptzcbf_bench.__file__).parent
    missing = []
    for p in sorted(root.rglob("*.py")):
        text = p.read_text()
        if "from numba import njit" in text or "from numba import cfunc" in text:
            users = ("ptzcbf_bench.model import _numba", "ptzcbf_bench.model._kernels import", "_gi_kernel import")
            if not any(u in text for u in users) and p.name != "_numba.py":
                missing.append(str(p.relative_to(root)))
    assert missing == []
