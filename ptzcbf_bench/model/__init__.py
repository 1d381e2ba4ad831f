"""The model: what a barrier-QP controller is made of, below every engine.

System and spec (``system``, ``spec``), the QP and its solution (``qp``, ``solution``), the
method that builds QPs (``method``), the solver contract (``solver``), the controller that
joins a method and a solver (``controller``), scenarios (``scenario``, ``scenario_toml``),
the plugin ``registry``, the kernel contracts every engine shares (``kernels``) and what a
run records (``record``). Nothing here imports an engine, a solver backend, verification,
benchmarks, sweeps, the report or the CLI (import-linter holds it so).
"""
