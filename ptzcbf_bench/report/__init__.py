"""HTML comparison reports built from saved results (the outermost layer: nothing in the core imports it).

``build_report(results_dir, out_html)`` writes one self-contained HTML file of a folder written by
``reproduce``, ``bench`` or ``sweep``.
"""

from __future__ import annotations

from ptzcbf_bench.report.build import build_report, render_report

__all__ = ["build_report", "render_report"]
