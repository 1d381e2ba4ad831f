"""The model: what a barrier-QP controller is made of, below every engine.

The modules are listed in ARCHITECTURE.md. Nothing here imports an engine, a solver backend,
verification, benchmarks, sweeps, the report or the CLI (import-linter holds it so).
"""
