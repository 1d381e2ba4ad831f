"""The wheel ships the built-ins under ptzcbf_bench.* and claims no generic top-level names."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.e2e
def test_wheel_contents_and_entry_points(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            str(ROOT),
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    (wheel,) = tmp_path.glob("ptzcbf_bench-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops == {"ptzcbf_bench", next(t for t in tops if t.endswith(".dist-info"))}
    for must in (
        "ptzcbf_bench/methods/pt_zcbf.py",
        "ptzcbf_bench/properties/__init__.py",
        "ptzcbf_bench/solvers/quadprog_.py",
        "ptzcbf_bench/py.typed",
    ):
        assert must in names
    root = Path(__file__).resolve().parents[1]
    for init in sorted((root / "ptzcbf_bench").rglob("__init__.py")):  # every package of the tree ships
        assert init.relative_to(root).as_posix() in names, init
    ep = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
    assert "pt_zcbf = ptzcbf_bench.methods.pt_zcbf:PTZCBF" in ep
    assert "ptzcbf-bench = ptzcbf_bench.cli:main" in ep
