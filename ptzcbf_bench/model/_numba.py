"""numba's settings for ptzcbf_bench's kernels, applied before any of them compiles.

Every numba module of the package imports this one first. It turns LLVM's loop vectorizer off
(``numba.config.LOOP_VECTORIZE = 0``) unless the user set ``NUMBA_LOOP_VECTORIZE`` themselves:

- the kernels loop over a handful of variables, rows and states (``nz``, ``nc``, ``n`` of 1 to 10),
  which the vectorizer turns into masked 8-wide loops with gathers that cost more than they save;
- measured on the seed sweep's lean run (``benchmarks/perf_vectorize.py``): 0.47-0.49 us of CPU a
  step without it, 0.59-0.65 us with it, the results bit for bit the same (no fast-math, so LLVM
  never reorders a floating-point sum).

numba reads the setting whenever it builds a pass manager, so it holds for every function compiled
in this process after the import, a user's own ``@njit`` code included. Set ``NUMBA_LOOP_VECTORIZE=1``
to keep the vectorizer (numba's cache does not key on it: clear the cache after changing it).
"""

from __future__ import annotations

import os

import numba

__all__: list[str] = []

if "NUMBA_LOOP_VECTORIZE" not in os.environ:
    numba.config.LOOP_VECTORIZE = 0  # type: ignore[attr-defined]  # set by numba at import from the environment
