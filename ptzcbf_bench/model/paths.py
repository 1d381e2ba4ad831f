"""The machine ptzcbf_bench runs on: where it keeps generated kernel modules, how many CPUs it may use."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["kernel_dir", "usable_cpus"]


def kernel_dir() -> Path:
    """Where generated kernel modules (and numba's caches of them) and compiled C kernels live.

    ``$PTZCBF_BENCH_KERNEL_DIR``, else ``$XDG_CACHE_HOME/ptzcbf_bench/kernels`` (default
    ``~/.cache``); a private temporary folder if that is not writable.
    """
    env = os.environ.get("PTZCBF_BENCH_KERNEL_DIR")
    base = (
        Path(env)
        if env
        else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "ptzcbf_bench" / "kernels"
    )
    try:
        base.mkdir(parents=True, exist_ok=True)
        if os.access(base, os.W_OK):
            return base
    except OSError:
        pass
    tmp = Path(tempfile.gettempdir()) / f"ptzcbf_bench_kernels_{os.getuid() if hasattr(os, 'getuid') else 0}"
    tmp.mkdir(mode=0o700, exist_ok=True)
    return tmp


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one, else ``os.cpu_count()``), >= 1.

    Every default of threads, processes and workers starts from this: a container or ``taskset`` that
    allows fewer CPUs than the machine has must not get one process per machine CPU.
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not on Linux
        return max(1, os.cpu_count() or 1)
