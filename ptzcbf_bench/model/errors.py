"""One exception hierarchy for ptzcbf_bench.

Every error a user can cause is a :class:`PtzcbfError`. Bad arguments raise
:class:`InvalidArgument` (also a ``ValueError``) whose message names the argument
and echoes its value, in the style of Hypothesis' ``InvalidArgument``.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "ControllerFailure",
    "InvalidArgument",
    "NonFiniteError",
    "PluginError",
    "PtzcbfError",
    "ScenarioFileError",
    "ShapeError",
    "SolverFailure",
    "SolverUnavailable",
    "UnknownNameError",
]


def _short(value: Any, limit: int = 120) -> str:
    """``repr(value)`` on one line (an array's repr spans several), shortened to ``limit`` in the middle,
    so that both ends stay (a long path keeps its file name)."""
    text = " ".join(repr(value).split())
    if len(text) <= limit:
        return text
    head = (limit - 3) // 2
    return text[:head] + "..." + text[len(text) - (limit - 3 - head) :]


class PtzcbfError(Exception):
    """Base class of every error raised on purpose by ptzcbf_bench."""


class InvalidArgument(PtzcbfError, ValueError):
    """An argument has a wrong value.

    Parameters
    ----------
    name : str
        The argument's name as the user wrote it (``"T"``, ``"--set"``, ``"x0"``).
    value : object
        The offending value; it is echoed (shortened) in the message.
    reason : str
        What is wrong and, where possible, what to do instead.
    """

    def __init__(self, name: str, value: Any, reason: str) -> None:
        self.name = name
        self.value = value
        self.reason = reason
        super().__init__(f"{name}={_short(value)}: {reason}")

    def __reduce__(self) -> tuple[Any, ...]:  # picklable across processes and Dask workers
        return (type(self), (self.name, self.value, self.reason))


class ScenarioFileError(InvalidArgument):
    """A scenario file (TOML) is malformed: the message names the file, the key and what was expected.

    Attributes
    ----------
    file : str
        Path of the file.
    key : str
        Dotted key inside it (``"params.dt"``, ``"sweep.values[2]"``), or ``"<file>"`` /
        ``"<syntax>"`` for an unreadable file.
    """

    def __init__(self, file: str, key: str, value: Any, reason: str) -> None:
        self.file = str(file)
        self.key = key
        super().__init__(f"{self.file}: {key}", value, reason)

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.file, self.key, self.value, self.reason))


class ShapeError(InvalidArgument):
    """An array has the wrong shape (a function returned it, or a user passed it)."""


class NonFiniteError(InvalidArgument):
    """An array holds NaN or inf where finite numbers are required."""


class UnknownNameError(PtzcbfError, LookupError):
    """A registry lookup failed; the message lists what is available."""

    def __init__(self, kind: str, name: str, available: list[str]) -> None:
        self.kind = kind
        self.name = name
        self.available = sorted(available)
        listing = ", ".join(self.available) if self.available else "(none registered)"
        super().__init__(f"unknown {kind} {name!r}; available: {listing}")

    def __str__(self) -> str:  # LookupError would repr() the message otherwise
        return str(self.args[0])

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.kind, self.name, self.available))


class PluginError(PtzcbfError):
    """A plugin failed validation at registration, or raised while being imported."""


class SolverUnavailable(PtzcbfError):
    """A solver backend's package is not installed or cannot be imported."""


class SolverFailure(PtzcbfError):
    """A solver gave no usable answer and the failure policy is ``"raise"``."""


class ControllerFailure(PtzcbfError):
    """A controller could not produce an input at some step."""
