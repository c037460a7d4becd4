"""The safety supervisor's per-tick kernel: every limit of the table in one compiled call.

:func:`evaluate` takes the stand's newest measurements (values and ages, in
the order of the stand's signal table), three commands and the limit table
as arrays, and

1. computes the monitored quantities ``q`` (:data:`QUANTITIES`): measured
   values, filtered rates of rise, KES1 kinetic energy and its prediction,
   EM shaft power, the largest ratio of a watched signal's age to its limit, the
   binary inputs, and the plausibility residual of KES1's speed against the
   flow the A7V delivers (regime A) or takes (regime B);
2. for each limit row ``i`` moves its level (0 ok, 1 warn, 2 derate, 3 safe
   stop) up when ``q[src[i]]`` has been at or above the level's threshold for
   its persistence (ticks, counted per level), and down one level when it has
   fallen below the current level's threshold times ``1 - hysteresis``
   (level 3 latches: only :meth:`rig.supervisor.Supervisor.reset` clears it).  This level machine is
   :func:`step_levels`, shared with the KES stand's kernel (:mod:`stands.kes.supervisor_kernel`).

Rates are first-order filtered finite differences, ``r += (dx/dt - r) dt /
(tau + dt)``; the displacement's is rectified first (``|dk/dt|``), so an
oscillation of the A7V shows as its mean stroke speed.  A quantity whose signal the stand does not have is NaN and its
rows stay at level 0.  Units: SI throughout (Pa, Pa/s, J, W, A, rad/s, 1/s).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

#: added to :func:`step_levels`' (and so :func:`evaluate`'s) highest level when a row's level changed
CHANGED = 4
#: the names of the levels 0-3
LEVELS = ("ok", "warn", "derate", "safe stop")

__all__ = ["CHANGED", "QUANTITIES", "Q", "N_Q", "SIG", "N_SIG", "P", "N_P", "N_STATE", "evaluate", "step_levels"]

#: monitored quantities (name, SI unit)
QUANTITIES = (
    ("hst/pressure", "Pa"), ("hst/pressure_predicted", "Pa"), ("hst/pressure_rate", "Pa/s"),
    ("kes1/energy", "J"), ("kes1/energy_predicted", "J"), ("em/speed", "rad/s"), ("kes1/speed", "rad/s"),
    ("em/power", "W"), ("em/current", "A"), ("a7v/displacement_rate", "1/s"), ("signal_age", "-"),
    ("io/estop", "-"), ("io/guard_open", "-"), ("stand/fault_heartbeat_lost", "-"), ("stand/safe_stop", "-"),
    ("kes1/plausibility", "-"),
)
Q = {n: i for i, (n, _u) in enumerate(QUANTITIES)}
N_Q = len(QUANTITIES)
#: measured signals the kernel reads (index into the stand's table, -1: absent)
SIG_NAMES = ("hst/pressure", "em/speed", "kes1/speed", "a7v/displacement", "a7v/torque", "em/current",
             "io/estop", "io/guard_closed", "stand/fault_heartbeat_lost", "stand/state")
SIG = {n: i for i, n in enumerate(SIG_NAMES)}
N_SIG = len(SIG_NAMES)
#: parameters (SI)
P_NAMES = ("J_k1", "D_P", "D_M", "i_em", "i_gm", "eta_vP", "eta_vM", "C_hyd", "w_ref", "tau_rate",
           "h_pressure", "h_energy", "gate_p_min", "gate_margin", "t_grace")
P = {n: i for i, n in enumerate(P_NAMES)}
N_P = len(P_NAMES)
#: filter state: last p, last k, last E, p rate, k rate, E rate, initialised flag
N_STATE = 7


@njit(cache=True, error_model="numpy")
def _val(x, sig, k):
    j = sig[k]
    return x[j] if j >= 0 else np.nan


@njit(cache=True, error_model="numpy")
def step_levels(q, src, thr, hyst, persist, level, count):
    """The level machine of every limit table (this one and :mod:`stands.kes.supervisor_kernel`'s).

    Row ``i`` watches ``q[src[i]]``: for each level ``n`` (0 warn, 1 derate, 2 safe stop) ``count[i, n]``
    counts the consecutive ticks at or above ``thr[i, n]`` (``inf``: unused); the row escalates to the
    highest level whose count exceeds ``persist[i, n]`` ticks, and otherwise steps down one level when the
    quantity is below the current level's threshold times ``1 - hyst[i]``.  Level 3 latches; a NaN
    quantity (the stand has no such signal) leaves the row as it is.  ``level`` and ``count`` are
    updated in place.

    Returns:
        The highest level of any row, plus :data:`CHANGED` when any row's level changed.
    """
    top = 0
    changed = 0
    for i in range(src.shape[0]):
        v = q[src[i]]
        lv = level[i]
        if not v == v:                       # NaN: the stand has no such signal
            continue
        for n in range(3):
            if v >= thr[i, n]:
                count[i, n] += 1
            else:
                count[i, n] = 0
        new = lv
        for n in range(2, lv - 1, -1):       # escalate to the highest level whose persistence is met
            if n + 1 > lv and count[i, n] > persist[i, n]:
                new = n + 1
                break
        if new == lv and 0 < lv < 3 and v < thr[i, lv - 1] * (1.0 - hyst[i]):
            new = lv - 1                     # one level down, through the hysteresis
        level[i] = new
        if new != lv:
            changed = CHANGED
        if new > top:
            top = new
    return top + changed


@njit(cache=True, error_model="numpy")
def worst_age_ratio(age, watched, age_lim):  # pragma: no cover - compiled
    """The largest ``age[watched[n]] / age_lim[n]``; inf if a watched signal was never received (NaN/inf)."""
    worst = 0.0
    for n in range(watched.shape[0]):
        a_j = age[watched[n]] / age_lim[n]
        if not a_j <= worst:                 # also NaN / inf: never received
            worst = a_j if a_j == a_j else math.inf
    return worst


@njit(cache=True, error_model="numpy")
def status_flags(x, sig, k_hb, k_state, t, t_grace):  # pragma: no cover - compiled
    """``(heartbeat lost, in its safe stop)`` as the stand reports them (``sig[k_hb]``, ``sig[k_state]``:
    ``stand/state`` 3); 0 during the first ``t_grace`` seconds (the status frames need the run's first
    heartbeats); NaN for a stand without the signal."""
    if t < t_grace:
        return (0.0 if sig[k_hb] >= 0 else np.nan), (0.0 if sig[k_state] >= 0 else np.nan)
    s = _val(x, sig, k_state)
    return _val(x, sig, k_hb), ((1.0 if s == 3.0 else 0.0) if s == s else np.nan)


@njit(cache=True, error_model="numpy")
def evaluate(x, age, cmd, t, dt, sig, watched, age_lim, par, st, q,
             src, thr, hyst, persist, level, count):
    """One tick of the supervisor (see the module docstring).

    Args:
        x, age: measured values and their ages [s] (the stand's table order).
        cmd: ``(valve/relief_active, valve/relief_setpoint [Pa], valve/px10_reverse)`` as commanded.
        t, dt: run time and tick [s].
        sig: index into ``x`` of each of :data:`SIG_NAMES` (-1: the stand has no such signal).
        watched: indices into ``x`` whose age is checked, ``age_lim``: their oldest accepted age [s].
        par: parameters (:data:`P_NAMES`).
        st: filter state (``N_STATE``), updated.
        q: monitored quantities (``N_Q``), written.
        src, thr, hyst, persist, level, count: the limit table — row ``i`` watches ``q[src[i]]`` with
            thresholds ``thr[i, 0..2]`` (warn, derate, stop; ``inf`` if unused), relative hysteresis
            ``hyst[i]``, persistence ``persist[i, 0..2]`` [ticks]; ``level[i]`` and ``count[i, 0..2]``
            are updated.

    Returns:
        The highest level of any row, plus :data:`CHANGED` when a row's level changed (:func:`step_levels`).
    """
    p = _val(x, sig, 0)
    w_em = _val(x, sig, 1)
    w_k1 = _val(x, sig, 2)
    k = _val(x, sig, 3)
    e = 0.5 * par[0] * w_k1 * w_k1
    if st[6] == 0.0:
        st[0], st[1], st[2] = p, k, e
        st[3] = st[4] = st[5] = 0.0
        st[6] = 1.0
    a = dt / (par[9] + dt)
    st[3] += ((p - st[0]) / dt - st[3]) * a
    st[4] += (abs(k - st[1]) / dt - st[4]) * a      # rectified: an oscillation shows as its mean speed
    st[5] += ((e - st[2]) / dt - st[5]) * a
    st[0], st[1], st[2] = p, k, e
    q[0] = p
    q[1] = p + max(st[3], 0.0) * par[10]
    q[2] = st[3]
    q[3] = e
    q[4] = e + max(st[5], 0.0) * par[11]
    q[5] = w_em
    q[6] = w_k1
    q[7] = abs(_val(x, sig, 4) * w_em / par[3])
    q[8] = _val(x, sig, 5)
    q[9] = st[4]
    q[10] = worst_age_ratio(age, watched, age_lim)
    q[11] = _val(x, sig, 6)
    g = _val(x, sig, 7)
    q[12] = 1.0 - g if g == g else np.nan
    q[13], q[14] = status_flags(x, sig, 8, 9, t, par[14])
    # plausibility: KES1 speed against the flow balance of the closed circuit (relief closed, p > gate)
    q[15] = 0.0
    if cmd[0] > 0.5 and p > par[12] and p < cmd[1] - par[13]:
        dpdt = st[3]
        q_a7v = par[1] * k * w_em / par[3]
        if cmd[2] < 0.5:                     # regime A: A7V pumps, ZM44 motors
            w_zm = (q_a7v * par[5] - par[7] * dpdt) * par[6] / par[2]
        else:                                # regime B: ZM44 pumps, A7V motors
            w_zm = (q_a7v / par[5] + par[7] * dpdt) / (par[6] * par[2])
        q[15] = abs(w_k1 - par[4] * w_zm) / par[8]
    return step_levels(q, src, thr, hyst, persist, level, count)
