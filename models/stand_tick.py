"""One control tick of the in-process stand, and a compiled loop of ticks.

A tick takes the commands held over ``(t_k, t_k + dt]``, advances the full
model (``models/stand_a7v.py``) and the simplified model
(``models/stand_simplified.py``) and writes one row of the log table at
``t_k + dt``: measurements, commands, model diagnostics, the simplified
model's speeds and the energy account.  :func:`run_ticks` runs up to ``n``
ticks with linear command ramps and stops early when the step's ``until``
condition holds (``realtime/condition_kernel.py``); the stepped clock calls it
with large ``n``, a wall clock with ``n = 1``: the physics is the same code.

Row columns are :data:`COLUMNS` (name, unit, log topic).

The kernels here and the integrator are compiled with ``_nrt=False``: they
allocate nothing, and without numba's runtime they do no reference counting
of the array views they pass around.  Those counts are atomic instructions;
on this machine class they took half of a tick (3.7 µs against 2.1 µs per
tick with them gone; the numba maintainers' own remedy, numba issues #2345
and #2350).  A kernel that tried to allocate would not compile.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from models import stand_a7v as m
from models.stand_a7v_ros2 import step
from models.stand_simplified import simplified_step
from realtime.condition_kernel import evaluate

_MEAS = (
    ("em/speed", "rad/s"), ("kes1/speed", "rad/s"), ("kes2/speed", "rad/s"),
    ("hst/pressure", "Pa"), ("a7v/control_pressure", "Pa"), ("a7v/displacement", "-"),
    ("a7v/spool_position", "m"), ("a7v/torque", "N·m"), ("zm44/torque", "N·m"),
    ("oil/temperature", "K"),
)
_CMD = (
    ("em/enable", "-"), ("em/speed_setpoint", "rad/s"), ("a7v/displacement_setpoint", "-"),
    ("valve/relief_active", "-"), ("valve/relief_setpoint", "Pa"), ("valve/px10_reverse", "-"),
    ("valve/px06", "-"), ("rig/heartbeat", "-"),
)
_MODEL = (
    ("a7v/spool_velocity", "m/s"), ("a7v/piston_position", "m"), ("a7v/piston_velocity", "m/s"),
    ("a7v/flow", "m^3/s"), ("zm44/flow", "m^3/s"), ("valve/relief_flow", "m^3/s"),
    ("model/spool_impacts", "-"), ("model/piston_impacts", "-"), ("model/rejected_substeps", "-"),
)
_SIMPL = (("simplified/em/speed", "rad/s"), ("simplified/kes1/speed", "rad/s"))
_ENERGY = (
    ("energy/input/em", "J"), ("energy/input/stroke_limiter", "J"),
    ("energy/stored/em_shaft_kinetic", "J"), ("energy/stored/kes1_kinetic", "J"),
    ("energy/stored/hst_fluid", "J"), ("energy/stored/control", "J"),
    ("energy/dissipated/a7v", "J"), ("energy/dissipated/zm44", "J"), ("energy/dissipated/relief", "J"),
    ("energy/dissipated/friction", "J"), ("energy/dissipated/control", "J"),
    ("energy/dissipated/makeup", "J"), ("energy/dissipated/impact", "J"),
)

#: (topic, ((name, unit), ...)) in row order after the time column
GROUPS = (
    ("/measurements", _MEAS), ("/commands", _CMD), ("/model/state", _MODEL),
    ("/model/simplified", _SIMPL), ("/model/energy", _ENERGY),
)
COLUMNS: tuple[tuple[str, str, str], ...] = (("t", "s", ""),) + tuple(
    (name, unit, topic) for topic, sigs in GROUPS for name, unit in sigs)
COL = {name: i for i, (name, _u, _t) in enumerate(COLUMNS)}
N_COLS = len(COLUMNS)
C_MEAS = 1
C_CMD = C_MEAS + len(_MEAS)
C_MODEL = C_CMD + len(_CMD)
C_SIMPL = C_MODEL + len(_MODEL)
C_ENERGY = C_SIMPL + len(_SIMPL)


#: length of the scratch vector :func:`write_row` needs (the outputs, then the stored energies)
N_SCRATCH = m.N_OUT + 4


def make_scratch() -> np.ndarray:
    """Scratch for :func:`write_row`, :func:`tick` and :func:`run_ticks`."""
    return np.zeros(N_SCRATCH)


@njit(cache=True, error_model="numpy", _nrt=False)
def write_row(t, y, ws, u, p, acc, row, scratch):
    """Fill one log row from the current state (no time advance); ``scratch`` from :func:`make_scratch`."""
    o = scratch[0:m.N_OUT]
    m.outputs(y, u, p, o)
    row[0] = t
    for i in range(10):
        row[C_MEAS + i] = o[i]
    for i in range(m.N_INPUTS):
        row[C_CMD + i] = u[i]
    row[C_MODEL + 0] = o[m.O_VPL]
    row[C_MODEL + 1] = o[m.O_XC]
    row[C_MODEL + 2] = o[m.O_VC]
    row[C_MODEL + 3] = o[m.O_Q_A7V]
    row[C_MODEL + 4] = o[m.O_Q_ZM44]
    row[C_MODEL + 5] = o[m.O_Q_RELIEF]
    row[C_MODEL + 6] = acc[m.ACC_SPOOL_HITS]
    row[C_MODEL + 7] = acc[m.ACC_PISTON_HITS]
    row[C_MODEL + 8] = acc[m.ACC_REJECTED]
    row[C_SIMPL + 0] = ws[0]
    row[C_SIMPL + 1] = ws[1]
    st = scratch[m.N_OUT:m.N_OUT + 4]
    m.stored_energy(y, p, st)
    row[C_ENERGY] = acc[m.PW_EM]
    row[C_ENERGY + 1] = acc[m.ACC_LIMITER_WORK]
    for i in range(4):
        row[C_ENERGY + 2 + i] = st[i]
    row[C_ENERGY + 6] = acc[m.PW_A7V]
    row[C_ENERGY + 7] = acc[m.PW_ZM44]
    row[C_ENERGY + 8] = acc[m.PW_RELIEF]
    row[C_ENERGY + 9] = acc[m.PW_FRICTION]
    row[C_ENERGY + 10] = acc[m.PW_CONTROL]
    row[C_ENERGY + 11] = acc[m.PW_MAKEUP]
    row[C_ENERGY + 12] = acc[m.ACC_IMPACT]


@njit(cache=True, error_model="numpy", _nrt=False)
def tick(t, dt, substeps, jac_every, y, ws, u, p, acc, work, row, scratch):
    """Advance the stand by one tick from ``t`` and write the row at ``t + dt``."""
    pA0 = y[m.S_PA]
    k0 = m.k_hat(y[m.S_XC], p)
    step(y, u, p, dt, substeps, acc, work, jac_every)
    if u[m.U_RELIEF_ACTIVE] > 0.5:
        simplified_step(ws, pA0, k0, y[m.S_PA], m.k_hat(y[m.S_XC], p), u, p, dt, substeps)
    else:   # circuit unloaded: theory restarts from the measured speeds
        ws[0] = y[m.S_WE]
        ws[1] = y[m.S_WK]
    write_row(t + dt, y, ws, u, p, acc, row, scratch)


@njit(cache=True, error_model="numpy", _nrt=False)
def run_ticks(n, tick0, dt, substeps, jac_every, y, ws, u, du, ramp_left, p, acc, work, scratch, out,
              check, col, fn, op, thr, hold, join_or, held, rate, prev, seen):
    """Run up to ``n`` ticks starting at tick index ``tick0``; rows go to ``out[0:k]``.

    Commands ramp by ``du`` per tick while ``ramp_left > 0``.  When ``check`` is
    true the condition is evaluated on every new row and the loop stops on the
    tick it first holds.

    Returns:
        (ticks done, condition fired).
    """
    for i in range(n):
        for j in range(u.shape[0]):
            if ramp_left[j] > 0:
                u[j] += du[j]
                ramp_left[j] -= 1
        t = (tick0 + i) * dt
        tick(t, dt, substeps, jac_every, y, ws, u, p, acc, work, out[i], scratch)
        if check:
            if evaluate(out[i], dt, col, fn, op, thr, hold, join_or, held, rate, prev, seen):
                return i + 1, True
    return n, False
