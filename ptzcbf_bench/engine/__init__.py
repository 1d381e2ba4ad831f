"""Closed-loop engines: ``simulate`` (the generic loop), ``fast`` (the same loop, lean, with
compiled pieces), ``batch`` (many trajectories at once), plus ``run`` (a scenario case as a
run), ``metrics``, ``io`` (atomic files, tables) and ``interop`` (python-control)."""
