"""Meta-tests: README, .ci/run, the registry and the CLI's list agree; CI's test tiers cover every test."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

from ptzcbf_bench.cli import list_rows
from ptzcbf_bench.model.registry import registry

ROOT = Path(__file__).resolve().parents[1]
KIND = {
    "method": "methods",
    "solver": "solvers",
    "system": "systems",
    "scenario": "scenarios",
    "property": "properties",
}


def readme_plugins() -> dict[str, set[str]]:
    text = (ROOT / "README.md").read_text()
    block = text.split("<!-- plugins:start -->")[1].split("<!-- plugins:end -->")[0]
    out: dict[str, set[str]] = {k: set() for k in KIND.values()}
    for kind, name in re.findall(r"^\| (\w+) \| `([^`]+)` \|", block, flags=re.M):
        out[KIND[kind]].add(name)
    return out


def test_readme_registry_and_list_agree():
    reg = registry()
    listed = list_rows()
    documented = readme_plugins()
    for kind in KIND.values():
        builtin = {e.name for e in reg.entries(kind) if e.source == "ptzcbf-bench"}
        assert documented[kind] == builtin, kind
        assert builtin <= {r["name"] for r in listed[kind]}, kind


def _pytest_lines() -> list[list[str]]:
    """The pytest commands of .ci/run, in order, as argument lists (without a trailing ``|| ...``)."""
    out = []
    for line in (ROOT / ".ci" / "run").read_text().splitlines():
        if line.startswith(".venv/bin/python -m pytest"):
            words = shlex.split(line, comments=True)
            out.append(words[: words.index("||")] if "||" in words else words)
    return out


def test_ci_runs_the_readme_test_command_first():
    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)```", readme, flags=re.S)
    test_cmd = blocks[1].strip()
    assert test_cmd.startswith("bash .ci/setup && ")
    pytest_part = test_cmd.removeprefix("bash .ci/setup && ")
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert "bash .ci/setup" in ci
    assert pytest_part in ci
    assert _pytest_lines()[0] == shlex.split(pytest_part), "the README's test command is .ci/run's first pytest run"
    main_cmd = blocks[0].strip()
    assert main_cmd.startswith("bash .ci/setup && .venv/bin/ptzcbf-bench reproduce")


def test_the_tiers_of_ci_cover_every_test():
    """No test is left out of CI: no collected item falls outside every ``-m`` expression of .ci/run.

    One collection, with the items that no tier selects: ``-m "not (A) and not (B) ..."``, which pytest
    itself evaluates as it evaluates each tier's ``-m``.
    """
    exprs = []
    for words in _pytest_lines():
        args = words[words.index("pytest") + 1 :]
        if "-m" not in args:
            return  # a run without -m runs everything
        exprs.append(args[args.index("-m") + 1])
    assert len(exprs) >= 2, exprs
    outside = " and ".join(f"not ({e})" for e in exprs)
    argv = [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider", "-m", outside]
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)
    # exit status 5: nothing collected, as it should be; 0 would list the tests no tier runs
    assert done.returncode == 5, f"tests in no tier of .ci/run ({outside}):\n{done.stdout[-4000:]}{done.stderr[-2000:]}"
    assert re.search(r"no tests collected \(\d+ deselected\)", done.stdout), done.stdout[-2000:]
