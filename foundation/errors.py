"""The one exception hierarchy of the rig, written down once.

Every error a user can cause or meet derives from :class:`RigError` and
carries the process exit code the command line returns for it
(DESIGN.md, "Command line")::

    RigError                 exit 1   anything else that went wrong in the rig
    ├── ConfigError          exit 2   bad input: config, cyclogram, arguments
    │   └── CyclogramError   exit 2   ... in a cyclogram file or step text
    ├── DriverError          exit 3   hardware or communication failure
    ├── SafetyTrip           exit 1   the supervisor stopped the run
    └── CheckFailed          exit 1   the run completed but a check failed

Messages name the file, the line and the field and say what was expected::

    config/stands/a7v.yaml:12: a7v.displacement_max_cm3: Input should be
    greater than 0 (got -5); expected: maximum displacement [cm^3]

All exceptions pickle with their attributes, so they can cross the process
boundary to the logger and the emulator.
"""
from __future__ import annotations

from os import PathLike
from typing import Any, Mapping

__all__ = [
    "RigError",
    "ConfigError",
    "CyclogramError",
    "DriverError",
    "SafetyTrip",
    "CheckFailed",
    "exit_code_for",
]


class RigError(Exception):
    """Base class of every error the rig raises on purpose.

    Attributes:
        exit_code: Process exit code the CLI returns when this error ends a
            command (class attribute; see DESIGN.md "Command line").
    """

    exit_code: int = 1


class ConfigError(RigError):
    """Bad input: a config file, a cyclogram or an argument.

    ``str(err)`` is ``"{path}:{line}: {field}: {message}"`` with the hint, if
    any, on the next line.  Parts that are unknown are left out: a missing
    file has no line (``"{path}: {message}"``), an error about the whole
    document has no field.

    Args:
        path: The file (or ``"<text>"``, ``"<args>"``) the input came from.
        line: 1-based line of the offending key or step; ``None`` or ``0`` if
            the error is not about one line (missing file, empty file).
        field: Dotted path of the offending field, e.g.
            ``"a7v.displacement_max_cm3"`` or ``"steps[2].until"``; ``""`` if
            the error is about the file as a whole.
        message: What is wrong and what was expected.
        hint: Optional extra help: valid examples, close matches, more errors.
    """

    exit_code = 2

    def __init__(
        self,
        path: str | PathLike[str],
        line: int | None,
        field: str,
        message: str,
        hint: str = "",
    ) -> None:
        self.path = str(path)
        self.line = line
        self.field = field
        self.message = message
        self.hint = hint
        super().__init__(self.__str__())

    @property
    def location(self) -> str:
        """``"path:line: field"`` (unknown parts left out)."""
        loc = self.path
        if self.line:
            loc += f":{self.line}"
        if self.field:
            loc += f": {self.field}"
        return loc

    def __str__(self) -> str:
        text = f"{self.location}: {self.message}"
        if self.hint:
            text += "\n" + self.hint
        return text

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (self.path, self.line, self.field, self.message, self.hint))


class CyclogramError(ConfigError):
    """A cyclogram file or a step text is wrong (same fields as ConfigError)."""


class DriverError(RigError):
    """Hardware or communication failure (CAN, Modbus, the emulator process)."""

    exit_code = 3


class SafetyTrip(RigError):
    """The safety supervisor stopped the run (a limit, the e-stop, heartbeat).

    Args:
        message: Human-readable description of the trip.
        cause: Short machine-readable cause, e.g. ``"hst/pressure>max"``.
        values: The values that caused the trip, ``{signal: SI value}``.
    """

    exit_code = 1

    def __init__(
        self, message: str = "", *, cause: str = "", values: Mapping[str, float] | None = None
    ) -> None:
        self.message = message
        self.cause = cause
        self.values: dict[str, float] = dict(values or {})
        super().__init__(message)

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuild_trip, (type(self), self.message, self.cause, self.values))


def _rebuild_trip(
    cls: type[SafetyTrip], message: str, cause: str, values: dict[str, float]
) -> SafetyTrip:
    return cls(message, cause=cause, values=values)


class CheckFailed(RigError):
    """The run completed but a check (a step timeout, a KPI, a limit) failed."""

    exit_code = 1


def exit_code_for(exc: BaseException) -> int:
    """Return the CLI exit code for an exception.

    Args:
        exc: Any exception.

    Returns:
        ``exc.exit_code`` for a :class:`RigError`; 1 for anything else (an
        unexpected failure is never reported as success or as bad input).
    """
    return int(getattr(exc, "exit_code", 1)) if isinstance(exc, RigError) else 1
