"""Closed-loop engines: ``simulate`` (the generic loop), ``fast`` (the same loop, lean, with
compiled pieces), ``loop`` (all steps in one numba call, kernels from ``codegen*``), ``batch``
(many trajectories at once), plus ``run`` (a scenario case as a
run), ``metrics``, ``io`` (atomic files, tables) and ``interop`` (python-control)."""
