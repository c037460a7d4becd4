"""The KES stand supervisor's per-tick kernel: every limit of its table in one compiled call.

:func:`evaluate` takes the KES stand's newest measurements (values and ages,
in the order of the stand's signal table) and the limit table as arrays, and

1. computes the monitored quantities ``q`` (:data:`QUANTITIES`): the rotor
   speed, its kinetic energy ``E = 1/2 J w^2``, the filtered rate of rise of
   ``E`` and the predicted energy ``E + max(dE/dt, 0) h_E``, the housing
   pressure, both bearing temperatures, the vibration, the measured brake
   power, the largest ratio of a watched signal's age to its limit, and the
   binary inputs (e-stop, containment open, the stand's heartbeat-lost flag,
   the stand in its own safe stop, ``stand/state == 3``);
2. moves the level of every row with the level machine shared with the A7V
   stand, :func:`rig.supervisor_kernel.step_levels` (persistence counted in
   ticks per level, one level down through the hysteresis, level 3 latches).

The energy rate is a first-order filtered finite difference,
``r += (dE/dt - r) dt / (tau + dt)``.  Its time constant is longer than the
A7V's (``tau_rate`` 0.5 s, set by :class:`stands.kes.supervisor.KesSupervisor`):
the encoder's 0.5 rpm noise differentiated at 1 kHz is ~0.44 MW of raw
``J w dw/dt`` noise at 8000 rpm; filtered over 0.5 s and looked 2 s ahead it
is ~28 kJ (1 sigma), under 1 % of the trip energy, while the rotor's own time
constants are 19 s and longer.  A speed that is not a number (never received)
leaves the filter as it is and makes the energy rows NaN (their level holds;
the signal-age row stops the run).  Units: SI throughout (rad/s, J, W, Pa, K,
m/s).
"""
from __future__ import annotations


import numpy as np
from numba import njit

from rig.supervisor_kernel import _val, status_flags, step_levels, worst_age_ratio

__all__ = ["QUANTITIES", "Q", "N_Q", "SIG_NAMES", "SIG", "N_SIG", "P_NAMES", "P", "N_P", "N_STATE", "evaluate"]

#: monitored quantities (name, SI unit)
QUANTITIES = (
    ("kes/speed", "rad/s"), ("kes/energy", "J"), ("kes/energy_rate", "W"), ("kes/energy_predicted", "J"),
    ("kes/housing_pressure", "Pa"), ("kes/bearing_temp_de", "K"), ("kes/bearing_temp_nde", "K"),
    ("kes/vibration", "m/s"), ("brake/power", "W"), ("signal_age", "-"), ("io/estop", "-"),
    ("kes/containment_open", "-"), ("stand/fault_heartbeat_lost", "-"), ("stand/safe_stop", "-"),
)
Q = {n: i for i, (n, _u) in enumerate(QUANTITIES)}
N_Q = len(QUANTITIES)
#: measured signals the kernel reads (index into the stand's table, -1: absent)
SIG_NAMES = ("kes/speed", "kes/housing_pressure", "kes/bearing_temp_de", "kes/bearing_temp_nde", "kes/vibration",
             "brake/power", "io/estop", "kes/containment_closed", "stand/fault_heartbeat_lost", "stand/state")
SIG = {n: i for i, n in enumerate(SIG_NAMES)}
N_SIG = len(SIG_NAMES)
#: parameters (SI): rotor inertia [kg m^2], rate filter time constant [s], energy horizon [s], status grace [s]
P_NAMES = ("J", "tau_rate", "h_energy", "t_grace")
P = {n: i for i, n in enumerate(P_NAMES)}
N_P = len(P_NAMES)
#: filter state: last E, E rate, initialised flag
N_STATE = 3


@njit(cache=True, error_model="numpy")
def evaluate(x, age, t, dt, sig, watched, age_lim, par, st, q, src, thr, hyst, persist, level, count):
    """One tick of the KES supervisor (see the module docstring).

    Args:
        x, age: measured values and their ages [s] (the stand's table order).
        t, dt: run time and tick [s].
        sig: index into ``x`` of each of :data:`SIG_NAMES` (-1: the stand has no such signal).
        watched: indices into ``x`` whose age is checked, ``age_lim``: their oldest accepted age [s].
        par: parameters (:data:`P_NAMES`).
        st: filter state (``N_STATE``), updated.
        q: monitored quantities (``N_Q``), written.
        src, thr, hyst, persist, level, count: the limit table (:func:`rig.supervisor_kernel.step_levels`).

    Returns:
        The highest level of any row, plus :data:`rig.supervisor_kernel.CHANGED` when a row's level changed.
    """
    w = _val(x, sig, 0)
    e = 0.5 * par[0] * w * w
    if e == e:
        if st[2] == 0.0:
            st[0] = e
            st[1] = 0.0
            st[2] = 1.0
        a = dt / (par[1] + dt)
        st[1] += ((e - st[0]) / dt - st[1]) * a
        st[0] = e
        q[2] = st[1]
        q[3] = e + max(st[1], 0.0) * par[2]
    else:
        q[2] = np.nan
        q[3] = np.nan
    q[0] = w
    q[1] = e
    q[4] = _val(x, sig, 1)
    q[5] = _val(x, sig, 2)
    q[6] = _val(x, sig, 3)
    q[7] = _val(x, sig, 4)
    q[8] = _val(x, sig, 5)
    q[9] = worst_age_ratio(age, watched, age_lim)
    q[10] = _val(x, sig, 6)
    c = _val(x, sig, 7)
    q[11] = 1.0 - c if c == c else np.nan
    q[12], q[13] = status_flags(x, sig, 8, 9, t, par[3])
    return step_levels(q, src, thr, hyst, persist, level, count)
