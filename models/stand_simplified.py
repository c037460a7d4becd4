"""The simplified stand model the paper compares with (seed 000, Section 5.2).

"This model consists of the last two equations of the system (11), which
describe the inertial loads behavior", driven by the circuit pressure p_A (and
the displacement k_hat) of the full model or of the measurement.  In SI, with
D = V / (2 pi):

    J_EM  w_EM'  = k_E M_N (mu + b r^2 - c r^4) - k_8 D_P k_hat p_A / i_iEM
    J_KES1 w_K1' = k_8 D_M p_A / i_iGM

k_8 = +1 in regime A (PX10 normal), -1 in regime B (PX10 reversed); k_E is
em/enable.  No efficiencies and no friction: that is what makes it "theory".
While the relief valve is vented the circuit carries no load, and the model is
re-synchronised to the full model's speeds, so each regime starts from the
measured state as in Fig. 8.

Integrator: Heun (explicit trapezoid) with p_A and k_hat interpolated linearly
over the substep; the two speed equations are not stiff (|lambda| < 10 1/s).
"""
from __future__ import annotations

from numba import njit

from models.stand_a7v import U_EM_ENABLE, U_EM_SPEED_SET, U_PX10, em_drive_torque
from models.stand_params import P_D_M, P_D_P, P_I_EM, P_I_GM, P_J_EM, P_J_K1


@njit(cache=True, inline="always", error_model="numpy")
def _rates(wE, pA, k, u, p):
    k8 = -1.0 if u[U_PX10] > 0.5 else 1.0
    m_em = em_drive_torque(wE, u[U_EM_SPEED_SET], p) if u[U_EM_ENABLE] > 0.5 else 0.0
    dwe = (m_em - k8 * p[P_D_P] * k * pA / p[P_I_EM]) / p[P_J_EM]
    dwk = k8 * p[P_D_M] * pA / p[P_I_GM] / p[P_J_K1]
    return dwe, dwk


@njit(cache=True, error_model="numpy", _nrt=False)
def simplified_step(ws, pA0, k0, pA1, k1, u, p, dt, substeps):
    """Advance ``ws = [w_EM, w_KES1]`` by ``dt`` with p_A, k_hat going linearly from (pA0, k0) to (pA1, k1)."""
    h = dt / substeps
    for s in range(substeps):
        a0 = s / substeps
        a1 = (s + 1) / substeps
        pa_s = pA0 + (pA1 - pA0) * a0
        k_s = k0 + (k1 - k0) * a0
        pa_e = pA0 + (pA1 - pA0) * a1
        k_e = k0 + (k1 - k0) * a1
        d1e, d1k = _rates(ws[0], pa_s, k_s, u, p)
        we = ws[0] + h * d1e
        d2e, d2k = _rates(we, pa_e, k_e, u, p)
        ws[0] += 0.5 * h * (d1e + d2e)
        ws[1] += 0.5 * h * (d1k + d2k)
