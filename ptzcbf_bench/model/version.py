"""The package version: the one source (``pyproject.toml`` reads it from here); installed versions of others."""

from __future__ import annotations

from collections.abc import Iterable

__version__ = "0.1.0"


def package_versions(dists: Iterable[str]) -> dict[str, str]:
    """Installed version of each distribution (``"not installed"`` when absent), for results' records."""
    import importlib.metadata

    out = {}
    for dist in dists:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out
