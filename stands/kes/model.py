"""The KES stand model as a Python object: names, units, state, energy accounts, ticks.

:class:`KesStandModel` owns the SI parameter vector of ``config/stands/kes.yaml``,
the state (rotor speed, lagged drive and brake torques, housing pressure,
bearing temperatures), the input vector (commands, the containment input and
the fault inputs) and the energy accumulators, and advances them with the
compiled kernels of ``stands/kes/model_kernels.py``.  It knows nothing about
cyclograms, the wire or the supervisor: the caller sets inputs by name (SI)
and gets log rows back (columns :data:`COLUMNS`, topics :data:`GROUPS`).

Energy account (columns on ``/model/energy``, J since :meth:`KesStandModel.reset`)::

    energy/kinetic_J(t) - energy/kinetic_J(0)
        = energy/drive_J - energy/brake_J - energy/bearing_J - energy/windage_J

closes to rounding (see the integrator notes in ``stands/kes/model_kernels.py``).
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from stands.kes import model_kernels as kern
from stands.kes.params import KesStandConfig, sensor_noise, supervisor_limits, to_vector

#: log row columns (name, unit, topic), the time column first
COLUMNS = kern.COLUMNS
#: column index by name
COL = kern.COL
#: (topic, ((name, unit), ...)) in row order after the time column
GROUPS = kern.GROUPS
#: command names in input-vector order (SI: N·m, -, N·m, Pa)
COMMANDS: tuple[str, ...] = ("drive/torque_setpoint", "drive/enable", "brake/torque_setpoint",
                             "vacuum/pressure_setpoint")
#: inputs the emulator sets (not commands: no cyclogram owns them)
STAND_INPUTS: tuple[str, ...] = ("kes/containment_closed",)
#: fault inputs (0 = healthy): on/off, W into the DE bearing, m/s rms, share of brake torque lost
FAULTS: tuple[str, ...] = ("fault/vacuum_loss", "fault/bearing_heat_de", "fault/vibration_extra",
                           "fault/brake_failure")
#: every input in input-vector order
INPUTS: tuple[str, ...] = COMMANDS + STAND_INPUTS + FAULTS
#: SI units of :data:`INPUTS`
INPUT_UNITS: dict[str, str] = {"drive/torque_setpoint": "N·m", "drive/enable": "-",
                               "brake/torque_setpoint": "N·m", "vacuum/pressure_setpoint": "Pa",
                               "kes/containment_closed": "-", "fault/vacuum_loss": "-",
                               "fault/bearing_heat_de": "W", "fault/vibration_extra": "m/s",
                               "fault/brake_failure": "-"}
#: state names in state-vector order, with their SI units
STATE_NAMES: tuple[str, ...] = ("kes/speed", "drive/torque_state", "brake/torque_state",
                                "kes/housing_pressure", "kes/bearing_temp_de", "kes/bearing_temp_nde")
STATE_UNITS: tuple[str, ...] = ("rad/s", "N·m", "N·m", "Pa", "K", "K")
_INDEX = {name: i for i, name in enumerate(INPUTS)}
assert len(INPUTS) == kern.N_INPUTS and len(STATE_NAMES) == kern.N_STATES


class KesStandModel:
    """The KES stand advanced on a fixed tick.

    Args:
        cfg: Validated stand configuration (:func:`stands.kes.params.load_kes_stand_config`).
        dt: Control tick [s].

    Attributes:
        params: SI parameter vector (``stands.kes.params.P_*``).
        y: State vector (:data:`STATE_NAMES`).
        u: Input vector (:data:`INPUTS`).
        acc: Energy accumulators and the stop counter (``stands.kes.model_kernels.A_*``).
        tick_index: Ticks since :meth:`reset`.
    """

    def __init__(self, cfg: KesStandConfig, dt: float = 1e-3) -> None:
        if not dt > 0.0:
            raise ValueError(f"dt must be positive, got {dt!r}")
        self.cfg = cfg
        self.dt = float(dt)
        self.params = to_vector(cfg)
        self.substeps = int(cfg.numerics.substeps_per_tick)
        self.y = np.zeros(kern.N_STATES)
        self.u = np.zeros(kern.N_INPUTS)
        self.acc = np.zeros(kern.N_ACC)
        self.tick_index = 0
        self.reset()

    # ---- state -------------------------------------------------------------
    def reset(self, speed_rad_s: float = 0.0, pressure_Pa: float | None = None,
              temperatures_K: tuple[float, float] | None = None) -> None:
        """Put the stand in its initial state and clear the energy accounts.

        Drive and brake torques are zero, the drive disabled, the faults off,
        the containment closed, and the pressure setpoint holds the initial
        pressure.

        Args:
            speed_rad_s: Initial rotor speed [rad/s] (>= 0).
            pressure_Pa: Initial housing pressure [Pa]; default ``vacuum.initial_pressure_Pa``.
            temperatures_K: Initial (DE, NDE) bearing temperatures [K]; default ambient.
        """
        if speed_rad_s < 0.0:
            raise ValueError(f"the rotor turns one way only: speed_rad_s must be >= 0, got {speed_rad_s}")
        pr = self.cfg.vacuum.initial_pressure_Pa if pressure_Pa is None else float(pressure_Pa)
        t_amb = self.cfg.bearings.ambient_temperature_K
        tde, tnde = (t_amb, t_amb) if temperatures_K is None else temperatures_K
        self.y[:] = (float(speed_rad_s), 0.0, 0.0, pr, float(tde), float(tnde))
        self.u[:] = 0.0
        self.u[kern.U_PRESSURE_SET] = pr
        self.u[kern.U_CONTAINMENT] = 1.0
        self.acc[:] = 0.0
        self.tick_index = 0

    @property
    def t(self) -> float:
        """Model time [s] (tick index times dt)."""
        return self.tick_index * self.dt

    def state(self) -> dict[str, float]:
        """The states by name (:data:`STATE_NAMES`), SI."""
        return {n: float(v) for n, v in zip(STATE_NAMES, self.y)}

    def set_input(self, name: str, value: float) -> None:
        """Set a command, the containment input or a fault input (SI) for the following ticks.

        Raises:
            KeyError: Unknown input name (the message lists the valid ones).
        """
        try:
            self.u[_INDEX[name]] = float(value)
        except KeyError:
            raise KeyError(f"unknown input {name!r}; inputs are {', '.join(INPUTS)}") from None

    def set_inputs(self, values: Mapping[str, float]) -> None:
        """Set several inputs at once (see :meth:`set_input`)."""
        for name, value in values.items():
            self.set_input(name, value)

    def input(self, name: str) -> float:
        """Current value of an input (SI)."""
        return float(self.u[_INDEX[name]])

    def energy(self) -> dict[str, float]:
        """The energy account now [J]: the ``energy/*`` columns by name."""
        row = self.initial_row()
        return {name: float(row[COL[name]]) for name, _unit in kern._ENERGY}

    @property
    def limits(self) -> dict[str, float]:
        """Supervisor alarm/trip levels in SI (:func:`stands.kes.params.supervisor_limits`)."""
        return supervisor_limits(self.cfg)

    @property
    def sensor_noise(self) -> dict[str, tuple[float, float]]:
        """Noise std and resolution per measurement, SI (:func:`stands.kes.params.sensor_noise`)."""
        return sensor_noise(self.cfg)

    # ---- time --------------------------------------------------------------
    def initial_row(self) -> np.ndarray:
        """The log row of the current state, without advancing."""
        row = np.zeros(kern.N_COLS)
        kern.write_row(self.t, self.y, self.u, self.params, self.acc, row)
        return row

    def step(self, commands: Mapping[str, float] | None = None, row: np.ndarray | None = None) -> np.ndarray:
        """Advance one tick.

        Args:
            commands: Inputs to set first (by name, SI); the others keep their values.
            row: Optional float64 buffer of ``len(COLUMNS)`` to fill.

        Returns:
            The log row at the end of the tick.
        """
        if commands:
            self.set_inputs(commands)
        if row is None:
            row = np.zeros(kern.N_COLS)
        kern.tick(self.t, self.dt, self.substeps, self.y, self.u, self.params, self.acc, row)
        self.tick_index += 1
        return row

    def advance(self, n: int, commands: Mapping[str, float] | None = None,
                out: np.ndarray | None = None) -> np.ndarray:
        """Advance ``n`` ticks with the inputs held (one compiled loop).

        Args:
            n: Number of ticks.
            commands: Inputs to set first (by name, SI).
            out: Optional ``(>= n, len(COLUMNS))`` float64 buffer.

        Returns:
            The rows ``out[:n]``.
        """
        if commands:
            self.set_inputs(commands)
        n = int(n)
        if out is None:
            out = np.zeros((n, kern.N_COLS))
        kern.run_ticks(n, self.tick_index, self.dt, self.substeps, self.y, self.u, self.params, self.acc, out)
        self.tick_index += n
        return out[:n]

    def warm_up(self) -> None:
        """Compile (or load from cache) every kernel before a timed loop starts."""
        saved = (self.y.copy(), self.u.copy(), self.acc.copy(), self.tick_index)
        self.advance(1)
        self.initial_row()
        kern.rotor_rates(self.y, self.u, self.params)
        self.y[:], self.u[:], self.acc[:], self.tick_index = saved
