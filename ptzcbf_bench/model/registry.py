"""The plugin registry: methods, solvers, systems, scenarios and properties.

Everything, built-ins included, arrives through entry points in the groups ``ptzcbf_bench.<kind>``.
A plugin is validated when it registers; one whose import raises is kept aside as *broken* with its
error, so one bad package neither hides the others nor crashes ``ptzcbf-bench list``.
``PTZCBF_BENCH_DISABLE_PLUGINS=1`` loads only ptzcbf_bench's own entry points.
"""

from __future__ import annotations

import importlib.metadata
import os
from dataclasses import dataclass
from typing import Any

from ptzcbf_bench.model.errors import PluginError, UnknownNameError

__all__ = ["DISABLE_ENV", "KINDS", "OWN_DISTRIBUTION", "Registry", "loaded_registry", "registry"]

DISABLE_ENV = "PTZCBF_BENCH_DISABLE_PLUGINS"
OWN_DISTRIBUTION = "ptzcbf-bench"
KINDS = ("methods", "solvers", "systems", "scenarios", "properties")
_SINGULAR = {**{kind: kind[:-1] for kind in KINDS}, "properties": "property"}


@dataclass(frozen=True)
class Entry:
    """A registered plugin."""

    kind: str
    name: str
    obj: Any
    source: str
    """Distribution that provided it (``ptzcbf-bench`` for built-ins) or ``"api"``."""


def _is_subclass(obj: Any, base: type) -> bool:
    return isinstance(obj, type) and issubclass(obj, base)


def _validate(kind: str, name: str, obj: Any) -> None:
    """Check a plugin against its kind's contract; raise PluginError naming what is missing."""
    from ptzcbf_bench.model.method import Method
    from ptzcbf_bench.model.scenario import Scenario
    from ptzcbf_bench.model.solver import SolverBackend
    from ptzcbf_bench.model.system import ControlAffineSystem

    def need(cond: bool, what: str) -> None:
        if not cond:
            raise PluginError(f"{_SINGULAR[kind]} plugin {name!r} ({obj!r}): {what}")

    if kind == "methods":
        need(_is_subclass(obj, Method), "must be a subclass of ptzcbf_bench.Method")
    elif kind == "solvers":
        need(_is_subclass(obj, SolverBackend), "must be a subclass of ptzcbf_bench.solvers.SolverBackend")
        for attr in ("module", "distribution"):
            need(isinstance(getattr(obj, attr, None), str), f"class attribute {attr!r} (str) is missing")
    if kind in ("methods", "solvers"):
        need(
            getattr(obj, "__abstractmethods__", None) == frozenset(),
            f"has unimplemented abstract methods {sorted(getattr(obj, '__abstractmethods__', ()))}",
        )
    elif kind == "systems":
        need(_is_subclass(obj, ControlAffineSystem), "must be a subclass of ptzcbf_bench.ControlAffineSystem")
        for attr in ("state_names", "input_names"):
            need(isinstance(getattr(obj, attr, None), tuple), f"class attribute {attr!r} (tuple) is missing")
    elif kind == "scenarios":
        need(isinstance(obj, Scenario), "must be a ptzcbf_bench.Scenario instance")
    elif kind == "properties":
        need(callable(obj), "must be callable")
    if kind != "properties":
        need(
            getattr(obj, "name", None) == name,
            f"its .name {getattr(obj, 'name', None)!r} must equal the entry point name {name!r}",
        )


class Registry:
    """Plugins by kind and name.

    Parameters
    ----------
    load_entry_points : bool, default True
        Discover installed plugins. ``False`` gives an empty registry (tests).
    """

    def __init__(self, load_entry_points: bool = True) -> None:
        self._entries: dict[str, dict[str, Entry]] = {k: {} for k in KINDS}
        self._broken: dict[tuple[str, str], str] = {}
        # each kind's entry points are imported on its first use (a command that needs scenarios only imports no
        # property, hence no Hypothesis or scipy.optimize); which distributions count is decided now
        self._lazy = load_entry_points
        self._loaded: set[str] = set()
        self._own_only = os.environ.get(DISABLE_ENV, "").strip().lower() not in ("", "0", "false", "no")
        self._every: Any = None

    @property
    def broken(self) -> dict[tuple[str, str], str]:
        """``(kind, name) -> why`` for every entry point whose import or validation failed (loads every kind not
        loaded yet, unless made with ``load_entry_points=False``)."""
        for kind in KINDS:
            self._load(kind)
        return self._broken

    def load_entry_points(self) -> None:
        """Register every entry point of the ``ptzcbf_bench.*`` groups not registered yet (each kind once)."""
        for kind in KINDS:
            self._load(kind, force=True)

    def _load(self, kind: str, force: bool = False) -> None:
        """Register the entry points of group ``ptzcbf_bench.<kind>`` on the kind's first use (once)."""
        if kind in self._loaded or not (self._lazy or force):
            return
        self._loaded.add(kind)
        if self._every is None:
            self._every = importlib.metadata.entry_points()  # one scan of the installed distributions
        for ep in sorted(self._every.select(group=f"ptzcbf_bench.{kind}"), key=lambda e: e.name):
            dist = ep.dist.name if ep.dist is not None else "unknown"
            if self._own_only and _norm(dist) != OWN_DISTRIBUTION:
                continue
            try:
                obj = ep.load()
            except Exception as exc:  # noqa: BLE001 - a third party's import error must not take the registry down
                self._broken[(kind, ep.name)] = f"import of {ep.value!r} from {dist} raised {exc!r}"
                continue
            try:
                self._register(kind, ep.name, obj, source=dist, replace=False)
            except PluginError as exc:
                self._broken[(kind, ep.name)] = str(exc)

    def register(self, kind: str, name: str, obj: Any, *, source: str = "api", replace: bool = False) -> None:
        """Validate and add a plugin.

        Raises
        ------
        PluginError
            If the plugin breaks its kind's contract, or the name is taken (unless ``replace``).
        """
        if kind not in KINDS:
            raise UnknownNameError("plugin kind", kind, list(KINDS))
        self._load(kind)  # an installed plugin of this name is found first, as with an eager load
        self._register(kind, name, obj, source=source, replace=replace)

    def _register(self, kind: str, name: str, obj: Any, *, source: str, replace: bool) -> None:
        _validate(kind, name, obj)
        if name in self._entries[kind] and not replace:
            prev = self._entries[kind][name]
            raise PluginError(f"{_SINGULAR[kind]} {name!r} is already registered by {prev.source}")
        self._entries[kind][name] = Entry(kind, name, obj, source)

    def unregister(self, kind: str, name: str) -> None:
        """Remove a plugin (no error if absent)."""
        self._load(kind)
        self._entries[kind].pop(name, None)

    def get(self, kind: str, name: str) -> Any:
        """The plugin object; :class:`UnknownNameError` lists the available names."""
        if kind not in KINDS:
            raise UnknownNameError("plugin kind", kind, list(KINDS))
        self._load(kind)
        try:
            return self._entries[kind][name].obj
        except KeyError:
            if (kind, name) in self._broken:
                raise PluginError(f"{_SINGULAR[kind]} {name!r} failed to load: {self._broken[(kind, name)]}") from None
            raise UnknownNameError(_SINGULAR[kind], name, list(self._entries[kind])) from None

    def names(self, kind: str) -> list[str]:
        """Registered names of one kind, sorted."""
        self._load(kind)
        return sorted(self._entries[kind])

    def entries(self, kind: str) -> list[Entry]:
        """Registered entries of one kind, sorted by name."""
        return [self._entries[kind][n] for n in self.names(kind)]

    # convenience lookups -----------------------------------------------------------
    def method(self, name: str) -> Any:
        return self.get("methods", name)

    def solver(self, name: str) -> Any:
        return self.get("solvers", name)

    def system(self, name: str) -> Any:
        return self.get("systems", name)

    def scenario(self, name: str) -> Any:
        return self.get("scenarios", name)


def _norm(dist: str) -> str:
    return dist.lower().replace("_", "-").replace(".", "-")


_REGISTRY: Registry | None = None


def registry(reload: bool = False) -> Registry:
    """The process-wide registry, loaded from entry points on first use."""
    global _REGISTRY
    if _REGISTRY is None or reload:
        _REGISTRY = Registry()
    return _REGISTRY


def loaded_registry() -> Registry | None:
    """The process-wide registry if something has loaded it (with any plugins registered through the
    API), else None; loads nothing."""
    return _REGISTRY


def reset_registry() -> None:
    """Drop the process-wide registry (the next :func:`registry` call reloads)."""
    global _REGISTRY
    _REGISTRY = None
