"""Plugins named on the command line: a registry name, or an import path ``module:obj``.

Every subcommand takes ``--method module:Class``, ``--solver module:Class`` and ``--scenario module:obj``
beside registered names, so an unregistered plugin of the user's reaches the command line:
:func:`plugin_name` for the commands that look plugins up by name, :func:`plugin_class` for ``verify``.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from ptzcbf_bench.model.errors import InvalidArgument, PluginError, PtzcbfError
from ptzcbf_bench.model.registry import _SINGULAR, Registry

__all__ = ["import_object", "is_import_path", "plugin_class", "plugin_name"]


def is_import_path(value: Any) -> bool:
    """``module:obj`` (not a scenario file, not an existing path)."""
    if not isinstance(value, str) or ":" not in value or value.endswith(".toml"):
        return False
    module, _, attr = value.partition(":")
    return bool(module.strip() and attr.strip()) and not Path(value).exists()


def import_object(value: str, what: str) -> Any:
    """The object ``module:attr`` names (``attr`` may be dotted); :class:`InvalidArgument` naming ``what``."""
    mod_name, _, attr = value.partition(":")
    try:
        obj: Any = importlib.import_module(mod_name.strip())
        for part in attr.strip().split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise InvalidArgument(what, value, f"cannot import it ({type(exc).__name__}: {exc})") from None
    except Exception as exc:  # noqa: BLE001 - the user's module raised while importing: still one line
        raise InvalidArgument(what, value, f"importing it raised {type(exc).__name__}: {exc}") from None
    return obj


def plugin_class(reg: Registry, kind: str, value: Any, base: type) -> Any:
    """The class a ``--method``/``--solver`` value names: a registry name, ``module:Class`` (dotted), or the class."""
    what = _SINGULAR.get(kind, kind)
    if isinstance(value, str) and ":" in value:
        value = import_object(value, what)
    elif isinstance(value, str):
        return reg.get(kind, value)
    if isinstance(value, type) and issubclass(value, base):
        return value
    expected = f"expected a registered {what} name, module:Class, or a {base.__name__} subclass"
    raise InvalidArgument(what, value, expected)


def plugin_name(reg: Registry, kind: str, value: str, flag: str | None = None) -> str:
    """A name ``reg`` resolves for ``value``: a registered name as it is; ``module:obj`` imported,
    checked against its kind's contract (a :class:`~ptzcbf_bench.Method` or
    :class:`~ptzcbf_bench.SolverBackend` subclass, a :class:`~ptzcbf_bench.Scenario` or a function
    of no arguments returning one) and registered in ``reg`` under its own ``name``.

    Raises :class:`InvalidArgument` naming ``flag`` (default ``--method`` ...) when it cannot be
    imported, is not of its kind, or its ``name`` is already another plugin's (a subclass that kept
    its parent's ``name``: give it one of its own). Calling it again with the same value is cheap.
    """
    if not is_import_path(value):
        return value
    what = _SINGULAR.get(kind, kind)
    flag = flag or f"--{what}"
    obj = import_object(value, flag)
    if kind == "scenarios":
        from ptzcbf_bench.model.scenario import Scenario

        if not isinstance(obj, Scenario) and callable(obj) and not isinstance(obj, type):
            try:
                obj = obj()
            except Exception as exc:  # noqa: BLE001 - the user's factory: one line
                raise InvalidArgument(flag, value, f"calling it raised {type(exc).__name__}: {exc}") from None
        if not isinstance(obj, Scenario):
            raise InvalidArgument(flag, value, f"expected a Scenario (or a function returning one), got {obj!r}")
    name = getattr(obj, "name", None)
    if not isinstance(name, str) or not name:
        raise InvalidArgument(flag, value, f"{obj!r} has no name (a class attribute name = '...')")
    try:
        if reg.get(kind, name) is obj:
            return name
    except PtzcbfError:  # not registered (or broken): register it below
        pass
    if name in reg.names(kind):
        raise InvalidArgument(
            flag,
            value,
            f"its name {name!r} is already the registered {what} {name!r}; give it a name of its own",
        )
    try:
        reg.register(kind, name, obj, source="api")
    except PluginError as exc:
        raise InvalidArgument(flag, value, str(exc)) from None
    return name
