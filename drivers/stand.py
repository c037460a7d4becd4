"""The ``Stand`` interface: the one thing the loop talks to, real, emulated or in-process.

Lifecycle (in the spirit of ros2_control's hardware interfaces)::

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE
         ^                           |  ^                      |
         +-------- shutdown() -------+  +----- deactivate() ---+   (also on a trip)

* UNCONFIGURED: nothing is open.
* INACTIVE: communication is up; :meth:`Stand.read` returns measurements;
  :meth:`Stand.write` refuses commands (:class:`~foundation.errors.DriverError`).
* ACTIVE: power enabled; commands are accepted.  :meth:`Stand.deactivate`
  puts the stand in its safe state first.

A read or write error is a trip: the implementation applies
:meth:`Stand.safe_state`, goes to INACTIVE and raises ``DriverError``.

Commands have one owner at a time (a cyclogram step, a controller, the
supervisor in a trip): :meth:`Stand.claim` fails when a second owner claims a
command, at configuration time, not mid-run.

The safe state of the A7V/ZM44 + KES stand: displacement to minimum, relief
valve open (vented), EM disabled, heartbeat stopped (:data:`SAFE_COMMANDS`);
a stand of another kind sets :attr:`Stand.safe_commands`, and
:meth:`Stand.hold_safe` applies safe-state commands that change during the
safe stop (the KES stand's brake torque within its rated power).
"""
from __future__ import annotations

import enum
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from drivers.signals import SignalSpec, SignalTable
from foundation.errors import DriverError


class Lifecycle(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"


#: commands of the safe state (SI); the heartbeat is stopped by not sending it
SAFE_COMMANDS: dict[str, float] = {
    "a7v/displacement_setpoint": 0.2,
    "valve/relief_active": 0.0,
    "em/enable": 0.0,
    "em/speed_setpoint": 0.0,
}


@dataclass
class Measurements:
    """The newest value of every measured signal and its age [s] (NaN value, inf age: never received)."""

    table: SignalTable
    age_s: np.ndarray

    def __getitem__(self, name: str) -> float:
        return self.table[name]

    def age(self, name: str) -> float:
        return float(self.age_s[self.table.index[name]])


class Stand(ABC):
    """Base of every stand implementation (see the module docstring for the lifecycle).

    Args:
        signals: the stand's signal table (measured and command signals).
    """

    #: the commands of this stand's safe state (SI); a stand of another kind overrides it
    safe_commands: Mapping[str, float] = SAFE_COMMANDS

    def __init__(self, signals: tuple[SignalSpec, ...]):
        self.state = Lifecycle.UNCONFIGURED
        self.measured = tuple(s for s in signals if s.kind == "measured")
        self.commands = tuple(s for s in signals if s.kind == "command")
        self._owners: dict[str, str] = {}
        self._command_names = {s.name for s in self.commands}

    # ---- ownership -----------------------------------------------------------
    def claim(self, command: str, owner: str) -> None:
        """Make ``owner`` the only writer of ``command``; a second claimant fails."""
        if command not in self._command_names:
            raise DriverError(f"'{command}' is not a command of this stand")
        held = self._owners.get(command)
        if held is not None and held != owner:
            raise DriverError(f"'{command}' is already owned by '{held}'; '{owner}' cannot claim it")
        self._owners[command] = owner

    def owner(self, command: str) -> str | None:
        return self._owners.get(command)

    # ---- lifecycle -------------------------------------------------------------
    def configure(self) -> None:
        """UNCONFIGURED -> INACTIVE: open communication."""
        self._require(Lifecycle.UNCONFIGURED, "configure")
        self._on_configure()
        self.state = Lifecycle.INACTIVE

    def activate(self) -> None:
        """INACTIVE -> ACTIVE: enable power, accept commands."""
        self._require(Lifecycle.INACTIVE, "activate")
        self._on_activate()
        self.state = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        """ACTIVE -> INACTIVE, through the safe state."""
        if self.state is Lifecycle.ACTIVE:
            self.safe_state()
            self._on_deactivate()
            self.state = Lifecycle.INACTIVE

    def shutdown(self) -> None:
        """Any state -> UNCONFIGURED (safe state first when active)."""
        self.deactivate()
        if self.state is Lifecycle.INACTIVE:
            self._on_shutdown()
        self.state = Lifecycle.UNCONFIGURED

    def __enter__(self) -> "Stand":
        self.configure()
        return self

    def __exit__(self, *exc) -> None:
        self.shutdown()

    # ---- the tick ----------------------------------------------------------------
    def read(self, t: float, period: float) -> Measurements:
        """Newest measurements (INACTIVE or ACTIVE)."""
        if self.state is Lifecycle.UNCONFIGURED:
            raise DriverError("read() before configure()")
        return self._read(t, period)

    def write(self, t: float, period: float, commands: Mapping[str, float]) -> None:
        """Send commands (ACTIVE only); unknown names are refused."""
        if self.state is not Lifecycle.ACTIVE:
            raise DriverError(f"write() refused: the stand is {self.state.value}, not active")
        if not commands.keys() <= self._command_names:
            raise DriverError(f"not commands of this stand: {sorted(set(commands) - self._command_names)}")
        self._write(t, period, commands)

    def compiled_wire(self, commands: tuple[str, ...]):
        """This stand's read and write as kernels for a compiled run of ticks (``rig.run_compiled``;
        ``commands``: the loop's command names in its vector's order), or None: the loop calls
        :meth:`read` and :meth:`write` (the default)."""
        return None

    def safe_state(self) -> None:
        """Apply the safe state now (any state but UNCONFIGURED)."""
        if self.state is not Lifecycle.UNCONFIGURED:
            self._safe_state(self.safe_commands)

    def hold_safe(self, commands: Mapping[str, float]) -> None:
        """During a safe stop (INACTIVE): apply safe-state commands that change as the stand slows down,
        e.g. a brake torque kept within the brake's rated power. Only names of :attr:`safe_commands`."""
        if self.state is Lifecycle.UNCONFIGURED:
            raise DriverError("hold_safe() before configure()")
        unknown = set(commands) - set(self.safe_commands)
        if unknown:
            raise DriverError(f"not safe-state commands of this stand: {sorted(unknown)}")
        self._safe_state(commands)

    def _require(self, state: Lifecycle, what: str) -> None:
        if self.state is not state:
            raise DriverError(f"{what}() needs the stand {state.value}, it is {self.state.value}")

    # ---- for implementations -------------------------------------------------------
    @abstractmethod
    def _on_configure(self) -> None: ...

    def _on_activate(self) -> None:
        pass

    def _on_deactivate(self) -> None:
        pass

    def _on_shutdown(self) -> None:
        pass

    @abstractmethod
    def _read(self, t: float, period: float) -> Measurements: ...

    @abstractmethod
    def _write(self, t: float, period: float, commands: Mapping[str, float]) -> None: ...

    @abstractmethod
    def _safe_state(self, commands: Mapping[str, float]) -> None: ...
