"""Meta-tests: README, .ci/run, the registry and the CLI's list agree."""

from __future__ import annotations

import re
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


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)```", readme, flags=re.S)
    test_cmd = blocks[1].strip()
    assert test_cmd.startswith("bash .ci/setup && ")
    pytest_part = test_cmd.removeprefix("bash .ci/setup && ")
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert "bash .ci/setup" in ci
    assert pytest_part in ci
    main_cmd = blocks[0].strip()
    assert main_cmd.startswith("bash .ci/setup && .venv/bin/ptzcbf-bench reproduce")
