"""HTML comparison reports built from saved results (the outermost layer: nothing in the core imports it).

``build_report(results_dir, out_html)`` writes one self-contained HTML file: setup, the seed
paper's figures per method and overlaid, the verdict matrix, the closed-loop comparison, the
solver benchmark and the known limitations.
"""

from __future__ import annotations

from ptzcbf_bench.report.build import build_report, render_report

__all__ = ["build_report", "render_report"]
