"""Built-in scenarios (registered through the ``ptzcbf_bench.scenarios`` entry points)."""
