"""Built-in systems (registered through the ``ptzcbf_bench.systems`` entry points)."""
