"""Physics of the KES stand (flywheel characterisation stand) as numba kernels.

Pure functions of ``(state, inputs, params, dt)``; the Python wrapper in
``stands/kes/model.py`` owns names, units and buffers.  Everything is SI;
parameters are the vector of ``stands/kes/params.py`` (``P_*``).

States ``y`` (6)::

    0 w      rotor speed [rad/s], >= 0          3 p      housing pressure [Pa]
    1 M_d    drive torque, lagged [N·m]         4 T_de   drive-end bearing [K]
    2 M_b    brake torque, lagged [N·m], >= 0   5 T_nde  non-drive-end bearing [K]

Inputs ``u`` (9): the commands ``drive/torque_setpoint`` [N·m on the rotor
shaft], ``drive/enable`` [0/1], ``brake/torque_setpoint`` [N·m],
``vacuum/pressure_setpoint`` [Pa]; ``kes/containment_closed`` [0/1] (set by
the emulator, passed through to the log); and the fault inputs
``fault/vacuum_loss`` [0/1], ``fault/bearing_heat_de`` [W],
``fault/vibration_extra`` [m/s], ``fault/brake_failure`` [0..1, share of the
brake torque lost: 1 = no brake torque].  All zero = a healthy stand.

Sign conventions: + torque accelerates the rotor.  The torque transducer sits
between gear and rotor, so ``kes/shaft_torque`` is the torque the rotor
receives.  The brake and the losses only oppose rotation.

Equations::

    J dw/dt = M_d - M_b - M_bear(w) - M_wind(w, p)                 (w > 0)
    M_bear  = (a + b w) r(w),  M_wind = (c_vac + c_gas p / p_ref) w^2 r(w),
    r(w)    = min(1, w / w_eps)                                    (models/kes_efficiency.py)
    M_d     = clip(M_d_lag, +-min(M_d,max, P_d,max / w))           (torque and power limit)
    tau_d dM_d_lag/dt = k_E clip(M_set, +-M_d,max) - M_d_lag       (k_E = drive/enable; 0 cuts the torque at once)
    tau_b dM_b_lag/dt = clip(M_b,set, 0, M_b,max) - M_b_lag,   M_b = (1 - f_brake) M_b_lag
    dp/dt   = -(p - p_set)/tau_pump  (p > p_set)  |  (p_set - p)/tau_vent  (p <= p_set)
              + leak (p_atm - p) / p_atm + f_vac (p_atm - p) / tau_fault
    C_de dT_de/dt   = s_de (a + b w) r w + Q_fault - (T_de - T_amb) / R_de
    C_nde dT_nde/dt = (1 - s_de) (a + b w) r w - (T_nde - T_amb) / R_nde
    v = v0 + k_unb (w / w_max)^2 + v_fault                         (rms vibration velocity [m/s])

Standstill: a rotor at rest (w = 0 exactly) stays at rest unless the drive
torque exceeds what the brake holds; the drive gives no negative torque at
standstill (its controller blocks reversal), so w never goes negative.  The
windage heat goes into the housing and is not modelled thermally.

Integrator: the commands are held over a tick, so the two actuator lags have
the exact solution ``x(s) = x_tgt + (x_0 - x_tgt) exp(-s / tau)``; it is
evaluated at the RK4 stage times.  Rotor speed, pressure and bearing
temperatures advance with classical RK4 on ``substeps_per_tick`` substeps.
Their time constants are 19 s and longer (power-limited drive at the corner
speed: J w^2 / P = 19 s; loss ramp J w_eps / a = 34 s; windage at 5 kPa
J / (2 c w) = 120 s), so RK4 at 250 µs is accurate to rounding away from the
two corners (the power-limit corner and the stop), which it sees as O(h^2)
local errors.  A substep whose RK4 result is negative is the rotor
stopping: w is set to 0 and the work of the substep is booked over the
fraction ``theta = w_0 / (w_0 - w_trial)`` of it.

Energy bookkeeping: RK4 gives ``J (w_1 - w_0) = h sum_i Mbar_i`` with
``Mbar_i = (M_i1 + 2 M_i2 + 2 M_i3 + M_i4) / 6`` the stage-weighted torque of
each element i.  Booking each element's work as ``W_i = Mbar_i h (w_0 + w_1)/2``
makes ``sum_i W_i = J (w_1 - w_0)(w_1 + w_0)/2 = Delta(1/2 J w^2)`` exactly
(to rounding) on every substep, the stop included; each W_i is accurate to
second order in h.  Electrical drive energy is the drive work divided by
the gear efficiency when motoring and multiplied by it when generating.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from stands.kes.params import (  # noqa: F401  (the P_* names are generated)
    P_A, P_B, P_C_GAS, P_C_VAC, P_C_DE, P_C_NDE, P_EB_STOP, P_ETA_GEAR, P_I_DRIVE, P_J, P_K_UNB,
    P_LEAK, P_MB_MAX, P_MD_MAX, P_PB_RATED, P_PD_MAX, P_P_ATM, P_P_INIT, P_P_REF, P_P_ULT,
    P_P_VALID, P_R_DE, P_R_NDE, P_SHARE_DE, P_TAU_B, P_TAU_D, P_TAU_FAULT, P_TAU_PUMP,
    P_TAU_VENT, P_T_AMB, P_V0, P_W_EPS, P_W_MAX,
)

N_STATES = 6
S_W, S_MD, S_MB, S_P, S_TDE, S_TNDE = range(6)

N_INPUTS = 9
(U_DRIVE_TORQUE_SET, U_DRIVE_ENABLE, U_BRAKE_TORQUE_SET, U_PRESSURE_SET, U_CONTAINMENT,
 U_F_VACUUM_LOSS, U_F_BEARING_HEAT_DE, U_F_VIBRATION, U_F_BRAKE_FAILURE) = range(9)

#: accumulators: work [J] of drive (on the rotor), drive (electrical side), brake,
#: bearings, windage; the number of times the rotor came to rest
N_ACC = 6
A_DRIVE, A_DRIVE_EL, A_BRAKE, A_BEARING, A_WINDAGE, A_STOPS = range(6)

# ---- log row layout ------------------------------------------------------------------
_MEAS = (
    ("kes/speed", "rad/s"), ("kes/shaft_torque", "N·m"), ("kes/housing_pressure", "Pa"),
    ("kes/bearing_temp_de", "K"), ("kes/bearing_temp_nde", "K"), ("kes/vibration", "m/s"),
    ("kes/containment_closed", "-"), ("drive/speed", "rad/s"), ("drive/power", "W"),
    ("brake/torque", "N·m"), ("brake/power", "W"),
)
_CMD = (
    ("drive/torque_setpoint", "N·m"), ("drive/enable", "-"), ("brake/torque_setpoint", "N·m"),
    ("vacuum/pressure_setpoint", "Pa"),
)
_MODEL = (
    ("drive/torque_state", "N·m"), ("brake/torque_state", "N·m"), ("drive/torque_limit", "N·m"),
    ("kes/bearing_loss_torque", "N·m"), ("kes/windage_torque", "N·m"),
    ("kes/bearing_heat_de", "W"), ("kes/bearing_heat_nde", "W"),
    ("kes/loss_law_extrapolated", "-"), ("model/rotor_stops", "-"),
)
_FAULTS = (
    ("fault/vacuum_loss", "-"), ("fault/bearing_heat_de", "W"), ("fault/vibration_extra", "m/s"),
    ("fault/brake_failure", "-"),
)
_ENERGY = (
    ("energy/drive_J", "J"), ("energy/drive_electrical_J", "J"), ("energy/brake_J", "J"),
    ("energy/bearing_J", "J"), ("energy/windage_J", "J"), ("energy/kinetic_J", "J"),
)
#: (topic, ((name, unit), ...)) in row order after the time column
GROUPS = (
    ("/measurements", _MEAS), ("/commands", _CMD), ("/model/state", _MODEL),
    ("/model/faults", _FAULTS), ("/model/energy", _ENERGY),
)
#: log row columns (name, unit, topic), the time column first
COLUMNS: tuple[tuple[str, str, str], ...] = (("t", "s", ""),) + tuple(
    (name, unit, topic) for topic, sigs in GROUPS for name, unit in sigs)
COL = {name: i for i, (name, _u, _t) in enumerate(COLUMNS)}
N_COLS = len(COLUMNS)
C_MEAS = 1
C_CMD = C_MEAS + len(_MEAS)
C_MODEL = C_CMD + len(_CMD)
C_FAULTS = C_MODEL + len(_MODEL)
C_ENERGY = C_FAULTS + len(_FAULTS)


# ---- elements ---------------------------------------------------------------------------
@njit(cache=True, inline="always", error_model="numpy")
def lag(x0, target, tau, s):
    """Exact first-order lag ``tau x' = target - x`` at time ``s`` [s] after ``x0`` (tau <= 0: instant)."""
    if tau <= 0.0:
        return target
    return target + (x0 - target) * math.exp(-s / tau)


@njit(cache=True, inline="always", error_model="numpy")
def drive_torque_limit(w, p):
    """Largest drive torque magnitude [N·m] at rotor speed ``w`` [rad/s]: min(M_max, P_max / |w|)."""
    lim = p[P_MD_MAX]
    aw = abs(w)
    if aw * lim > p[P_PD_MAX]:
        lim = p[P_PD_MAX] / aw
    return lim


@njit(cache=True, inline="always", error_model="numpy")
def drive_torque(m_lag, w, at_rest, p):
    """Torque the drive puts on the rotor [N·m] for its lagged torque ``m_lag``.

    Args:
        m_lag: Lagged torque state [N·m].
        w: Rotor speed [rad/s].
        at_rest: The rotor stands still: no negative (reversing) torque.
        p: Parameter vector.

    Returns:
        The applied torque, within the torque and power limits.
    """
    lim = drive_torque_limit(w, p)
    m = min(max(m_lag, -lim), lim)
    if at_rest and m < 0.0:
        m = 0.0
    return m


@njit(cache=True, inline="always", error_model="numpy")
def loss_torques(w, pr, p):
    """Bearing and windage loss torques [N·m] (>= 0, opposing rotation).

    Args:
        w: Rotor speed [rad/s]; no loss at w <= 0.
        pr: Housing pressure [Pa].
        p: Parameter vector.

    Returns:
        ``(M_bear, M_wind)`` = ``((a + b w) r, (c_vac + c_gas p/p_ref) w^2 r)``, r = min(1, w/w_eps).
    """
    if w <= 0.0:
        return 0.0, 0.0
    r = 1.0
    if w < p[P_W_EPS]:
        r = w / p[P_W_EPS]
    c = p[P_C_VAC] + p[P_C_GAS] * max(pr, 0.0) / p[P_P_REF]
    return (p[P_A] + p[P_B] * w) * r, c * w * w * r


@njit(cache=True, inline="always", error_model="numpy")
def pressure_rate(pr, p_set, f_vac, p):
    """dp/dt of the housing [Pa/s]: pump or bleed towards ``p_set``, leak, vacuum-loss fault."""
    if pr > p_set:
        d = -(pr - p_set) / p[P_TAU_PUMP]
    else:
        d = (p_set - pr) / p[P_TAU_VENT]
    d += p[P_LEAK] * (p[P_P_ATM] - pr) / p[P_P_ATM]
    if f_vac > 0.5:
        d += (p[P_P_ATM] - pr) / p[P_TAU_FAULT]
    return d


@njit(cache=True, inline="always", error_model="numpy")
def bearing_heat(w, m_bear, q_fault, p):
    """Heat into the DE and NDE bearings [W]: the bearing loss power shared, plus the fault heat (DE)."""
    pw = m_bear * max(w, 0.0)
    return p[P_SHARE_DE] * pw + q_fault, (1.0 - p[P_SHARE_DE]) * pw


@njit(cache=True, inline="always", error_model="numpy")
def thermal_rates(tde, tnde, q_de, q_nde, p):
    """dT/dt of the DE and NDE bearings [K/s]: C dT/dt = Q - (T - T_amb) / R_th."""
    t_amb = p[P_T_AMB]
    return ((q_de - (tde - t_amb) / p[P_R_DE]) / p[P_C_DE],
            (q_nde - (tnde - t_amb) / p[P_R_NDE]) / p[P_C_NDE])


@njit(cache=True, inline="always", error_model="numpy")
def rates(w, pr, tde, tnde, md_lag, mb, moving, p_set, f_vac, q_fault, p):
    """Right-hand side at one RK4 stage.

    Returns:
        ``(dw, dp, dT_de, dT_nde, M_d, M_b, M_bear, M_wind)``: the rates and the
        torques on the rotor (all zero when the rotor is held: ``moving`` false).
    """
    md, mbr, mbe, mwi = 0.0, 0.0, 0.0, 0.0
    if moving:
        md = drive_torque(md_lag, w, False, p)
        mbr = mb
        mbe, mwi = loss_torques(w, pr, p)
    q_de, q_nde = bearing_heat(w if moving else 0.0, mbe, q_fault, p)
    dtde, dtnde = thermal_rates(tde, tnde, q_de, q_nde, p)
    dw = (md - mbr - mbe - mwi) / p[P_J]
    return dw, pressure_rate(pr, p_set, f_vac, p), dtde, dtnde, md, mbr, mbe, mwi


# ---- one substep and one tick -----------------------------------------------------------
@njit(cache=True, error_model="numpy")
def substep(y, s0, h, md0, md_tgt, mb0, mb_tgt, bfac, p_set, u, p, acc):
    """Advance ``y`` over one RK4 substep ``(s0, s0 + h]`` of the tick and book the energies.

    Args:
        y: State vector (updated in place; the lag states are not touched).
        s0: Start of the substep, from the start of the tick [s].
        h: Substep [s].
        md0, md_tgt: Drive lag state at the tick start and its target [N·m].
        mb0, mb_tgt: Brake lag state at the tick start and its target [N·m].
        bfac: Brake torque factor (1 - fault/brake_failure).
        p_set: Housing pressure setpoint, clipped [Pa].
        u: Input vector.
        p: Parameter vector.
        acc: Energy accumulators (updated in place).
    """
    tau_d, tau_b = p[P_TAU_D], p[P_TAU_B]
    md_a, md_m, md_e = (lag(md0, md_tgt, tau_d, s0), lag(md0, md_tgt, tau_d, s0 + 0.5 * h),
                        lag(md0, md_tgt, tau_d, s0 + h))
    mb_a, mb_m, mb_e = (bfac * lag(mb0, mb_tgt, tau_b, s0), bfac * lag(mb0, mb_tgt, tau_b, s0 + 0.5 * h),
                        bfac * lag(mb0, mb_tgt, tau_b, s0 + h))
    f_vac, q_f = u[U_F_VACUUM_LOSS], max(u[U_F_BEARING_HEAT_DE], 0.0)
    w0, p0, a0, b0 = y[S_W], y[S_P], y[S_TDE], y[S_TNDE]
    moving = w0 > 0.0
    if not moving:   # at rest: the rotor breaks away when the drive beats the brake's holding torque
        moving = drive_torque(md_e, 0.0, True, p) > mb_e
    k1 = rates(w0, p0, a0, b0, md_a, mb_a, moving, p_set, f_vac, q_f, p)
    hh = 0.5 * h
    k2 = rates(w0 + hh * k1[0], p0 + hh * k1[1], a0 + hh * k1[2], b0 + hh * k1[3], md_m, mb_m, moving,
               p_set, f_vac, q_f, p)
    k3 = rates(w0 + hh * k2[0], p0 + hh * k2[1], a0 + hh * k2[2], b0 + hh * k2[3], md_m, mb_m, moving,
               p_set, f_vac, q_f, p)
    k4 = rates(w0 + h * k3[0], p0 + h * k3[1], a0 + h * k3[2], b0 + h * k3[3], md_e, mb_e, moving,
               p_set, f_vac, q_f, p)
    s6 = h / 6.0
    y[S_P] = p0 + s6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
    y[S_TDE] = a0 + s6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
    y[S_TNDE] = b0 + s6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
    if not moving:
        return
    w1 = w0 + s6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
    hw = h
    if w1 < 0.0:          # the rotor stops inside the substep: at theta h
        hw = h * w0 / (w0 - w1)
        w1 = 0.0
        acc[A_STOPS] += 1.0
    y[S_W] = w1
    wm = 0.5 * (w0 + w1) * hw
    work = np.empty(4)
    for i in range(4):
        work[i] = (k1[4 + i] + 2.0 * k2[4 + i] + 2.0 * k3[4 + i] + k4[4 + i]) / 6.0 * wm
    acc[A_DRIVE] += work[0]
    acc[A_DRIVE_EL] += work[0] / p[P_ETA_GEAR] if work[0] > 0.0 else work[0] * p[P_ETA_GEAR]
    acc[A_BRAKE] += work[1]
    acc[A_BEARING] += work[2]
    acc[A_WINDAGE] += work[3]


@njit(cache=True, error_model="numpy")
def tick(t, dt, substeps, y, u, p, acc, row):
    """Advance the stand by one tick ``dt`` [s] from ``t`` under the inputs ``u`` and write the row at ``t + dt``."""
    if u[U_DRIVE_ENABLE] > 0.5:
        md_tgt = min(max(u[U_DRIVE_TORQUE_SET], -p[P_MD_MAX]), p[P_MD_MAX])
    else:              # pulse inhibit: the torque is gone at once
        md_tgt = 0.0
        y[S_MD] = 0.0
    mb_tgt = min(max(u[U_BRAKE_TORQUE_SET], 0.0), p[P_MB_MAX])
    bfac = 1.0 - min(max(u[U_F_BRAKE_FAILURE], 0.0), 1.0)
    p_set = min(max(u[U_PRESSURE_SET], p[P_P_ULT]), p[P_P_ATM])
    md0, mb0 = y[S_MD], y[S_MB]
    h = dt / substeps
    for j in range(substeps):
        substep(y, j * h, h, md0, md_tgt, mb0, mb_tgt, bfac, p_set, u, p, acc)
    y[S_MD] = lag(md0, md_tgt, p[P_TAU_D], dt)
    y[S_MB] = lag(mb0, mb_tgt, p[P_TAU_B], dt)
    write_row(t + dt, y, u, p, acc, row)


@njit(cache=True, error_model="numpy")
def write_row(t, y, u, p, acc, row):
    """Fill one log row (:data:`COLUMNS`) from the current state, without advancing."""
    w, pr = y[S_W], y[S_P]
    at_rest = w <= 0.0
    md = drive_torque(y[S_MD], w, at_rest, p)
    mb = (1.0 - min(max(u[U_F_BRAKE_FAILURE], 0.0), 1.0)) * y[S_MB]
    if at_rest:                      # a holding brake carries only the torque that is there
        mb = min(mb, max(md, 0.0))
    mbe, mwi = loss_torques(w, pr, p)
    q_de, q_nde = bearing_heat(w, mbe, max(u[U_F_BEARING_HEAT_DE], 0.0), p)
    p_shaft = md * w
    x = w / p[P_W_MAX]
    row[0] = t
    c = C_MEAS
    row[c], row[c + 1], row[c + 2], row[c + 3], row[c + 4] = w, md, pr, y[S_TDE], y[S_TNDE]
    row[c + 5] = p[P_V0] + p[P_K_UNB] * x * x + max(u[U_F_VIBRATION], 0.0)
    row[c + 6] = u[U_CONTAINMENT]
    row[c + 7] = p[P_I_DRIVE] * w
    row[c + 8] = p_shaft / p[P_ETA_GEAR] if p_shaft > 0.0 else p_shaft * p[P_ETA_GEAR]
    row[c + 9], row[c + 10] = mb, mb * w
    for i in range(4):
        row[C_CMD + i] = u[i]
    c = C_MODEL
    row[c], row[c + 1], row[c + 2] = y[S_MD], y[S_MB], drive_torque_limit(w, p)
    row[c + 3], row[c + 4], row[c + 5], row[c + 6] = mbe, mwi, q_de, q_nde
    row[c + 7] = 1.0 if pr > p[P_P_VALID] else 0.0
    row[c + 8] = acc[A_STOPS]
    for i in range(4):
        row[C_FAULTS + i] = u[U_F_VACUUM_LOSS + i]
    c = C_ENERGY
    row[c], row[c + 1], row[c + 2] = acc[A_DRIVE], acc[A_DRIVE_EL], acc[A_BRAKE]
    row[c + 3], row[c + 4] = acc[A_BEARING], acc[A_WINDAGE]
    row[c + 5] = 0.5 * p[P_J] * w * w


@njit(cache=True, error_model="numpy")
def run_ticks(n, tick0, dt, substeps, y, u, p, acc, out):
    """Run ``n`` ticks from tick index ``tick0`` with the inputs ``u`` held; rows go to ``out[0:n]``."""
    for i in range(n):
        tick((tick0 + i) * dt, dt, substeps, y, u, p, acc, out[i])
    return n


@njit(cache=True, error_model="numpy")
def rotor_rates(y, u, p):
    """Time derivatives of the rotor, pressure and bearing states at ``y`` under ``u`` (rotor moving).

    Uses the lag states in ``y`` as the torques (as at the start of a tick).

    Returns:
        float64 array ``(dw, dp, dT_de, dT_nde)`` [rad/s², Pa/s, K/s, K/s].
    """
    bfac = 1.0 - min(max(u[U_F_BRAKE_FAILURE], 0.0), 1.0)
    p_set = min(max(u[U_PRESSURE_SET], p[P_P_ULT]), p[P_P_ATM])
    md = y[S_MD] if u[U_DRIVE_ENABLE] > 0.5 else 0.0
    r = rates(y[S_W], y[S_P], y[S_TDE], y[S_TNDE], md, bfac * y[S_MB], y[S_W] > 0.0, p_set,
              u[U_F_VACUUM_LOSS], max(u[U_F_BEARING_HEAT_DE], 0.0), p)
    out = np.empty(4)
    out[0], out[1], out[2], out[3] = r[0], r[1], r[2], r[3]
    return out
