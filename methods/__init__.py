"""Built-in barrier-QP methods, installed as ``ptzcbf_bench.methods`` (``[tool.setuptools] package-dir``).

Each registers through the ``ptzcbf_bench.methods`` entry point group, as a third-party plugin would.
"""
