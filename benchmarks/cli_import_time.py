"""Start-up time of the command line: ``ptzcbf-bench --help`` and ``ptzcbf-bench list`` (issue 28).

Targets on an idle machine: ``--help`` <= 0.3 s, ``list`` <= 1 s (wall clock of a fresh process,
the median of ``--repeat`` runs). Also prints the slowest imports of each (``python -X importtime``,
cumulative) so a regression names its cause::

    .venv/bin/python benchmarks/cli_import_time.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGETS = {"--help": 0.3, "list": 1.0}


def wall(args: list[str], repeat: int) -> list[float]:
    """Seconds of ``python -m ptzcbf_bench.cli ARGS`` in fresh processes."""
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "ptzcbf_bench.cli", *args], cwd=ROOT, capture_output=True, check=True)
        out.append(time.perf_counter() - t0)
    return out


def slowest_imports(args: list[str], n: int = 5) -> list[tuple[float, str]]:
    """The ``n`` top-level imports with the largest cumulative time (seconds, module)."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "ptzcbf_bench.cli", *args], cwd=ROOT, capture_output=True, text=True
    )
    rows = []
    for line in proc.stderr.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        _self, cumulative, name = line.removeprefix("import time:").split("|")
        if cumulative.strip().isdigit() and not name.startswith("  "):  # top level only
            rows.append((int(cumulative) / 1e6, name.strip()))
    return sorted(rows, reverse=True)[:n]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    opts = parser.parse_args()
    base = []
    for _ in range(opts.repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "pass"], check=True)
        base.append(time.perf_counter() - t0)
    base_s = statistics.median(base)
    print(f"python -c pass (the interpreter alone): median {base_s:.3f} s")
    missed = 0
    for command, target in TARGETS.items():
        times = wall([command], opts.repeat)
        med = statistics.median(times)
        ok = med <= target
        missed += not ok
        print(
            f"ptzcbf-bench {command}: median {med:.3f} s (min {min(times):.3f}, max {max(times):.3f}; "
            f"{opts.repeat} runs); target <= {target} s: {'met' if ok else 'MISSED'}"
        )
        for seconds, name in slowest_imports([command]):
            print(f"    {seconds:7.3f} s  {name}")
    return 1 if missed else 0


if __name__ == "__main__":
    raise SystemExit(main())
