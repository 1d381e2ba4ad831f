"""What a sweep case's content key holds besides the case: canonical JSON, versions, the source fingerprint."""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import importlib.util
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ptzcbf_bench.model.errors import InvalidArgument
from ptzcbf_bench.model.registry import Registry

__all__ = ["KEY_DISTRIBUTIONS", "SOURCE_ID_ENV", "canonical_json", "file_digest", "source_fingerprint"]

SOURCE_ID_ENV = "PTZCBF_BENCH_SOURCE_ID"

# Hashed under these names: ptzcbf_bench's own files, and the two packages that install into it.
_SOURCE_PACKAGES = (
    ("ptzcbf_bench", "ptzcbf_bench"),
    ("methods", "ptzcbf_bench.methods"),
    ("properties", "ptzcbf_bench.properties"),
)


def canonical_json(obj: Any) -> str:
    """Sorted keys, no whitespace, shortest round-trip floats; NaN/inf are refused."""
    try:
        return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False, ensure_ascii=True)
    except (TypeError, ValueError) as exc:
        raise InvalidArgument("case", obj, f"not representable as canonical JSON ({exc})") from None


@functools.cache
def _dist_version(dist: str) -> str:
    """A distribution's version, looked up once per process (a process runs what it imported, whatever is
    installed later)."""
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def _package_dirs(module: str) -> list[Path]:
    """The folders of package ``module``, found without importing it (the sweep layer must not import
    ``properties``)."""
    spec = importlib.util.find_spec(module)
    if spec is None or spec.submodule_search_locations is None:
        raise ModuleNotFoundError(f"no package named {module!r} to fingerprint", name=module)
    return [Path(p) for p in spec.submodule_search_locations]


def _hash_sources() -> str:
    h = hashlib.sha256()
    for pkg, module in _SOURCE_PACKAGES:
        for base in _package_dirs(module):
            for path in sorted(base.rglob("*.py")):
                rel = path.relative_to(base)
                if pkg == "ptzcbf_bench" and rel.parts[0] in ("methods", "properties"):
                    continue  # a wheel nests them here; they are hashed under their own names
                h.update(f"{pkg}/{rel.as_posix()}".encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


_IMPORTED_SOURCE: str | None = None


def source_fingerprint() -> str:
    """sha256 (first 16 hex) of every ``.py`` file of ptzcbf_bench (methods and properties too).

    Part of every key: an editable install keeps its version number while its code changes. Taken
    once per process, when :mod:`ptzcbf_bench.sweep` is imported, so it describes the code the
    process runs (a worker started after an edit is refused). ``PTZCBF_BENCH_SOURCE_ID``, when set,
    replaces it (to pin keys across edits that do not change results; set it on every worker too).
    """
    global _IMPORTED_SOURCE
    pinned = os.environ.get(SOURCE_ID_ENV, "").strip()
    if pinned:
        return f"pinned:{pinned}"
    if _IMPORTED_SOURCE is None:
        _IMPORTED_SOURCE = _hash_sources()
    return _IMPORTED_SOURCE


KEY_DISTRIBUTIONS = ("numpy", "scipy", "pandas", "pyarrow", "numba")
"""Distributions every key names the version of (besides ours, the solvers' and plugins'): the
numerics, and what writes the case files (byte-identical Parquet is promised per version)."""


def file_digest(file: str | os.PathLike[str]) -> str:
    """sha256 (hex) of a file's bytes."""
    return hashlib.sha256(Path(file).read_bytes()).hexdigest()


def _versions(reg: Registry, scenario: str, file: str, method: str, solvers: Sequence[str]) -> dict[str, str]:
    """Versions that the key holds: ours (and our source), :data:`KEY_DISTRIBUTIONS`, each solver
    package, the distributions that provide the scenario, the method and the solvers, and the
    scenario file's hash (read every call: an edited file is a new scenario)."""
    out = {"ptzcbf-bench": _dist_version("ptzcbf-bench"), "ptzcbf-bench-source": source_fingerprint()}
    for dist in KEY_DISTRIBUTIONS:
        out[dist] = _dist_version(dist)
    for name in solvers:
        dist = reg.solver(name).distribution
        out[dist] = _dist_version(dist)
    for kind, name in (("scenarios", scenario), ("methods", method), *(("solvers", s) for s in solvers)):
        src = next((e.source for e in reg.entries(kind) if e.name == name), None)
        if src is not None and src not in ("api", "ptzcbf-bench"):
            out[f"plugin:{src}"] = _dist_version(src)
    if file:
        out["scenario-file"] = file_digest(file)[:16]
    return out
