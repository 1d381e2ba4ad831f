"""Metadata (``meta.json``) and writing every output file of a benchmark run."""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import sys
from collections.abc import Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import pandas as pd

from ptzcbf_bench.bench.aggregate import failure_breakdown, plot_performance_profiles
from ptzcbf_bench.bench.configs import SHIFT_US, THREAD_ENV
from ptzcbf_bench.bench.replay import package_versions
from ptzcbf_bench.bench.runner import BenchResult, _jsonable
from ptzcbf_bench.model.io import atomic_write, ensure_dir, write_table
from ptzcbf_bench.model.qp import Tolerance

__all__ = ["bench_meta", "machine_meta", "write_results"]


def machine_meta() -> dict[str, Any]:
    """CPU model (/proc/cpuinfo), core count, platform, Python, thread settings."""
    cpu = ""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.lower().startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu_model": cpu or platform.processor() or "unknown",
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "thread_env": {v: os.environ.get(v, "") for v in THREAD_ENV},
    }


def bench_meta(
    result: BenchResult | None,
    *,
    command: str,
    replay_info: Mapping[str, Any],
    threads: Mapping[str, Any],
    x_tol: float,
    tolerance: Tolerance,
    warmup: int,
    repeat: int,
    skipped: Sequence[str] = (),
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The content of ``meta.json`` (see the module docstring)."""
    machine = machine_meta()
    machine.update(threads)
    meta: dict[str, Any] = {
        "command": command,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine,
        "versions": package_versions(),
        "configs": result.configs if result is not None else {},
        "replay": dict(replay_info),
        "reference": result.reference.summary() if result is not None else {},
        "shift_us": SHIFT_US,
        "x_tol": x_tol,
        "tolerance": asdict(tolerance),
        "warmup": warmup,
        "repeat": repeat,
        "skipped": list(skipped),
        "timing_note": "perf_counter_ns, gc off, warm-up discarded, threads pinned to 1; "
        "a shared 2-core machine is noisy: compare ratios within one run",
    }
    meta.update(extra or {})
    return _jsonable(meta)


def write_results(
    out: str | os.PathLike[str],
    result: BenchResult | None,
    summary: pd.DataFrame | None,
    meta: Mapping[str, Any],
    *,
    closed_loop: tuple[pd.DataFrame, pd.DataFrame] | None = None,
) -> list[Path]:
    """Write every output file into ``out`` (each one atomically); returns the paths."""
    root = ensure_dir(out)
    written = []
    if result is not None and summary is not None:
        written.append(write_table(result.solves, root / "solves.parquet"))
        written.append(write_table(result.problems, root / "problems.parquet"))
        written.append(write_table(summary, root / "summary.csv"))
        written.append(write_table(summary, root / "summary.parquet"))
        written.append(write_table(failure_breakdown(result.solves, result.problems), root / "failures.csv"))
        written.append(plot_performance_profiles(result.solves, root / "perf_profile.png"))
    if closed_loop is not None:
        written.append(write_table(closed_loop[0], root / "closed_loop.csv"))
        written.append(write_table(closed_loop[0], root / "closed_loop.parquet"))
        written.append(write_table(closed_loop[1], root / "closed_loop_summary.csv"))
    text = json.dumps(meta, indent=2, sort_keys=False)
    written.append(atomic_write(root / "meta.json", lambda p: p.write_text(text + "\n", encoding="utf-8")))
    return written
