"""Property checks of the paper's claims (installed as ``ptzcbf_bench.properties``).

Each check is a plain function registered through the ``ptzcbf_bench.properties`` entry point group.
"""
