"""Replay sets: the per-step QPs of closed-loop runs, saved with provenance and loaded back.

A replay set gives every solver the *identical* QP sequence (the fair solver comparison of
benchmarks/README.md). It is recorded from closed-loop runs (any method x scenario, one solver
driving), saved as one ``.npz`` file and loaded back as a sequence of
:class:`ptzcbf_bench.model.qp.QP` with unique names.

File format ``ptzcbf_bench.replay/1`` (``numpy.savez_compressed``, read with
``allow_pickle=False``; every float is stored bit for bit, ``+inf`` included):

- ``format``: the format string; ``meta``: a JSON object (package versions, command,
  creation time, how the QPs were selected);
- ``names`` (N,): unique QP names ``"<scenario>/<case>/<solver>/k=<step>"``;
  ``group`` (N,): index of the QP's structure (variable and row names);
- per structure ``g``: ``g<g>_H`` (N_g, nz, nz), ``g<g>_q`` (N_g, nz), ``g<g>_A``
  (N_g, nc, nz), ``g<g>_b`` (N_g, nc), ``g<g>_var_names``, ``g<g>_row_names``;
- provenance, one entry per QP: ``prov_<column>`` for the columns of
  :data:`PROVENANCE_COLUMNS`.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ptzcbf_bench.engine.run import make_controller, run_case
from ptzcbf_bench.engine.simulate import Progress, Trajectory
from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.io import atomic_write, sha256_file
from ptzcbf_bench.model.qp import QP
from ptzcbf_bench.model.registry import Registry, registry
from ptzcbf_bench.model.scenario import Case
from ptzcbf_bench.model.version import package_versions as _package_versions

__all__ = [
    "FORMAT",
    "PROVENANCE_COLUMNS",
    "ReplaySet",
    "acc_seed_small",
    "file_sha256",
    "load_replay",
    "package_versions",
    "record",
    "save_replay",
    "select_steps",
]

FORMAT = "ptzcbf_bench.replay/1"

PROVENANCE_COLUMNS: dict[str, str] = {
    "scenario": "registered scenario name",
    "case": "case label (``v_f0=30``)",
    "params": "JSON of the case's full scenario parameters",
    "method": "method name",
    "method_params": "JSON of the method's parameters",
    "solver": "solver backend that drove the closed loop",
    "solver_profile": "its settings profile",
    "solver_version": "its package version",
    "step": "step index k (int)",
    "t": "t_k = k dt, seconds",
    "h_g": "goal function h_g(x_k) (NaN when not recorded)",
    "h_s": "safe-set function h_s(x_k) (NaN when not recorded)",
    "driver_status": "the driving solver's status at that step",
}
"""Columns of :attr:`ReplaySet.provenance` (besides ``name``), with what they hold."""

_PROV_DTYPES: dict[str, tuple[Any, Any]] = {
    "step": (np.int64, -1),
    **dict.fromkeys(("t", "h_g", "h_s"), (np.float64, np.nan)),
}
"""dtype and missing value of the numeric provenance columns in a replay file (the others are text)."""

_VERSION_DISTS = (
    "ptzcbf-bench",
    "numpy",
    "scipy",
    "pandas",
    "quadprog",
    "daqp",
    "osqp",
    "clarabel",
    "proxsuite",
    "cvxpy",
    "qpsolvers",
)


def package_versions(dists: Iterable[str] = _VERSION_DISTS) -> dict[str, str]:
    """Installed version of each distribution (``"not installed"`` when absent):
    :func:`ptzcbf_bench.model.version.package_versions` over the solver stack by default."""
    return _package_versions(dists)


file_sha256 = sha256_file
"""Hex SHA-256 of a file (recorded beside results that used it): :func:`ptzcbf_bench.model.io.sha256_file`."""


@dataclass
class ReplaySet:
    """QPs with names and provenance.

    Attributes
    ----------
    qps : list of QP
    names : list of str
        Unique, one per QP.
    provenance : pandas.DataFrame
        One row per QP, columns ``name`` and :data:`PROVENANCE_COLUMNS`.
    meta : dict
        JSON-serialisable: package versions, command, selection, creation time.
    """

    qps: list[QP]
    names: list[str]
    provenance: pd.DataFrame
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        n = len(self.qps)
        if len(self.names) != n or len(self.provenance) != n:
            raise InvalidArgument(
                "names", len(self.names), f"expected {n} names and provenance rows, got {len(self.provenance)} rows"
            )
        if len(set(self.names)) != n:
            dup = pd.Series(self.names)[pd.Series(self.names).duplicated()].iloc[0]
            raise InvalidArgument("names", dup, "QP names must be unique")

    def __len__(self) -> int:
        return len(self.qps)

    def __getitem__(self, i: int) -> QP:
        return self.qps[i]

    def __iter__(self) -> Any:
        return iter(self.qps)

    def select(self, index: Sequence[int] | np.ndarray) -> ReplaySet:
        """The QPs at ``index`` (in that order), provenance and meta kept."""
        idx = [int(i) for i in np.asarray(index, dtype=np.int64).reshape(-1)]
        return ReplaySet(
            [self.qps[i] for i in idx],
            [self.names[i] for i in idx],
            self.provenance.iloc[idx].reset_index(drop=True),
            dict(self.meta),
        )

    @staticmethod
    def concat(sets: Sequence[ReplaySet], meta: Mapping[str, Any] | None = None) -> ReplaySet:
        """Concatenate replay sets (names must stay unique)."""
        qps = [qp for s in sets for qp in s.qps]
        names = [n for s in sets for n in s.names]
        prov = (
            pd.concat([s.provenance for s in sets], ignore_index=True)
            if sets
            else pd.DataFrame(columns=["name", *PROVENANCE_COLUMNS])
        )
        return ReplaySet(qps, names, prov, dict(meta or (sets[0].meta if sets else {})))


# -- recording ---------------------------------------------------------------------
def _trajectory_provenance(traj: Trajectory, case: Case, idx: np.ndarray) -> pd.DataFrame:
    meta = traj.meta
    method = dict(meta.get("method", {}))
    method_name = str(method.pop("method", ""))
    nan = np.full(len(traj), np.nan)
    h_g = np.asarray(traj.records.get("h_g", nan), dtype=np.float64)
    h_s = np.asarray(traj.records.get("h_s", nan), dtype=np.float64)
    status = np.asarray(traj.records.get("status", np.full(len(traj), "")), dtype=str)
    solver = str(meta.get("solver", ""))
    rows = {
        "name": [f"{case.scenario}/{case.label}/{solver}/k={int(k):05d}" for k in idx],
        "scenario": case.scenario,
        "case": case.label,
        "params": json.dumps(case.params, sort_keys=True),
        "method": method_name,
        "method_params": json.dumps(method, sort_keys=True, default=str),
        "solver": solver,
        "solver_profile": str(meta.get("solver_profile", "")),
        "solver_version": str(meta.get("solver_version", "")),
        "step": idx.astype(np.int64),
        "t": traj.t[idx],
        "h_g": h_g[idx],
        "h_s": h_s[idx],
        "driver_status": status[idx],
    }
    return pd.DataFrame(rows)


def select_steps(
    traj: Trajectory,
    T: float | None = None,
    *,
    every: int = 1,
    window: float = 0.0,
    boundary: float = 0.0,
    boundary_every: int = 1,
    switch_pad: int = 0,
) -> np.ndarray:
    """Step indices of ``traj`` to keep, sorted and unique.

    Parameters
    ----------
    traj : Trajectory
        A run recorded with ``record_qps=True``.
    T : float, optional
        Prescribed time, s; with ``window > 0`` every step with ``|t - T| <= window`` is kept.
    every : int, default 1
        Keep every ``every``-th step (1: all; 0: none).
    window : float, default 0
        Half-width (s) of the window around ``T``.
    boundary : float, default 0
        Keep every ``boundary_every``-th step with ``|h_s| <= boundary`` (near the safe-set
        boundary ``h_s = 0``); 0 keeps none of these.
    switch_pad : int, default 0
        Keep the steps within ``switch_pad`` of a change of the set of active rows
        (a row switched on or off, e.g. PT-ZCBF's safety-priority switch).
    """
    n = len(traj.qps) if traj.qps else len(traj)
    k = np.arange(n)
    keep = np.zeros(n, dtype=bool)
    if every > 0:
        keep |= k % every == 0
    t = traj.t[:n]
    if T is not None and window > 0:
        keep |= np.abs(t - T) <= window + 1e-12
    if boundary > 0 and "h_s" in traj.records:
        near = np.flatnonzero(np.abs(np.asarray(traj.records["h_s"][:n], dtype=np.float64)) <= boundary)
        keep[near[:: max(1, boundary_every)]] = True
    if switch_pad > 0 and traj.qps:
        act = np.array([qp.active for qp in traj.qps[:n]])
        change = np.flatnonzero(np.any(act[1:] != act[:-1], axis=1)) + 1
        for c in change:
            keep[max(0, c - switch_pad) : min(n, c + switch_pad + 1)] = True
    return np.flatnonzero(keep)


def record(
    scenario: str,
    *,
    method: str = "pt_zcbf",
    solver: str = "quadprog",
    profile: str = "default",
    overrides: Mapping[str, Any] | None = None,
    cases: Sequence[str] | None = None,
    select: Callable[[Trajectory, Case], np.ndarray] | None = None,
    reg: Registry | None = None,
    progress: Progress | None = None,
) -> ReplaySet:
    """Run every case of ``scenario`` in closed loop and keep its per-step QPs.

    Parameters
    ----------
    scenario : str
        Registered scenario name.
    method, solver, profile : str
        The method, and the solver (with its settings profile) that drives the loop;
        the recorded QPs depend on the driver through the states it produces.
    overrides : mapping, optional
        Scenario parameters (``--set``), e.g. ``{"v_f0": 30.0}`` for one case.
    cases : sequence of str, optional
        Keep only the cases with these labels (``"v_f0=30"``).
    select : callable, optional
        ``(traj, case) -> step indices`` to keep (default: every step; see
        :func:`select_steps`).
    """
    reg = reg or registry()
    sc = reg.scenario(scenario)
    reg.method(method)
    reg.solver(solver)
    all_cases = sc.cases(overrides)
    if cases is not None:
        labels = [c.label for c in all_cases]
        unknown = [c for c in cases if c not in labels]
        if unknown:
            raise InvalidArgument("cases", unknown, f"not a case of scenario {scenario!r}; cases: {labels}")
        all_cases = [c for c in all_cases if c.label in cases]
    parts = []
    for case in all_cases:
        ctrl = make_controller(case, method, solver, solver_profile=profile, record_qps=True, reg=reg)
        traj = run_case(case, method, solver, controller=ctrl, progress=progress)
        idx = np.arange(len(traj.qps)) if select is None else np.asarray(select(traj, case), dtype=np.int64)
        prov = _trajectory_provenance(traj, case, idx)
        parts.append(ReplaySet([traj.qps[int(i)] for i in idx], list(prov["name"]), prov))
    meta = {
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "versions": package_versions(),
        "recorded": [
            {
                "scenario": scenario,
                "method": method,
                "solver": solver,
                "profile": profile,
                "overrides": dict(overrides or {}),
                "cases": [c.label for c in all_cases],
                "selection": "custom" if select is not None else "every step",
            }
        ],
    }
    return ReplaySet.concat(parts, meta)


_SMALL_DESCRIPTION = (
    "PT-ZCBF QPs of acc_seed_4_2 (v_f0 = 14, 22, 30) and acc_seed_4_3 (C_delta = 0, 20, 40) driven by quadprog "
    "(every 25th step, |t - T| <= 0.1 s, every 4th step with |h_s| <= 0.5, +-2 steps around row switches), "
    "plus acc_seed_4_2 v_f0 = 30 driven by osqp (default settings), every 10th step"
)


def acc_seed_small(reg: Registry | None = None, progress: Progress | None = None) -> ReplaySet:
    """The small ACC replay set shipped as ``benchmarks/data/acc_seed_small.npz`` (``_SMALL_DESCRIPTION``).

    The OSQP-driven run (shipped settings fail the check and let ``h_s`` reach ~50 m) adds QPs far
    outside the safe set with larger ``b``.
    """
    reg = reg or registry()

    def nominal(traj: Trajectory, case: Case) -> np.ndarray:
        return select_steps(traj, case.spec.T, every=25, window=0.1, boundary=0.5, boundary_every=4, switch_pad=2)

    def sparse(traj: Trajectory, case: Case) -> np.ndarray:
        return select_steps(traj, case.spec.T, every=10)

    sets = []
    for value in (14.0, 22.0, 30.0):
        sets.append(record("acc_seed_4_2", overrides={"v_f0": value}, select=nominal, reg=reg, progress=progress))
    for value in (0.0, 20.0, 40.0):
        sets.append(record("acc_seed_4_3", overrides={"C_delta": value}, select=nominal, reg=reg, progress=progress))
    sets.append(
        record("acc_seed_4_2", overrides={"v_f0": 30.0}, solver="osqp", select=sparse, reg=reg, progress=progress)
    )
    out = ReplaySet.concat(sets)
    out.meta = {
        "created": sets[0].meta["created"],
        "versions": package_versions(),
        "recorded": [r for s in sets for r in s.meta["recorded"]],
        "description": _SMALL_DESCRIPTION,
        "command": "python benchmarks/make_replay.py --small benchmarks/data/acc_seed_small.npz",
    }
    for r in out.meta["recorded"]:
        r["selection"] = "acc_seed_small"
    return out


# -- file I/O ----------------------------------------------------------------------
def save_replay(rs: ReplaySet, path: str | os.PathLike[str]) -> Path:
    """Write ``rs`` to ``path`` (``.npz``), atomically."""
    path = Path(path)
    if path.suffix.lower() != ".npz":
        raise InvalidArgument("path", str(path), "a replay file must end in .npz")
    groups: dict[tuple[tuple[str, ...], tuple[str, ...]], list[int]] = {}
    for i, qp in enumerate(rs.qps):
        groups.setdefault((qp.var_names, qp.row_names), []).append(i)
    group = np.empty(len(rs), dtype=np.int64)
    for g, members in enumerate(groups.values()):
        group[members] = g
    arrays: dict[str, np.ndarray] = {
        "format": np.array(FORMAT),
        "meta": np.array(json.dumps(rs.meta, sort_keys=True, default=str)),
        "names": np.array(rs.names, dtype=str),
        "group": group,
    }
    for g, ((var_names, row_names), members) in enumerate(groups.items()):
        qps = [rs.qps[i] for i in members]
        nz, nc = len(var_names), len(row_names)
        arrays[f"g{g}_H"] = np.array([qp.H for qp in qps], dtype=np.float64).reshape(len(qps), nz, nz)
        arrays[f"g{g}_q"] = np.array([qp.q for qp in qps], dtype=np.float64).reshape(len(qps), nz)
        arrays[f"g{g}_A"] = np.array([qp.A for qp in qps], dtype=np.float64).reshape(len(qps), nc, nz)
        arrays[f"g{g}_b"] = np.array([qp.b for qp in qps], dtype=np.float64).reshape(len(qps), nc)
        arrays[f"g{g}_var_names"] = np.array(var_names, dtype=str)
        arrays[f"g{g}_row_names"] = np.array(row_names, dtype=str)
    prov = rs.provenance
    for col in PROVENANCE_COLUMNS:
        dtype, missing = _PROV_DTYPES.get(col, (str, ""))
        values = np.asarray(prov[col], dtype=dtype) if col in prov else np.full(len(rs), missing, dtype=dtype)
        arrays[f"prov_{col}"] = values

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as fh:  # a file object: savez would append ".npz" to the temp name
            np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]

    return atomic_write(path, write)


def load_replay(path: str | os.PathLike[str], name: str = "--replay") -> ReplaySet:
    """Read a replay file written by :func:`save_replay`.

    Raises
    ------
    InvalidArgument
        Naming ``name``, when the file is missing, unreadable or not a replay file.
    """
    p = Path(path)
    if not p.is_file():
        raise InvalidArgument(name, str(path), "no such replay file")
    try:
        with np.load(p, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    # numpy's reader raises whatever its zip, zlib, pickle and format layers raise: each means "not a replay file"
    except Exception as exc:  # noqa: BLE001
        raise InvalidArgument(name, str(path), f"cannot read the replay file ({type(exc).__name__}: {exc})") from None
    fmt = str(arrays.get("format", ""))
    if fmt != FORMAT:
        raise InvalidArgument(name, str(path), f"not a replay file of format {FORMAT!r} (format {fmt!r})")
    try:
        names = [str(n) for n in arrays["names"]]
        group = arrays["group"].astype(np.int64)
        qps: list[QP | None] = [None] * len(names)
        for g in np.unique(group):
            idx = np.flatnonzero(group == g)
            H, q, A, b = (arrays[f"g{g}_{k}"] for k in ("H", "q", "A", "b"))
            var_names = tuple(str(v) for v in arrays[f"g{g}_var_names"])
            row_names = tuple(str(r) for r in arrays[f"g{g}_row_names"])
            for j, i in enumerate(idx):
                qps[i] = QP(H[j], q[j], A[j], b[j], var_names, row_names)
        prov = {"name": names}
        for col in PROVENANCE_COLUMNS:
            values = arrays[f"prov_{col}"]
            prov[col] = values.tolist() if values.dtype.kind == "U" else values
        meta = json.loads(str(arrays["meta"]))
    except (KeyError, ValueError) as exc:
        raise InvalidArgument(name, str(path), f"corrupt replay file ({type(exc).__name__}: {exc})") from None
    if any(qp is None for qp in qps):
        raise InvalidArgument(name, str(path), "corrupt replay file (QPs missing)")
    return ReplaySet([qp for qp in qps if qp is not None], names, pd.DataFrame(prov), meta)
