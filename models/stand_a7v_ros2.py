"""The integrator of the stand model: ROS2 with error-controlled substeps.

Integrator: ROS2 (Verwer, Spee, Blom, Hundsdorfer 1999), a 2-stage, second
order, L-stable linearly implicit Rosenbrock/W-method with gamma = 1 + 1/sqrt 2,
and the analytic Jacobian of ``models/stand_a7v_jacobian.py`` (about the cost
of one right-hand side; a forward difference cost nine), refreshed every
``jac_every`` substeps and whenever a substep is rejected.  Why: the system is stiff
(spool and piston modes at 1e3-1e4 1/s, the control chamber and the vented
relief valve up to 1e5 1/s when valve 7 opens wide) and the stiff parameters
are the ones the paper varies (b_pl, f, c_vl ...).  An explicit RK4 would need
substeps below ~20 µs in the worst case; ROS2 is stable for any substep and
damps the unresolved stiff modes instead of ringing (L-stability), and its
order does not drop with an approximate Jacobian (W-method property).
Energy accumulators integrate the power terms by the trapezoidal rule over
each substep.

:func:`step` allocates nothing (the LU's pivots live in a row of the scratch
buffer) and is compiled with ``_nrt=False``: no reference counting of the
views it takes of its scratch buffer, which cost half of a tick (see
``models/stand_tick.py``).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from models.linalg import lu_factor, lu_solve
from models.stand_a7v import ACC_LIMITER, ACC_REJECTED, N_POWERS, N_STATES, U_DISP_SET, _stops, derivs
from models.stand_a7v_jacobian import jacobian
from models.stand_params import P_H, P_K_MAX, P_K_MIN, P_LIM_RATE

#: relative tolerance of a substep's local error estimate (see :func:`step`)
RTOL = 5e-3

GAMMA = 1.0 + 1.0 / math.sqrt(2.0)

# typical magnitudes of the states: the integrator works in z = y / _SCALE
_SCALE = np.array([1e-3, 1e-1, 1e-2, 1e-1, 1e6, 1e6, 1e2, 1e2])
_INV_SCALE = 1.0 / _SCALE
_RATIO = _SCALE[None, :] / _SCALE[:, None]       # J_z = J_y * _RATIO


@njit(cache=True, inline="always", error_model="numpy")
def _build_w(jac, h, w, piv):
    """W = I - gamma h J in the scaled variables z = y / _SCALE, factored in place.

    Unscaled, W spans 1e-3 .. 1e13 (condition ~1e17) and the solve returns noise.
    """
    n = N_STATES
    for i in range(n):
        for j in range(n):
            w[i, j] = -GAMMA * h * jac[i, j] * _RATIO[i, j]
        w[i, i] += 1.0
    lu_factor(w, piv)


@njit(cache=True, inline="always", error_model="numpy")
def _ros2_try(y, ui, p, h, f0, w, piv, k1, k2, ytmp, ftmp, rhs, ynew, pw):
    """One ROS2 substep from y into ynew; returns the scaled local error estimate.

    The estimate compares ROS2 with its embedded first-order solution
    y + h k1: err = h (k1 + k2) / 2, relative to RTOL max(|y|, scale) on the
    circuit pressure and the two speeds.  The spool, piston and control
    pressure are fast, stiff states that ROS2 damps (L-stability); their local
    error does not decide a substep.
    """
    n = N_STATES
    for i in range(n):
        rhs[i] = f0[i] * _INV_SCALE[i]
    lu_solve(w, piv, rhs, k1)
    for i in range(n):
        k1[i] *= _SCALE[i]
        ytmp[i] = y[i] + h * k1[i]
    derivs(ytmp, ui, p, ftmp, pw)
    for i in range(n):
        rhs[i] = (ftmp[i] - 2.0 * k1[i]) * _INV_SCALE[i]
    lu_solve(w, piv, rhs, k2)
    e = 0.0
    for i in range(n):
        k2[i] *= _SCALE[i]
        ynew[i] = y[i] + 1.5 * h * k1[i] + 0.5 * h * k2[i]
        if i >= 5:   # p_A and the two speeds: the slow, energy-carrying states
            err = abs(0.5 * h * (k1[i] + k2[i])) / (RTOL * max(abs(y[i]), _SCALE[i]))
            if err > e:
                e = err
    return e


@njit(cache=True, error_model="numpy", _nrt=False)
def step(y, u, p, dt, substeps, acc, work, jac_every=1):
    """Advance the full model by one control tick ``dt`` [s] in ROS2 substeps.

    The tick is split into ``substeps`` substeps.  A substep whose local error
    estimate exceeds the tolerance is taken again, first with a fresh
    Jacobian, then with half the substep (down to 1/64): this catches the
    switches of the model (valves opening, check valves, stops, a unit going
    from pumping to motoring), where a stale Jacobian lets a linearly implicit
    method settle on a spurious fixed point.  The substeps grow back to their
    nominal size when the error is small again.  The number of substeps is a
    function of the state only: the result does not depend on the wall clock.

    Args:
        y: (8,) state, updated in place.
        u: (8,) inputs, held constant over the tick (zero-order hold).
        p: parameter vector.
        dt: tick [s].  substeps: nominal ROS2 substeps per tick.
        acc: (N_ACC,) energy accumulators [J], counters and the stroke
            limiter's position, updated in place.
        work: (27, 8) scratch buffer (see :func:`make_work`).
        jac_every: refresh the Jacobian every this many accepted substeps (ROS2
            keeps its order with a stale Jacobian).
    """
    n = N_STATES
    # rows, so that every matrix and vector is contiguous
    w = work[0:n]
    jac = work[n:2 * n]
    f0 = work[2 * n]
    k1 = work[2 * n + 1]
    k2 = work[2 * n + 2]
    ytmp = work[2 * n + 3]
    ftmp = work[2 * n + 4]
    rhs = work[2 * n + 5]
    pw0 = work[2 * n + 6, 0:N_POWERS]
    pw1 = work[2 * n + 7, 0:N_POWERS]
    ui = work[2 * n + 8]
    ynew = work[2 * n + 9]
    piv = work[2 * n + 10]          # the LU's row permutation, as float64 indices
    # the stroke limiter moves to its command at a finite rate; the kernel
    # sees its actual position through a copy of the inputs
    for i in range(n):
        ui[i] = u[i]
    target = min(max(u[U_DISP_SET], p[P_K_MIN]), p[P_K_MAX])
    ui[U_DISP_SET] = acc[ACC_LIMITER]
    h_nom = dt / substeps
    h_min = h_nom / 64.0
    h_cur = h_nom
    derivs(y, ui, p, f0, pw0)
    jacobian(y, ui, p, jac)
    _build_w(jac, h_nom, w, piv)
    h_w = h_nom
    fresh = True
    accepted = 0
    t_done = 0.0
    while t_done < dt * (1.0 - 1e-9):
        h = min(h_cur, dt - t_done)
        if h != h_w:
            _build_w(jac, h, w, piv)
            h_w = h
        e = _ros2_try(y, ui, p, h, f0, w, piv, k1, k2, ytmp, ftmp, rhs, ynew, pw1)
        if e > 1.0:
            if not fresh:
                jacobian(y, ui, p, jac)
                _build_w(jac, h, w, piv)
                fresh = True
                acc[ACC_REJECTED] += 1.0
                continue
            if h > h_min * 1.0000001:
                h_cur = 0.5 * h
                acc[ACC_REJECTED] += 1.0
                continue
        # accept
        for i in range(n):
            y[i] = ynew[i]
        lim = acc[ACC_LIMITER]
        v_stop = 0.0
        if lim != target:
            dk = p[P_LIM_RATE] * h
            new = min(target, lim + dk) if target > lim else max(target, lim - dk)
            v_stop = (new - lim) / h * p[P_H] / (p[P_K_MAX] - p[P_K_MIN])
            acc[ACC_LIMITER] = new
            ui[U_DISP_SET] = new
        derivs(y, ui, p, f0, pw1)
        for i in range(N_POWERS):
            acc[i] += 0.5 * h * (pw0[i] + pw1[i])
        if _stops(y, ui, p, h, v_stop, acc):
            derivs(y, ui, p, f0, pw1)
        for i in range(N_POWERS):
            pw0[i] = pw1[i]
        t_done += h
        accepted += 1
        fresh = False
        if e < 0.25 and h_cur < h_nom:
            h_cur = min(h_nom, 2.0 * h_cur)
        if accepted % jac_every == 0 and t_done < dt * (1.0 - 1e-9):
            jacobian(y, ui, p, jac)
            _build_w(jac, min(h_cur, dt - t_done), w, piv)
            h_w = min(h_cur, dt - t_done)
            fresh = True


def make_work() -> np.ndarray:
    """Scratch buffer for :func:`step`."""
    return np.zeros((2 * N_STATES + 11, N_STATES))
