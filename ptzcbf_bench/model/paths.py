"""Where ptzcbf_bench keeps what it builds on a machine: generated kernel modules, compiled C kernels."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["kernel_dir"]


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
