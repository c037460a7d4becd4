"""The full dynamic model of the A7V/ZM44 + KES1/KES2 stand (seed 000, Eq. 11, Appendix A).

Pure numba kernels of ``(state, inputs, params, dt)``; the Python wrapper in
``models/stand_model.py`` owns names and units.  Everything is SI.

States ``y`` (8)::

    0 x_pl   spool 16 position [m]          4 p_0    control pressure [Pa]
    1 v_pl   spool velocity [m/s]           5 p_A    circuit pressure [Pa] (gauge)
    2 x_c    control piston 15 position [m] 6 w_EM   EM / A7V shaft [rad/s] (KES2 = w_EM / i_iKES)
    3 v_c    piston velocity [m/s]          7 w_K1   KES1 / ZM44 shaft [rad/s]

``x_c`` runs from 0 (minimum displacement, k_min) to h (k_max):
``k_hat = k_min + (k_max - k_min) x_c / h`` (the linear map of Table A1).

Inputs ``u`` are the stand's commands in the order of the signal table:
em/enable, em/speed_setpoint (0: the drive's nominal frequency, the mains curve; > 0: V/f speed control), a7v/displacement_setpoint
(a stroke limiter: the piston's upper stop, moving at a finite rate),
valve/relief_active, valve/relief_setpoint, valve/px10_reverse (valve 9),
valve/px06 (valve 8), rig/heartbeat.

Equations as derived (not copied; the printed ones carry unit and sign traps):

* spool (A6): ``m x'' = S_I p_A - k c_2 (x - x_bar) - b v - b' v|v|``, k = [x >= x_bar];
* piston (A11): ``m_c x_c'' = F_max - c_1 (x_c0 + x_c) + S_II p_A - S'_II p_0 - b_c v_c``;
* control chamber, volume ``V_0 - S'_II x_c`` (it shrinks as x_c grows, so the
  piston motion *raises* p_0, the sign of A16):
  ``p_0' = E / (V_0 - S'_II x_c) (Q_in - Q_out - Q_r + S'_II v_c)`` with the valve
  flows of A13 (directional valve 8, PX06, in its regime-A position: x > x_l
  feeds p_A -> p_0, x < x_l drains p_0 -> tank; in its regime-B position the
  other way round: the k4/k5 table), the metering area f |x - x_l| / d capped
  at f, and the restrictor A14;
* circuit (A17/A20): ``p_A' = E / V (Q_supply - Q_consume - Q_rf - Q_ctrl + Q_mk)``.
  Unlike A17 the flow taken by the control circuit (Q_in of valve 7 and the
  displacement flows S_I v_pl, S_II v_c) is subtracted, so flow and energy
  balance close; an anti-cavitation check valve (Q_mk) feeds the line from the
  tank when p_A < 0 (the stand is an open circuit);
* directional valve 9 (PX10) sets which unit pushes oil into the line when
  turning forward (the switches k_6, k_8 of Eq. 11): normal, the A7V (regime
  A); reversed, the ZM44 (regime B).  Each unit then follows :func:`unit_law`:
  pumping it delivers ``eta_v D w`` and needs ``D p_A / eta_m``, motoring it
  takes ``D w / eta_v`` and gives ``D p_A eta_m`` — the mode follows the actual
  power flow (sign of p_A q_geo), not the valves, so losses stay >= 0 and do
  not depend on the direction of the energy flow (assumptions d, g); k_E is
  em/enable;
* EM (A21/A22): ``J w' = k_E M_N (mu + b r^2 - c r^4) - M_f - M_A7V / i_iEM``;
* KES1 (A25): ``J w' = M_ZM / i_iGM - M_f``;
* relief valve 13 (A19): ``Q_rf = c_vl max(p_A - p_A^max, 0)`` when set;
  vented ("fully open") ``Q_rf = c_vent p_A``;
* impacts (A5, A10): the impact force of A5 acts over delta t and integrates to
  the impulse ``m v_0 (1 + k_bar)``, i.e. the velocity reverses to ``-k_bar v_0``.
  delta t (≈ 50 µs) is below the substep, so the impulse is applied at the end
  of the substep in which the body crossed the stop (position put back on the
  stop, the oil the overshoot displaced given back, see :func:`_stops`) and the
  energy it removes is booked as ``impact`` loss.  Both ends of both strokes
  are stops.  The crossing is not located inside the substep, so slow contacts
  are treated as resting contact and impact counts depend on the substep.

Orifice flows use a regularised square root, ``dp / (dp^2 + p_tr^2)^(1/4)``: the
turbulent law above p_tr, laminar below, so the Jacobian stays finite at dp = 0.

The integrator is in ``models/stand_a7v_ros2.py``.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from models.stand_params import (  # noqa: F401  (the P_* names are generated)
    P_B, P_B2_PL, P_B_C, P_B_PL, P_BV_EM, P_BV_K1, P_C, P_C1, P_C2, P_C_VENT, P_C_VL,
    P_D_M, P_D_P, P_E, P_ETA_MM, P_ETA_MP, P_ETA_VM, P_ETA_VP, P_F_SP_MAX, P_H,
    P_I_EM, P_I_GM, P_J_EM, P_J_K1, P_K_MAKEUP, P_K_MAX, P_K_MIN, P_K_RESTR, P_K_VALVE,
    P_M_C, P_M_N, P_M_PL, P_MC_EM, P_MC_K1, P_MU, P_P_TR, P_RESTITUTION, P_S2_II,
    P_S_I, P_S_II, P_V_0, P_V_HST, P_W_EPS, P_W_N, P_X_C0, P_X_PL_CONTACT, P_X_PL_LEFT,
    P_X_PL_NULL, P_X_PL_RIGHT, P_I_KES, P_T_OIL, P_C_LEAK, P_P_CAV, P_D_PORT, P_LIM_RATE,
)

N_STATES = 8
S_XPL, S_VPL, S_XC, S_VC, S_P0, S_PA, S_WE, S_WK = range(8)

N_INPUTS = 8
U_EM_ENABLE, U_EM_SPEED_SET, U_DISP_SET, U_RELIEF_ACTIVE, U_RELIEF_SET, U_PX10, U_PX06, U_HEARTBEAT = range(8)

#: power terms [W] returned by :func:`derivs`
N_POWERS = 7
PW_EM, PW_A7V, PW_ZM44, PW_RELIEF, PW_FRICTION, PW_CONTROL, PW_MAKEUP = range(7)

#: accumulators: the integrals of the power terms [J], then impact loss [J], impact counts
N_ACC = 13
ACC_IMPACT = 7
ACC_SPOOL_HITS = 8
ACC_PISTON_HITS = 9
ACC_LIMITER = 10        # state, not energy: the stroke limiter's position as k_hat (rate-limited)
ACC_LIMITER_WORK = 11   # work the stroke limiter did pushing the piston [J]
ACC_REJECTED = 12       # substeps taken again (error estimate above tolerance)


#: derived outputs of :func:`outputs`
N_OUT = 16
(O_EM_SPEED, O_KES1_SPEED, O_KES2_SPEED, O_PA, O_P0, O_K, O_XPL, O_A7V_TORQUE, O_ZM44_TORQUE,
 O_T_OIL, O_VPL, O_XC, O_VC, O_Q_A7V, O_Q_ZM44, O_Q_RELIEF) = range(N_OUT)




@njit(cache=True, inline="always", error_model="numpy")
def ssqrt(dp, p_tr):
    """Regularised signed square root: sign(dp) sqrt|dp| for |dp| >> p_tr, linear near 0."""
    return dp / math.sqrt(math.sqrt(dp * dp + p_tr * p_tr))


@njit(cache=True, inline="always", error_model="numpy")
def smooth_sign(x):
    """Algebraic sigmoid x / sqrt(1 + x^2): the regularised sign of Coulomb friction."""
    return x / math.sqrt(1.0 + x * x)


@njit(cache=True, inline="always", error_model="numpy")
def em_torque(w, p):
    """EM torque polynomial A22 [N·m] at shaft speed w [rad/s] (enabled)."""
    r = w / p[P_W_N]
    r2 = r * r
    return p[P_M_N] * (p[P_MU] + p[P_B] * r2 - p[P_C] * r2 * r2)


@njit(cache=True, inline="always", error_model="numpy")
def em_sync_speed(p):
    """Zero-torque (synchronous) speed of the A22 curve [rad/s]: mu + b r^2 - c r^4 = 0."""
    b, c = p[P_B], p[P_C]
    return p[P_W_N] * math.sqrt((b + math.sqrt(b * b + 4.0 * c * p[P_MU])) / (2.0 * c))


@njit(cache=True, inline="always", error_model="numpy")
def em_drive_torque(w, w_set, p):
    """EM torque behind its frequency converter [N·m] at shaft speed w for the speed command w_set [rad/s].

    ``w_set <= 0``: the drive runs at its nominal frequency, the mains curve
    A22 (the paper's EM; the default of every cyclogram).  Note the step at
    0+: a small positive command holds the shaft near standstill, 0 is the
    mains curve; a ramp down should end at a small positive speed.  At
    ``w_set = w_sync`` the curve equals A22 within the current limit.  ``w_set > 0``: V/f
    control, the synchronous speed moved to ``w_set`` with the same
    torque-slip curve, ``M(w) = M_A22(w + w_sync - w_set)`` (constant flux
    below the nominal frequency); above it the flux falls as ``w_sync / w_set``
    and the torque with its square (field weakening).  The converter's current
    limit caps the torque, motoring and braking alike, at the starting torque
    ``mu M_N`` (the polynomial is a fit of the motoring range and would grow
    without bound at large negative slip).
    """
    if w_set <= 0.0:
        return em_torque(w, p)
    w0 = em_sync_speed(p)
    m = em_torque(max(w + w0 - w_set, 0.0), p)      # A22 is even in w: no mirror below standstill
    if w_set > w0:
        m *= (w0 / w_set) ** 2
    m_max = p[P_MU] * p[P_M_N]
    return min(max(m, -m_max), m_max)


@njit(cache=True, inline="always", error_model="numpy")
def k_hat(x_c, p):
    """Dimensionless A7V displacement from the piston position (linear map)."""
    return p[P_K_MIN] + (p[P_K_MAX] - p[P_K_MIN]) * x_c / p[P_H]


@njit(cache=True, inline="always", error_model="numpy")
def xc_max(u, p):
    """Upper stop of the piston [m]: full stroke, or less when the stroke limiter is set.

    Inside :func:`step` the limiter entry of ``u`` is the limiter's actual,
    rate-limited position, not the command.
    """
    ks = min(max(u[U_DISP_SET], p[P_K_MIN]), p[P_K_MAX])
    return p[P_H] * (ks - p[P_K_MIN]) / (p[P_K_MAX] - p[P_K_MIN])


@njit(cache=True, inline="always", error_model="numpy")
def spool_force(y, p, v):
    """Net force on spool 16 at velocity v (A6 without the impact term) [N], + to the right."""
    x, pA = y[0], y[5]
    spring = 0.0
    if x >= p[P_X_PL_CONTACT]:
        spring = p[P_C2] * (x - p[P_X_PL_CONTACT])
    return p[P_S_I] * pA - spring - p[P_B_PL] * v - p[P_B2_PL] * v * abs(v)


@njit(cache=True, inline="always", error_model="numpy")
def piston_force(y, p, vc):
    """Net force on control piston 15 at velocity vc (A11 without the impact terms) [N], + towards k_max."""
    xc, p0, pA = y[2], y[4], y[5]
    f_spring = p[P_F_SP_MAX] - p[P_C1] * (p[P_X_C0] + xc)
    return f_spring + p[P_S_II] * pA - p[P_S2_II] * p0 - p[P_B_C] * vc


@njit(cache=True, inline="always", error_model="numpy")
def unit_law(d_signed, w, pA, eta_v, eta_m):
    """One hydraulic unit on the circuit: line flow [m^3/s], shaft load torque [N·m], loss [W].

    ``d_signed`` is the displacement per radian [m^3/rad], + when forward
    rotation pushes oil into the line.  The mode follows the power flow, not
    the valve positions (assumption d: the same efficiencies either way):
    pumping (p_A q_geo >= 0) delivers eta_v q_geo and needs D p_A / eta_m;
    motoring takes q_geo / eta_v and gives D p_A eta_m.  The load torque is
    + when the unit takes power from its shaft.  The loss is >= 0 in both modes.
    """
    q_geo = d_signed * w
    if pA * q_geo >= 0.0:
        q = eta_v * q_geo
        m = d_signed * pA / eta_m
    else:
        q = q_geo / eta_v
        m = d_signed * pA * eta_m
    return q, m, m * w - pA * q


@njit(cache=True, inline="always", error_model="numpy")
def derivs(y, u, p, dy, pw):
    """Right-hand side of Eq. 11 (as derived in the module docstring) and its power terms.

    Args:
        y: (8,) state.  u: (8,) inputs.  p: parameter vector.
        dy: (8,) output, dy/dt.
        pw: (7,) output, power terms [W]: EM input, A7V loss, ZM44 loss, relief
            loss, friction loss, control-circuit loss, makeup (check valve) loss.
    """
    x, v, xc, vc, p0, pA, wE, wK = y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7]
    p_tr = p[P_P_TR]
    reverse = u[U_PX10] > 0.5
    # ---- spool 16 (A6)
    damp_pl = p[P_B_PL] * v + p[P_B2_PL] * v * abs(v)
    a_pl = spool_force(y, p, v) / p[P_M_PL]
    # resting contact with an end stop: the stop's reaction cancels the push
    if (x <= p[P_X_PL_LEFT] and a_pl < 0.0 and v <= 0.0) or (x >= p[P_X_PL_RIGHT] and a_pl > 0.0 and v >= 0.0):
        a_pl = 0.0
    dy[0] = v
    dy[1] = a_pl
    # ---- control piston 15 (A11)
    damp_c = p[P_B_C] * vc
    a_c = piston_force(y, p, vc) / p[P_M_C]
    if (xc <= 0.0 and a_c < 0.0 and vc <= 0.0) or (xc >= xc_max(u, p) and a_c > 0.0 and vc >= 0.0):
        a_c = 0.0
    dy[2] = vc
    dy[3] = a_c
    # ---- control valve 7 (A13), restrictor 11 (A14), chamber (A12/A16)
    q_in = 0.0   # p_A -> chamber
    q_out = 0.0  # chamber -> tank
    # metering area f |x - x_l| / d, at most f (the maximum flow section)
    opening = p[P_K_VALVE] * min(abs(x - p[P_X_PL_NULL]), p[P_D_PORT])
    # directional valve 8 (PX06) selects the k4/k5 table: regime A or regime B
    feed = (x > p[P_X_PL_NULL]) != (u[U_PX06] > 0.5)
    if feed:
        q_in = opening * ssqrt(pA - p0, p_tr)
    else:
        q_out = opening * ssqrt(p0, p_tr)
    q_r = p[P_K_RESTR] * ssqrt(p0, p_tr)
    vol0 = p[P_V_0] - p[P_S2_II] * xc
    x_net = q_in - q_out - q_r + p[P_S2_II] * vc
    cav = 0.0
    if p0 <= p[P_P_CAV] and x_net < 0.0:
        # the oil cavitates: a vapour cavity takes the volume, p_0 stays at
        # the cavitation pressure; the energy p_0 x_net is not stored in the fluid
        cav = p0 * x_net
        x_net = 0.0
    dy[4] = p[P_E] / vol0 * x_net
    # ---- hydraulic units (A18, A23, A26); PX10 (valve 9) sets which unit
    # pushes into the line when turning forward: regime A the A7V, regime B the ZM44
    k = k_hat(xc, p)
    w_p = wE / p[P_I_EM]          # A7V shaft
    w_m = wK / p[P_I_GM]          # ZM44 shaft
    s_p = -1.0 if reverse else 1.0
    q_p, m_a7v, loss_p = unit_law(s_p * p[P_D_P] * k, w_p, pA, p[P_ETA_VP], p[P_ETA_MP])
    q_m, m_zm, loss_m = unit_law(-s_p * p[P_D_M], w_m, pA, p[P_ETA_VM], p[P_ETA_MM])
    # laminar cross-port leakage of the ZM44 (high-pressure line to tank)
    q_leak = p[P_C_LEAK] * pA
    loss_m += pA * q_leak
    # ---- relief valve 13 (A19)
    if u[U_RELIEF_ACTIVE] > 0.5:
        q_rf = p[P_C_VL] * max(pA - u[U_RELIEF_SET], 0.0)
    else:
        q_rf = p[P_C_VENT] * max(pA, 0.0)
    q_mk = 0.0
    if pA < 0.0:
        q_mk = p[P_K_MAKEUP] * ssqrt(-pA, p_tr)
    q_ctrl = q_in + p[P_S_I] * v + p[P_S_II] * vc
    dy[5] = p[P_E] / p[P_V_HST] * (q_p + q_m - q_leak - q_rf - q_ctrl + q_mk)
    # ---- shafts (A21, A25) with friction (EM bearings, V-belt, KES2 windage)
    eps = p[P_W_EPS]
    mf_e = p[P_MC_EM] * smooth_sign(wE / eps) + p[P_BV_EM] * wE
    mf_k = p[P_MC_K1] * smooth_sign(wK / eps) + p[P_BV_K1] * wK
    m_em = 0.0
    if u[U_EM_ENABLE] > 0.5:
        m_em = em_drive_torque(wE, u[U_EM_SPEED_SET], p)
    dy[6] = (m_em - mf_e - m_a7v / p[P_I_EM]) / p[P_J_EM]
    dy[7] = (-m_zm / p[P_I_GM] - mf_k) / p[P_J_K1]
    # ---- power terms [W]
    pw[0] = m_em * wE
    pw[1] = loss_p
    pw[2] = loss_m
    pw[3] = pA * q_rf
    pw[4] = mf_e * wE + mf_k * wK
    # the last term: with E constant the compression energy V p_0^2 / (2E) of
    # a chamber whose wall moves changes by -S'_II v_c p_0^2 / (2E) besides p_0 x_net
    pw[5] = (q_in * (pA - p0) + q_out * p0 + q_r * p0
             + damp_pl * v + damp_c * vc + cav + p[P_S2_II] * vc * p0 * p0 / (2.0 * p[P_E]))
    pw[6] = -pA * q_mk


@njit(cache=True, error_model="numpy", _nrt=False)
def control_energy(y, p):
    """Energy stored in the control system [J]: spool and piston kinetic and spring energy, p_0 fluid."""
    x, v, xc, vc, p0 = y[0], y[1], y[2], y[3], y[4]
    e = 0.5 * p[P_M_PL] * v * v + 0.5 * p[P_M_C] * vc * vc
    if x > p[P_X_PL_CONTACT]:
        e += 0.5 * p[P_C2] * (x - p[P_X_PL_CONTACT]) ** 2
    # piston spring: F = F_max - c1 (x_c0 + x) = -dU/dx
    e += -(p[P_F_SP_MAX] - p[P_C1] * p[P_X_C0]) * xc + 0.5 * p[P_C1] * xc * xc
    e += (p[P_V_0] - p[P_S2_II] * xc) * p0 * p0 / (2.0 * p[P_E])
    return e


@njit(cache=True, error_model="numpy", _nrt=False)
def stored_energy(y, p, out):
    """Stored energies [J]: EM shaft (with KES2), KES1, circuit fluid, control system."""
    out[0] = 0.5 * p[P_J_EM] * y[6] * y[6]
    out[1] = 0.5 * p[P_J_K1] * y[7] * y[7]
    out[2] = p[P_V_HST] * y[5] * y[5] / (2.0 * p[P_E])
    out[3] = control_energy(y, p)


@njit(cache=True, inline="always", error_model="numpy")
def _rebound(v, side, f_static, mass, h, p, acc, counter):
    """Velocity after a contact with the stop on ``side`` (-1 lower, +1 upper)."""
    if v * side <= 0.0:          # already moving away from the stop
        return v
    r = p[P_RESTITUTION]
    pushes_in = f_static * side > 0.0
    v_rest = 1e-3
    if pushes_in:
        v_rest = max(v_rest, 2.0 * abs(f_static) / mass * h / max(r, 1e-3))
    if abs(v) <= v_rest:
        return 0.0               # resting contact
    acc[counter] += 1.0
    return -r * v


@njit(cache=True, inline="always", error_model="numpy")
def _stops(y, u, p, h, v_stop, acc):
    """Apply the end stops (A5, A10) as impulses; keep mass and energy accounts right.

    A body past a stop is put back on it.  The oil its overshoot displaced is
    given back: p_0 and p_A are corrected by the volume the projection moves
    (E S dx / V), so the chambers keep their mass.  A contact whose rebound
    would be cancelled within one substep by the static force pushing the
    body into the stop (|v_in| r < 2 |F(v=0)/m| h), or slower than 1 mm/s, is
    resting contact: the body stops there (the Zeno sequence of ever smaller
    bounces summed up) and is not counted as an impact.  The energy the
    projection removes is booked as impact loss; where the stroke limiter
    moved into the piston, as the limiter's work.
    """
    top = xc_max(u, p)
    lo_c, hi_c = 0.0, top
    if p[P_X_PL_LEFT] <= y[0] <= p[P_X_PL_RIGHT] and lo_c <= y[2] <= hi_c:
        return _cavitation_floor(y, p, acc)
    e0 = control_energy(y, p) + p[P_V_HST] * y[5] * y[5] / (2.0 * p[P_E])
    x_old, xc_old = y[0], y[2]
    pushed = False
    if y[0] < p[P_X_PL_LEFT]:
        y[0] = p[P_X_PL_LEFT]
        y[1] = _rebound(y[1], -1.0, spool_force(y, p, 0.0), p[P_M_PL], h, p, acc, ACC_SPOOL_HITS)
    elif y[0] > p[P_X_PL_RIGHT]:
        y[0] = p[P_X_PL_RIGHT]
        y[1] = _rebound(y[1], 1.0, spool_force(y, p, 0.0), p[P_M_PL], h, p, acc, ACC_SPOOL_HITS)
    if y[2] < lo_c:
        y[2] = lo_c
        y[3] = _rebound(y[3], -1.0, piston_force(y, p, 0.0), p[P_M_C], h, p, acc, ACC_PISTON_HITS)
    elif y[2] > hi_c:
        pushed = v_stop < 0.0                     # the limiter is coming down onto the piston
        y[2] = hi_c
        if pushed:
            y[3] = min(y[3], v_stop)
        else:
            y[3] = _rebound(y[3], 1.0, piston_force(y, p, 0.0), p[P_M_C], h, p, acc, ACC_PISTON_HITS)
    # oil displaced by the overshoot goes back: spool and piston areas on the
    # p_A side (volumes S_I x_pl and S_II x_c), the p_0 chamber (V_0 - S'_II x_c)
    dx_pl, dx_c = y[0] - x_old, y[2] - xc_old
    y[5] -= p[P_E] * (p[P_S_I] * dx_pl + p[P_S_II] * dx_c) / p[P_V_HST]
    y[4] += p[P_E] * p[P_S2_II] * dx_c / (p[P_V_0] - p[P_S2_II] * y[2])
    de = e0 - control_energy(y, p) - p[P_V_HST] * y[5] * y[5] / (2.0 * p[P_E])
    if pushed:
        acc[ACC_LIMITER_WORK] -= de
    else:
        acc[ACC_IMPACT] += de
    _cavitation_floor(y, p, acc)
    return True


@njit(cache=True, inline="always", error_model="numpy")
def _cavitation_floor(y, p, acc):
    """A linearly implicit step can overshoot the control chamber's cavitation
    floor: put p_0 back on it and book the fluid energy removed.  True if it did."""
    if y[4] >= p[P_P_CAV]:
        return False
    vol0 = p[P_V_0] - p[P_S2_II] * y[2]
    acc[PW_CONTROL] += vol0 * (y[4] * y[4] - p[P_P_CAV] * p[P_P_CAV]) / (2.0 * p[P_E])
    y[4] = p[P_P_CAV]
    return True


def make_acc(p: np.ndarray) -> np.ndarray:
    """Fresh accumulators for :func:`step`: energies 0, the stroke limiter open (k_max)."""
    acc = np.zeros(N_ACC)
    acc[ACC_LIMITER] = p[P_K_MAX]
    return acc


@njit(cache=True, error_model="numpy", _nrt=False)
def outputs(y, u, p, out):
    """Measured quantities and diagnostics of the state (see the ``O_*`` indices)."""
    k = k_hat(y[2], p)
    pA = y[5]
    s_p = -1.0 if u[U_PX10] > 0.5 else 1.0
    q_a7v, m_a7v, _l = unit_law(s_p * p[P_D_P] * k, y[6] / p[P_I_EM], pA, p[P_ETA_VP], p[P_ETA_MP])
    q_zm, m_zm, _l = unit_law(-s_p * p[P_D_M], y[7] / p[P_I_GM], pA, p[P_ETA_VM], p[P_ETA_MM])
    if u[U_RELIEF_ACTIVE] > 0.5:
        q_rf = p[P_C_VL] * max(pA - u[U_RELIEF_SET], 0.0)
    else:
        q_rf = p[P_C_VENT] * max(pA, 0.0)
    out[O_EM_SPEED] = y[6]
    out[O_KES1_SPEED] = y[7]
    out[O_KES2_SPEED] = y[6] / p[P_I_KES]
    out[O_PA] = pA
    out[O_P0] = y[4]
    out[O_K] = k
    out[O_XPL] = y[0]
    out[O_A7V_TORQUE] = m_a7v
    out[O_ZM44_TORQUE] = m_zm
    out[O_T_OIL] = p[P_T_OIL]
    out[O_VPL] = y[1]
    out[O_XC] = y[2]
    out[O_VC] = y[3]
    out[O_Q_A7V] = q_a7v       # line flow, + into the circuit
    out[O_Q_ZM44] = q_zm       # line flow, + into the circuit
    out[O_Q_RELIEF] = q_rf

