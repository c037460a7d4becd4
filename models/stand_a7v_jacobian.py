"""The analytic Jacobian of the stand model's right-hand side (``models/stand_a7v.py``).

``jacobian(y, u, p, jac)`` fills ``jac[i, j] = d(dy_i/dt)/d y_j`` of
:func:`models.stand_a7v.derivs`, branch by branch: each switch of the model
(resting contact at a stop, cavitation of the control chamber, the metering
edge of valve 7, the pumping/motoring mode of a unit, the relief valve's
opening, the anti-cavitation check valve, the EM drive's current limit) is
evaluated at ``y`` and the derivative of the branch taken is returned; at a
switch the branch is the one ``derivs`` takes, except exactly on the edge of
the relief or the makeup valve, where it is the side p_A moves to, and the
row of a cavitating control chamber, which holds p_0 on its floor (see
:func:`jacobian`).  It costs about one ``derivs`` call where the
forward-difference Jacobian cost nine.

The partials, derived from the equations in the docstring of
``models/stand_a7v.py`` (rows: the derivative of state i; units follow, e.g.
row p_A, column w_EM is [Pa/s per rad/s]):

* spool (row 1): ``a = (S_I p_A - c_2 [x >= x_bar](x - x_bar) - b v - b' v|v|) / m``
  -> ``da/dx = -c_2 [x >= x_bar] / m``, ``da/dv = -(b + 2 b'|v|) / m``,
  ``da/dp_A = S_I / m``; zero in resting contact;
* piston (row 3): ``da/dx_c = -c_1 / m_c``, ``da/dv_c = -b_c / m_c``,
  ``da/dp_A = S_II / m_c``, ``da/dp_0 = -S'_II / m_c``; zero in resting contact;
* control chamber (row 4): ``p_0' = E X / V_c`` with ``V_c = V_0 - S'_II x_c``
  -> ``dp_0'/dx_c = E X S'_II / V_c^2`` and ``E / V_c`` times the partials of
  ``X = q_in - q_out - q_r + S'_II v_c``; the regularised root
  ``s(d) = d (d^2 + t^2)^(-1/4)`` has ``s'(d) = (d^2 + t^2)^(-1/4) (1 - d^2 / (2 (d^2 + t^2)))``;
  while the chamber cavitates the row holds p_0 (:data:`HOLD_RATE`, see
  :func:`jacobian`);
* circuit (row 5): ``E / V`` times the partials of the line flows: a unit's
  flow ``c_v D w`` (``c_v`` = eta_v pumping, 1/eta_v motoring, D = +-D_P k(x_c)
  for the A7V, -+D_M for the ZM44), the leakage, the relief valve's gain where
  it is open, the makeup valve, and the control circuit's intake
  ``q_in + S_I v + S_II v_c``;
* shafts (rows 6, 7): the drive's torque slope, the Coulomb friction's
  ``M_c (1 + r^2)^(-3/2) / eps`` with ``r = w / eps`` plus the viscous ``b_v``,
  and the units' torques ``c_m D p_A`` (``c_m`` = 1/eta_m pumping, eta_m motoring).

A test compares every entry with central differences of ``derivs`` at states
across the regimes (``tests/unit/models/test_stand_jacobian.py``).
"""
from __future__ import annotations

import math

from numba import njit

from models.stand_a7v import (
    U_EM_ENABLE, U_EM_SPEED_SET, U_PX06, U_PX10, U_RELIEF_ACTIVE, U_RELIEF_SET,
    em_sync_speed, em_torque, piston_force, spool_force, xc_max,
)
from models.stand_params import (
    P_B, P_B2_PL, P_B_C, P_B_PL, P_BV_EM, P_BV_K1, P_C, P_C1, P_C2, P_C_LEAK, P_C_VENT, P_C_VL,
    P_D_M, P_D_P, P_D_PORT, P_E, P_ETA_MM, P_ETA_MP, P_ETA_VM, P_ETA_VP, P_H, P_I_EM,
    P_I_GM, P_J_EM, P_J_K1, P_K_MAKEUP, P_K_MAX, P_K_MIN, P_K_RESTR, P_K_VALVE, P_M_C,
    P_M_N, P_M_PL, P_MC_EM, P_MC_K1, P_MU, P_P_CAV, P_P_TR, P_S2_II, P_S_I, P_S_II,
    P_V_0, P_V_HST, P_W_EPS, P_W_N, P_X_PL_CONTACT, P_X_PL_LEFT, P_X_PL_NULL, P_X_PL_RIGHT,
)

#: relaxation rate [1/s] of the held control pressure while the chamber cavitates
#: (far above every mode of the model: 1e5 1/s is the fastest)
HOLD_RATE = 1e9


@njit(cache=True, inline="always", error_model="numpy")
def _root_and_slope(d, t):
    """The regularised root s(d) = d (d^2 + t^2)^(-1/4) [Pa^0.5] and its slope ds/dd [Pa^-0.5]."""
    s2 = d * d + t * t
    q = 1.0 / math.sqrt(math.sqrt(s2))
    return d * q, q * (1.0 - 0.5 * d * d / s2)


@njit(cache=True, inline="always", error_model="numpy")
def _friction_slope(w, mc, bv, eps):
    """d/dw of M_c r / sqrt(1 + r^2) + b_v w with r = w / eps [N·m·s/rad]."""
    r = w / eps
    g = 1.0 / (1.0 + r * r)
    return mc * g * math.sqrt(g) / eps + bv


@njit(cache=True, inline="always", error_model="numpy")
def _em_slope(w, p):
    """dM/dw of the A22 polynomial at w [N·m·s/rad]."""
    r = w / p[P_W_N]
    return p[P_M_N] * (2.0 * p[P_B] * r - 4.0 * p[P_C] * r * r * r) / p[P_W_N]


@njit(cache=True, inline="always", error_model="numpy")
def _em_drive_slope(w, w_set, p):
    """dM/dw of :func:`models.stand_a7v.em_drive_torque` [N·m·s/rad]; 0 where the current limit holds."""
    if w_set <= 0.0:
        return _em_slope(w, p)
    w0 = em_sync_speed(p)
    ws = w + w0 - w_set
    if ws <= 0.0:
        return 0.0
    f = 1.0
    if w_set > w0:
        f = (w0 / w_set) ** 2
    m = em_torque(ws, p) * f
    m_max = p[P_MU] * p[P_M_N]
    if m >= m_max or m <= -m_max:
        return 0.0
    return _em_slope(ws, p) * f


@njit(cache=True, inline="always", error_model="numpy")
def _unit_gains(d_signed, w, pA, eta_v, eta_m):
    """The flow and torque gains of :func:`models.stand_a7v.unit_law` in its current mode.

    Returns (c_v, c_m): line flow = c_v d w, load torque = c_m d p_A.
    """
    if pA * d_signed * w >= 0.0:
        return eta_v, 1.0 / eta_m
    return 1.0 / eta_v, eta_m


@njit(cache=True, error_model="numpy", _nrt=False)
def jacobian(y, u, p, jac):
    """Fill ``jac`` (8, 8) with the partials of :func:`models.stand_a7v.derivs` at (y, u)."""
    x, v, xc, vc, p0, pA, wE, wK = y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7]
    for i in range(8):
        for j in range(8):
            jac[i, j] = 0.0
    p_tr = p[P_P_TR]
    # ---- spool 16
    jac[0, 1] = 1.0
    a_pl = spool_force(y, p, v) / p[P_M_PL]
    if not ((x <= p[P_X_PL_LEFT] and a_pl < 0.0 and v <= 0.0)
            or (x >= p[P_X_PL_RIGHT] and a_pl > 0.0 and v >= 0.0)):
        inv_m = 1.0 / p[P_M_PL]
        if x >= p[P_X_PL_CONTACT]:
            jac[1, 0] = -p[P_C2] * inv_m
        jac[1, 1] = -(p[P_B_PL] + 2.0 * p[P_B2_PL] * abs(v)) * inv_m
        jac[1, 5] = p[P_S_I] * inv_m
    # ---- control piston 15
    jac[2, 3] = 1.0
    a_c = piston_force(y, p, vc) / p[P_M_C]
    if not ((xc <= 0.0 and a_c < 0.0 and vc <= 0.0) or (xc >= xc_max(u, p) and a_c > 0.0 and vc >= 0.0)):
        inv_mc = 1.0 / p[P_M_C]
        jac[3, 2] = -p[P_C1] * inv_mc
        jac[3, 3] = -p[P_B_C] * inv_mc
        jac[3, 4] = -p[P_S2_II] * inv_mc
        jac[3, 5] = p[P_S_II] * inv_mc
    # ---- control valve 7, restrictor 11, chamber: partials of the flows
    dx = x - p[P_X_PL_NULL]
    opening = p[P_K_VALVE] * min(abs(dx), p[P_D_PORT])
    d_open = 0.0                                   # d opening / dx
    if abs(dx) < p[P_D_PORT]:
        d_open = p[P_K_VALVE] if dx > 0.0 else -p[P_K_VALVE]
    feed = (x > p[P_X_PL_NULL]) != (u[U_PX06] > 0.5)
    qin_x = qin_p0 = qin_pA = 0.0                  # partials of q_in (p_A -> chamber)
    q_in = q_out = 0.0
    qout_x = qout_p0 = 0.0
    if feed:
        s, ds = _root_and_slope(pA - p0, p_tr)
        q_in = opening * s
        qin_x, qin_pA, qin_p0 = d_open * s, opening * ds, -opening * ds
    else:
        s, ds = _root_and_slope(p0, p_tr)
        q_out = opening * s
        qout_x, qout_p0 = d_open * s, opening * ds
    s_r, ds_r = _root_and_slope(p0, p_tr)
    q_r = p[P_K_RESTR] * s_r
    vol0 = p[P_V_0] - p[P_S2_II] * xc
    x_net = q_in - q_out - q_r + p[P_S2_II] * vc
    if p0 <= p[P_P_CAV] and x_net < 0.0:
        # The chamber cavitates: derivs holds p_0 (p_0' = 0 whatever the other
        # states do), a one-sided floor.  The row is a very fast relaxation
        # onto the held value, so the linear stages keep p_0 where it is.
        # (The forward difference used before saw the chamber fill on its
        # upper side and gave the same: a diagonal of ~1e9 1/s.)  A zero row
        # would let the second stage see the filling chamber explicitly: p_0
        # overshoots by E/V_c ~ 1e5 1/s times the substep and kicks the piston
        # (seen: below the stroke limiter, and an energy account off by 10 %).
        jac[4, 4] = -HOLD_RATE
    else:
        g = p[P_E] / vol0
        jac[4, 0] = g * (qin_x - qout_x)
        jac[4, 2] = g * x_net * p[P_S2_II] / vol0
        jac[4, 3] = g * p[P_S2_II]
        jac[4, 4] = g * (qin_p0 - qout_p0 - p[P_K_RESTR] * ds_r)
        jac[4, 5] = g * qin_pA
    # ---- circuit: the units, leakage, relief valve, makeup, control intake
    s_p = -1.0 if u[U_PX10] > 0.5 else 1.0
    dk_dxc = (p[P_K_MAX] - p[P_K_MIN]) / p[P_H]
    k = p[P_K_MIN] + dk_dxc * xc
    d_p = s_p * p[P_D_P] * k                       # A7V displacement [m^3/rad], signed
    d_m = -s_p * p[P_D_M]                          # ZM44
    w_p = wE / p[P_I_EM]
    w_m = wK / p[P_I_GM]
    cv_p, cm_p = _unit_gains(d_p, w_p, pA, p[P_ETA_VP], p[P_ETA_MP])
    cv_m, cm_m = _unit_gains(d_m, w_m, pA, p[P_ETA_VM], p[P_ETA_MM])
    # Exactly on the edge of the relief valve or of the makeup valve (p_A at
    # the setting or at 0, as at the start of a run) the slope of the side
    # p_A is moving to, judged by the line's net inflow with the valves shut:
    # a W-method that misses a stiff valve it is about to open is explicit on
    # it (seen: the first tick rejected and refused), one that adds a valve
    # it moves away from is too stiff (p_A of the first tick off by half).
    inflow = (cv_p * d_p * w_p + cv_m * d_m * w_m - p[P_C_LEAK] * pA
              - q_in - p[P_S_I] * v - p[P_S_II] * vc)
    rising = inflow >= 0.0
    dq_pA = -p[P_C_LEAK] - qin_pA
    if u[U_RELIEF_ACTIVE] > 0.5:
        if pA > u[U_RELIEF_SET] or (pA == u[U_RELIEF_SET] and rising):
            dq_pA -= p[P_C_VL]
    elif pA > 0.0 or (pA == 0.0 and rising):
        dq_pA -= p[P_C_VENT]
    if pA < 0.0 or (pA == 0.0 and not rising):
        _s, ds_mk = _root_and_slope(-pA, p_tr)
        dq_pA -= p[P_K_MAKEUP] * ds_mk
    gA = p[P_E] / p[P_V_HST]
    jac[5, 0] = -gA * qin_x
    jac[5, 1] = -gA * p[P_S_I]
    jac[5, 2] = gA * cv_p * s_p * p[P_D_P] * dk_dxc * w_p
    jac[5, 3] = -gA * p[P_S_II]
    jac[5, 4] = -gA * qin_p0
    jac[5, 5] = gA * dq_pA
    jac[5, 6] = gA * cv_p * d_p / p[P_I_EM]
    jac[5, 7] = gA * cv_m * d_m / p[P_I_GM]
    # ---- shafts
    m_slope = 0.0
    if u[U_EM_ENABLE] > 0.5:
        m_slope = _em_drive_slope(wE, u[U_EM_SPEED_SET], p)
    inv_je = 1.0 / (p[P_J_EM] * p[P_I_EM])
    jac[6, 2] = -cm_p * s_p * p[P_D_P] * dk_dxc * pA * inv_je
    jac[6, 5] = -cm_p * d_p * inv_je
    jac[6, 6] = (m_slope - _friction_slope(wE, p[P_MC_EM], p[P_BV_EM], p[P_W_EPS])) / p[P_J_EM]
    jac[7, 5] = -cm_m * d_m / (p[P_I_GM] * p[P_J_K1])
    jac[7, 7] = -_friction_slope(wK, p[P_MC_K1], p[P_BV_K1], p[P_W_EPS]) / p[P_J_K1]
