"""A fast cold start (issue 14): what ``import ptzcbf_bench`` and ``ptzcbf-bench list`` do not import.

No timings here (``benchmarks/perf_cold.py`` measures them): the checks are on ``sys.modules`` of
a fresh interpreter, and on availability semantics: ``list`` reads package metadata, a missing
package is listed unavailable with the reason, and an install that is there but fails at import
is reported (a clear ``SolverUnavailable``, exit status 2 on the command line) when the solver is
used, or by ``list --check-imports``.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import textwrap
from typing import Any, ClassVar

import pytest

import ptzcbf_bench
from ptzcbf_bench.cli import list_rows, main
from ptzcbf_bench.model.errors import SolverUnavailable
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.registry import registry
from ptzcbf_bench.model.solver import RawResult, SolverBackend

SOLVER_PACKAGES = ("osqp", "clarabel", "proxsuite", "cvxpy", "quadprog", "daqp")
HEAVY = (*SOLVER_PACKAGES, "hypothesis", "numba", "scipy", "pandas")


def _imported_after(code: str) -> set[str]:
    """Top-level packages of ``HEAVY`` in ``sys.modules`` after ``code`` runs in a fresh interpreter."""
    probe = f"{code}\nimport sys, json\nprint(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}})))"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    return set(json.loads(proc.stdout.splitlines()[-1])) & set(HEAVY)


def test_import_imports_no_solver_package_nor_hypothesis():
    assert _imported_after("import ptzcbf_bench") == set()


def test_public_names_still_import_from_the_package():
    code = f"from ptzcbf_bench import {', '.join(n for n in ptzcbf_bench.__all__)}"
    assert not _imported_after(code) & set(SOLVER_PACKAGES)
    for name in ptzcbf_bench.__all__:
        assert getattr(ptzcbf_bench, name) is not None, name
    assert ptzcbf_bench.simulate.__module__ == "ptzcbf_bench.engine.simulate"
    assert set(ptzcbf_bench.__all__) <= set(dir(ptzcbf_bench))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = ptzcbf_bench.nope  # type: ignore[attr-defined]


def test_list_imports_no_solver_package():
    code = "import contextlib, io\nfrom ptzcbf_bench.cli import main\nwith contextlib.redirect_stdout(io.StringIO()):\n"
    code += "    assert main(['list', '--json']) == 0"
    assert not _imported_after(code) & set(SOLVER_PACKAGES)


class _Ghost(SolverBackend):
    """A backend for tests: its package is whatever ``module`` names."""

    name: ClassVar[str] = "ghost"
    module: ClassVar[str] = "ptzcbf_ghost_solver_not_installed"
    distribution: ClassVar[str] = "ptzcbf-ghost-solver"

    def _setup(self, qp: QP) -> None:
        importlib.import_module(self.module)

    def _solve(self, qp: QP) -> RawResult:  # pragma: no cover - never set up
        raise AssertionError("unreachable")


@pytest.fixture
def ghost() -> Any:
    """``_Ghost`` registered in the process-wide registry for one test."""
    reg = registry()
    reg.register("solvers", "ghost", _Ghost)
    yield _Ghost
    reg.unregister("solvers", "ghost")


def test_list_reports_a_missing_package_as_unavailable(ghost):
    av = ghost.availability()
    assert not av.available and av.checked == "metadata" and ghost.module in av.reason
    row = {r["name"]: r for r in list_rows()["solvers"]}["ghost"]
    assert row["available"] == "no" and ghost.module in row["reason"] and row["checked"] == "metadata"
    with pytest.raises(SolverUnavailable, match="pip install ptzcbf-ghost-solver"):
        ghost()


def test_availability_asks_find_spec_not_import(monkeypatch):
    from ptzcbf_bench.solvers.quadprog_ import QuadprogBackend

    asked: list[str] = []
    real = importlib.util.find_spec

    def fake(name: str, package: str | None = None) -> Any:
        asked.append(name)
        return None if name == "quadprog" else real(name, package)

    monkeypatch.delitem(sys.modules, "quadprog", raising=False)  # restored afterwards
    monkeypatch.setattr(importlib.util, "find_spec", fake)
    rows = {r["name"]: r for r in list_rows()["solvers"]}
    assert "quadprog" in asked
    assert rows["quadprog"]["available"] == "no" and "quadprog" in rows["quadprog"]["reason"]
    assert "quadprog" not in sys.modules
    assert not QuadprogBackend.availability().available


@pytest.fixture
def broken(tmp_path, monkeypatch, ghost):
    """``ghost``'s package installed (a dist-info with a version) but raising at import."""
    (tmp_path / "ptzcbf_broken_solver.py").write_text("raise ImportError('libbroken.so: cannot open shared object')\n")
    dist = tmp_path / "ptzcbf_broken_solver-1.2.3.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: ptzcbf-broken-solver\nVersion: 1.2.3\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(ghost, "module", "ptzcbf_broken_solver")
    monkeypatch.setattr(ghost, "distribution", "ptzcbf-broken-solver")
    yield ghost
    sys.modules.pop("ptzcbf_broken_solver", None)


def test_a_broken_install_is_listed_by_metadata_and_caught_by_check_imports(broken):
    av = broken.availability()
    assert av.available and av.version == "1.2.3" and av.checked == "metadata"
    assert "ptzcbf_broken_solver" not in sys.modules
    row = {r["name"]: r for r in list_rows()["solvers"]}["ghost"]
    assert row["available"] == "yes" and row["checked"] == "metadata"
    row = {r["name"]: r for r in list_rows(check_imports=True)["solvers"]}["ghost"]
    assert row["available"] == "no" and row["checked"] == "import" and "libbroken.so" in row["reason"]
    assert row["version"] == "1.2.3"
    full = broken.availability(check_import=True)
    assert not full.available and "libbroken.so" in full.reason


def test_a_broken_install_is_an_error_when_the_solver_is_used(broken, tmp_path, capsys):
    with pytest.raises(SolverUnavailable, match=r"import ptzcbf_broken_solver failed: .*libbroken\.so") as info:
        broken()
    assert "--force-reinstall ptzcbf-broken-solver" in str(info.value)
    out = tmp_path / "run.csv"
    code = main(
        [
            "simulate",
            "--scenario",
            "acc_seed_4_2",
            "--set",
            "v_f0=30",
            "--solver",
            "ghost",
            "--horizon",
            "0.05",
            "--out",
            str(out),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2, err
    assert "solver 'ghost' is not available" in err and "libbroken.so" in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_check_imports_flag_on_the_command_line(capsys):
    assert main(["list", "--check-imports", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["solvers"]
    assert {r["checked"] for r in rows if r["source"] != "BROKEN"} == {"import"}
    assert main(["list"]) == 0
    text = capsys.readouterr().out
    assert "from package metadata" in text and "--check-imports" in text


def test_metadata_and_import_checks_agree_on_this_install():
    for entry in registry().entries("solvers"):
        quick, full = entry.obj.availability(), entry.obj.import_check()
        assert quick.checked == "metadata", entry.name
        if quick.available:  # a healthy install: the import confirms the metadata
            assert (full.available, full.version, full.checked) == (True, quick.version, "import"), entry.name


def test_the_deferred_old_path_modules_load_once_under_threads():
    code = textwrap.dedent(
        """
        import sys, threading
        import ptzcbf_bench
        mod = sys.modules["ptzcbf_bench.simulate"]
        assert mod is sys.modules["ptzcbf_bench.engine.simulate"] and "numpy" not in sys.modules
        seen = []
        threads = [threading.Thread(target=lambda: seen.append(mod.simulate)) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert len(seen) == 8 and len(set(map(id, seen))) == 1 and type(mod) is type(sys)
        assert ptzcbf_bench.simulate is seen[0]
        """
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr


# -- the first simulate on a cold numba cache (issue 14): compile only what the run uses ------------
SIM = ["simulate", "--scenario", "acc_seed_4_2", "--set", "v_f0=30", "--horizon", "0.05", "--quiet"]

COMPILED = """
import json, sys
from numba.core import event

compiled = []


class Listener(event.Listener):
    def on_start(self, ev):
        pass

    def on_end(self, ev):
        compiled.append(getattr(ev.data.get("dispatcher"), "py_func", None).__qualname__)


event.register("numba:compile", Listener())
from ptzcbf_bench.cli import main

assert main(sys.argv[1:]) == 0
gi = sys.modules.get("ptzcbf_bench.solvers._gi_kernel")
used = {
    "gi_range": bool(gi and gi.gi_range.signatures),
    "_cold_start": bool(gi and gi._cold_start.signatures),
}
print("COLD " + json.dumps({"compiled": compiled, "used": used}))
"""


def _first_simulate(tmp_path: Any, solver: str, env: dict[str, str] | None = None) -> dict[str, Any]:
    """A fresh interpreter's simulate: what numba compiled there, and which kernels it loaded or compiled."""
    import os

    out = tmp_path / "run.csv"
    argv = [sys.executable, "-c", COMPILED, *SIM, "--solver", solver, "--out", str(out)]
    full = dict(os.environ, **(env or {}))
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=900, env=full, check=False)
    assert proc.returncode == 0, proc.stderr
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("COLD "))
    got: dict[str, Any] = json.loads(line[len("COLD ") :])
    return got


def test_a_quadprog_simulate_compiles_no_gi_kernel(tmp_path):
    used = _first_simulate(tmp_path, "quadprog")["used"]
    assert used == {"gi_range": False, "_cold_start": False}


@pytest.mark.slow  # two cold compiles in fresh caches (~5 s and ~15 s of CPU)
@pytest.mark.parametrize("solver", ["quadprog", "gi"])
def test_a_second_process_on_the_same_cache_compiles_nothing(tmp_path, solver):
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "numba"), "PTZCBF_BENCH_KERNEL_DIR": str(tmp_path / "kernels")}
    first = _first_simulate(tmp_path, solver, env)["compiled"]
    assert first, "an empty cache compiles"
    assert (tmp_path / "numba").is_dir() and any((tmp_path / "numba").rglob("*.nbi"))
    assert _first_simulate(tmp_path, solver, env)["compiled"] == []
