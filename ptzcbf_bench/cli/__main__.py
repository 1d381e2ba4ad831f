"""``python -m ptzcbf_bench.cli``: the same as the ``ptzcbf-bench`` command."""

import sys

from ptzcbf_bench.cli import main

sys.exit(main())
