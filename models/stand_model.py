"""The A7V/ZM44 + KES stand model as a Python object: names, units, state, ticks.

:class:`StandModel` owns the SI parameter vector, the state of the full and
simplified models, the energy accumulators and the scratch buffers, and
advances them with the compiled kernels of ``models/stand_tick.py``.  It knows
nothing about cyclograms or logs: the caller passes commands in (by name or as
the input vector) and gets log rows back (columns :data:`COLUMNS`).
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from models import stand_a7v as kern
from models.stand_a7v_ros2 import make_work
from models import stand_tick as tk
from models.stand_params import StandConfig, check_consistency, compensator_setpoint_Pa, to_vector

#: log row columns (name, unit, topic), the time column first
COLUMNS = tk.COLUMNS
COL = tk.COL
GROUPS = tk.GROUPS
#: command names in input-vector order
COMMANDS: tuple[str, ...] = tuple(name for name, _unit in tk._CMD)
STATE_NAMES = ("a7v/spool_position", "a7v/spool_velocity", "a7v/piston_position", "a7v/piston_velocity",
               "a7v/control_pressure", "hst/pressure", "em/speed", "kes1/speed")


class StandModel:
    """Full (Eq. 11) and simplified stand models advanced on a fixed tick.

    Args:
        cfg: validated stand configuration.
        dt: control tick [s].
    """

    def __init__(self, cfg: StandConfig, dt: float = 1e-3):
        bad = check_consistency(cfg)
        if bad:
            field, msg = bad[0]
            raise ValueError(f"{field}: {msg}")
        self.cfg = cfg
        self.dt = float(dt)
        self.params = to_vector(cfg)
        self.substeps = cfg.numerics.substeps_per_tick
        self.jac_every = cfg.numerics.jacobian_every_substeps
        self.y = np.zeros(kern.N_STATES)
        self.ws = np.zeros(2)
        self.acc = np.zeros(kern.N_ACC)
        self.u = np.zeros(kern.N_INPUTS)
        self.work = make_work()
        self._scratch = tk.make_scratch()
        self.tick_index = 0
        self._du = np.zeros(kern.N_INPUTS)
        self._ramp_left = np.zeros(kern.N_INPUTS, dtype=np.int64)
        self._empty_i = np.zeros(0, dtype=np.int64)
        self._empty_f = np.zeros(0)
        self.reset()

    # ---- state -------------------------------------------------------------
    def reset(self, speeds_rad_s: Mapping[str, float] | None = None) -> None:
        """Put the stand at rest: spool on its spring, piston at k_max, circuit at 0 Pa.

        Args:
            speeds_rad_s: optional initial ``em/speed`` and ``kes1/speed`` [rad/s].
        """
        cv, pc = self.cfg.control_valve, self.cfg.control_piston
        self.y[:] = 0.0
        self.y[kern.S_XPL] = cv.spring_contact_mm * 1e-3
        self.y[kern.S_XC] = pc.stroke_mm * 1e-3
        if speeds_rad_s:
            self.y[kern.S_WE] = speeds_rad_s.get("em/speed", 0.0)
            self.y[kern.S_WK] = speeds_rad_s.get("kes1/speed", 0.0)
        self.ws[:] = (self.y[kern.S_WE], self.y[kern.S_WK])
        self.acc[:] = 0.0
        self.u[:] = 0.0
        self.u[kern.U_DISP_SET] = self.cfg.a7v.k_max
        self.acc[kern.ACC_LIMITER] = self.cfg.a7v.k_max
        self.tick_index = 0
        self._ramp_left[:] = 0

    @property
    def t(self) -> float:
        """Model time [s] (tick index times dt)."""
        return self.tick_index * self.dt

    def state(self) -> dict[str, float]:
        """The 8 states of Eq. 11 by name, SI."""
        return {n: float(v) for n, v in zip(STATE_NAMES, self.y)}

    def set_command(self, name: str, value: float) -> None:
        """Set a command (SI) for the following ticks; cancels a ramp of that command."""
        j = COMMANDS.index(name)
        self.u[j] = float(value)
        self._ramp_left[j] = 0

    def ramp_command(self, name: str, target: float, ticks: int) -> None:
        """Ramp a command linearly to ``target`` over ``ticks`` ticks."""
        j = COMMANDS.index(name)
        ticks = max(1, int(ticks))
        self._du[j] = (float(target) - self.u[j]) / ticks
        self._ramp_left[j] = ticks

    def command(self, name: str) -> float:
        return float(self.u[COMMANDS.index(name)])

    @property
    def compensator_setpoint_Pa(self) -> float:
        """Pressure the hydromechanical control holds [Pa] (from the spool geometry)."""
        return compensator_setpoint_Pa(self.cfg)

    # ---- time --------------------------------------------------------------
    def initial_row(self) -> np.ndarray:
        """The log row of the current state, without advancing."""
        row = np.zeros(tk.N_COLS)
        tk.write_row(self.t, self.y, self.ws, self.u, self.params, self.acc, row, self._scratch)
        return row

    def advance(self, n: int, out: np.ndarray, condition=None) -> tuple[int, bool]:
        """Advance up to ``n`` ticks, writing rows into ``out[:k]``.

        Args:
            n: ticks to run at most (``out`` must have at least n rows).
            out: (>= n, len(COLUMNS)) float64 row buffer.
            condition: a :class:`realtime.condition_kernel.LoweredCondition`;
                the run stops on the first tick where it holds.

        Returns:
            (ticks done, whether the condition fired).
        """
        c = condition
        if c is None or c.n_terms == 0:
            ei, ef = self._empty_i, self._empty_f
            k, fired = tk.run_ticks(n, self.tick_index, self.dt, self.substeps, self.jac_every,
                                    self.y, self.ws, self.u, self._du, self._ramp_left,
                                    self.params, self.acc, self.work, self._scratch, out, False,
                                    ei, ei, ei, ef, ei, False, ei, ef, ef, ei)
        else:
            k, fired = tk.run_ticks(n, self.tick_index, self.dt, self.substeps, self.jac_every,
                                    self.y, self.ws, self.u, self._du, self._ramp_left,
                                    self.params, self.acc, self.work, self._scratch, out, True,
                                    c.col, c.fn, c.op, c.thr, c.hold, c.join_or,
                                    c.held, c.rate, c.prev, c.seen)
        self.tick_index += int(k)
        return int(k), bool(fired)

    def warm_up(self) -> None:
        """Compile (or load from cache) every kernel before a timed loop starts."""
        saved = (self.y.copy(), self.ws.copy(), self.acc.copy(), self.u.copy(), self.tick_index)
        out = np.zeros((1, tk.N_COLS))
        self.advance(1, out)
        self.initial_row()
        self.y[:], self.ws[:], self.acc[:], self.u[:], self.tick_index = saved
