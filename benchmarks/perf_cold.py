"""Cold-start wall times: ``import ptzcbf_bench``, ``ptzcbf-bench list`` and ``list --check-imports``.

Each command runs in a fresh interpreter (``python -c ...`` / the ``ptzcbf-bench`` script, its
output discarded), so every figure includes interpreter start-up and all imports; best of
``--reps`` runs (cold caches are not forced: the first run warms the OS file cache and the
``__pycache__`` files, best-of takes the warm figure). The 1-minute load average is printed
before and after, since other processes on the machine inflate wall times.
A command that exits non-zero is reported as failed (``--check-imports`` does not exist before
issue 14's change). Usage: ``python benchmarks/perf_cold.py [--reps 5]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

_BIN = Path(sys.executable).parent


def _cli() -> list[str]:
    exe = _BIN / "ptzcbf-bench"
    if exe.exists():
        return [str(exe)]
    found = shutil.which("ptzcbf-bench")
    return [found] if found else [sys.executable, "-m", "ptzcbf_bench.cli"]


COMMANDS: dict[str, list[str]] = {
    "python -c pass (interpreter alone)": [sys.executable, "-c", "pass"],
    "import ptzcbf_bench": [sys.executable, "-c", "import ptzcbf_bench"],
    "ptzcbf-bench list": [*_cli(), "list"],
    "ptzcbf-bench list --check-imports": [*_cli(), "list", "--check-imports"],
}


def best_of(cmd: list[str], reps: int) -> tuple[float, bool]:
    """Best wall time (s) of ``reps`` fresh runs of ``cmd``, and whether every run exited 0."""
    best, ok = float("inf"), True
    for _ in range(reps):
        t0 = time.perf_counter()
        rc = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False).returncode
        best = min(best, time.perf_counter() - t0)
        ok = ok and rc == 0
    return best, ok


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=5, help="runs per command; the best is printed")
    args = parser.parse_args()
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cpus, load {os.getloadavg()[0]:.2f}, best of {args.reps}")
    for label, cmd in COMMANDS.items():
        best, ok = best_of(cmd, args.reps)
        print(f"{label:<40} {best:7.3f} s" + ("" if ok else "  (exited non-zero)"))
    print(f"load after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
