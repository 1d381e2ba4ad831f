"""Defaults of threads, processes and workers follow the CPUs the process may use, not the machine's."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from ptzcbf_bench.model.paths import usable_cpus

_PROBE = """
import json, os
os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
os.environ.pop("PTZCBF_BATCH_THREADS", None)
from ptzcbf_bench.model.paths import usable_cpus
from ptzcbf_bench.engine.batch.solve import default_threads
from ptzcbf_bench.cli.verify import _jobs
from ptzcbf_bench.sweep.executors import _check_executor
print(json.dumps({"usable": usable_cpus(), "cpu_count": os.cpu_count(), "threads": default_threads(),
                  "verify_jobs": _jobs(None), "sweep_workers": _check_executor("processes", None, None, None)[1]}))
"""


def test_usable_cpus_is_the_affinity_mask() -> None:
    assert usable_cpus() == len(os.sched_getaffinity(0)) >= 1


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="no CPU affinity on this OS")
def test_defaults_follow_a_one_cpu_affinity_mask() -> None:
    out = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, check=True, timeout=120)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["usable"] == 1
    assert got["threads"] == got["verify_jobs"] == got["sweep_workers"] == 1, got
