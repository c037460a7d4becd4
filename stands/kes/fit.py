"""Least-squares fit of the KES loss law in integral form (the numerics of ``rig characterise kes``).

The KES stand's rotor obeys (seed 000, Eq. 6 and Fig. 3; ``models/kes_efficiency.py``)::

    J dw/dt = M_shaft - M_brake - M_loss(w, p)
    M_loss(w, p) = a + b w + (c_vac + c_gas p / p_ref) w^2        w >= 0 [rad/s], p [Pa]

The speed is never differentiated.  Each window [t1, t2] of a segment is weighted by a
trapezoid ``phi(t)`` (0 at t1, rising to 1 over ``ramp_s``, 1, falling to 0 at t2) and the
law integrated against it; integrating ``phi dw/dt`` by parts gives::

    J dw_meas = Int phi (M_shaft - M_brake) dt - a Int phi dt - b Int phi w dt
                - c_vac Int phi w^2 dt - c_gas Int phi (p / p_ref) w^2 dt

with ``dw_meas`` = (mean speed over the falling ramp) - (mean speed over the rising ramp).
With ``ramp_s = 0`` this is exactly ``J (w(t2) - w(t1)) = Int_t1^t2 ...``; a ramp makes the
"endpoint" speeds averages over ``ramp_s`` (less sensor noise in ``dw_meas``, no bias).
One row per window; unknowns (a, b, c_vac, c_gas) and J too when it is not given.  The
rows are not weighted (windows of about equal length have about equal noise); the columns
are scaled to unit norm before solving, and the condition number is that of the scaled
matrix (a pure measure of how well the data separate the coefficients).

J is identifiable only from windows with applied torque: in a free spin-down the law is
homogeneous in (J, a, b, c_vac, c_gas), so spin-downs alone give M_loss / J.  c_vac and
c_gas separate only with spin-downs at two or more housing pressures.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from foundation.errors import ConfigError

__all__ = ["Segment", "KesFit", "KesFitError", "fit_kes_losses", "COEFFICIENTS"]

RPM = np.pi / 30.0

#: name, unit, description of the fitted coefficients (order of the covariance matrix, J last)
COEFFICIENTS = (
    ("a", "N·m", "constant loss torque (bearings, seals)"),
    ("b", "N·m·s", "viscous loss coefficient"),
    ("c_vac", "N·m·s²", "windage coefficient at zero housing pressure"),
    ("c_gas", "N·m·s²", "windage coefficient per p_ref of housing pressure"),
    ("J", "kg·m²", "rotor inertia"),
)


class KesFitError(ConfigError):
    """The data cannot identify a coefficient (or is malformed): bad input, exit code 2."""

    def __init__(self, message: str, *, source: str = "<fit>", field: str = "", hint: str = "") -> None:
        super().__init__(source, None, field, message, hint)


@dataclass
class Segment:
    """One stretch of a test with no command change: samples at times ``t`` [s].

    Attributes:
        t: Times [s], increasing.
        w: Rotor speed [rad/s].
        m_shaft: Torque the rotor receives from the drive [N·m], + accelerates it.
        m_brake: Brake torque [N·m], + decelerates the rotor.
        p: Housing pressure [Pa].
        source: The log the segment came from.
        name: Phase or step name, for reports.
    """

    t: np.ndarray
    w: np.ndarray
    m_shaft: np.ndarray
    m_brake: np.ndarray
    p: np.ndarray
    source: str = ""
    name: str = ""

    def __post_init__(self) -> None:
        n = None
        for attr in ("t", "w", "m_shaft", "m_brake", "p"):
            v = np.asarray(getattr(self, attr), dtype=float).reshape(-1)
            if n is not None and v.size != n:
                raise KesFitError(f"segment {self.name!r}: {attr} has {v.size} samples, t has {n}",
                                  source=self.source or "<fit>")
            n = v.size if n is None else n
            setattr(self, attr, v)
        if n and np.any(np.diff(self.t) <= 0):
            raise KesFitError(f"segment {self.name!r}: times must increase", source=self.source or "<fit>")

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    @property
    def applied(self) -> np.ndarray:
        """``M_shaft - M_brake`` [N·m]."""
        return self.m_shaft - self.m_brake


def _as_segment(s: Any, i: int) -> Segment:
    if isinstance(s, Segment):
        return s
    if isinstance(s, dict):
        return Segment(s["t"], s["w"], s["m_shaft"], s["m_brake"], s["p"], s.get("source", ""),
                       s.get("name", f"segment {i}"))
    t, w, ms, mb, p = s
    return Segment(t, w, ms, mb, p, name=f"segment {i}")


@dataclass
class KesFit:
    """Result of :func:`fit_kes_losses` (SI units).

    Attributes:
        a, b, c_vac, c_gas: Loss law coefficients [N·m, N·m·s, N·m·s², N·m·s²].
        J: Inertia [kg·m²], fitted or the one given.
        J_fitted: True when J was an unknown of the fit.
        std_errors: 1-sigma standard errors by name (``J`` only if fitted).
        covariance: Covariance of the fitted unknowns, order ``unknowns``.
        unknowns: Names of the fitted unknowns.
        p_ref: Reference pressure of ``c_gas`` [Pa].
        residual_rms_rad_s: RMS over windows of measured - predicted speed change [rad/s].
        residual_share: ``residual_rms_rad_s`` / RMS of the measured speed change.
        loss_residual_share: ``residual_rms_rad_s`` / RMS of the predicted loss-caused speed
            change (the share of the loss effect the law leaves unexplained).
        condition_number: 2-norm condition number of the column-scaled design matrix.
        n_windows, n_segments: Windows used, segments they came from.
        n_driven_windows: Windows with mean |M_shaft - M_brake| >= ``min_torque_Nm``.
        windows: Per window: ``segment``, ``t1``, ``t2``, ``dw_meas``, ``dw_pred``, ``dw_loss``,
            ``w_mean``, ``p_mean``, ``torque_mean`` (arrays).
        window_s, ramp_s, min_speed_rad_s: The settings used.
        w_max_rad_s, torque_max_Nm, p_range_Pa: Range of the data.
        sources: The logs the segments came from (unique, in order).
    """

    a: float
    b: float
    c_vac: float
    c_gas: float
    J: float
    J_fitted: bool
    std_errors: dict[str, float]
    covariance: np.ndarray
    unknowns: tuple[str, ...]
    p_ref: float
    residual_rms_rad_s: float
    residual_share: float
    loss_residual_share: float
    condition_number: float
    n_windows: int
    n_segments: int
    n_driven_windows: int
    windows: dict[str, np.ndarray]
    window_s: float
    ramp_s: float
    min_speed_rad_s: float
    w_max_rad_s: float
    torque_max_Nm: float
    p_range_Pa: tuple[float, float]
    sources: list[str] = field(default_factory=list)

    def windage(self, p_Pa: float) -> float:
        """``c = c_vac + c_gas p / p_ref`` at housing pressure ``p_Pa`` [N·m·s²]."""
        return self.c_vac + self.c_gas * p_Pa / self.p_ref

    def windage_std_error(self, p_Pa: float) -> float:
        """Standard error of :meth:`windage` (with the covariance of c_vac and c_gas)."""
        i, j = self.unknowns.index("c_vac"), self.unknowns.index("c_gas")
        g = p_Pa / self.p_ref
        var = self.covariance[i, i] + 2 * g * self.covariance[i, j] + g * g * self.covariance[j, j]
        return float(np.sqrt(max(var, 0.0)))

    def loss_torque(self, w, p_Pa) -> np.ndarray:
        """``M_loss(w, p)`` [N·m] of the fitted law (without the ramp below 1 rad/s)."""
        w = np.asarray(w, dtype=float)
        return self.a + self.b * w + self.windage(np.asarray(p_Pa, dtype=float)) * w * w

    def bus_coefficients(self, p_Pa: float) -> tuple[float, float, float]:
        """(a, b, c) of the bus model's ``M_loss = a + b w + c w^2`` at housing pressure ``p_Pa``."""
        return self.a, self.b, self.windage(p_Pa)

    def eta_map(self, p_Pa: float, *, n_max_rpm: float = 8000.0, torque_max_Nm: float | None = None,
                n_speed: int = 41, n_torque: int = 41) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """eta_KES(w, M) = |M| / (|M| + M_loss(w)) on a grid, as the bus model computes it.

        Args:
            p_Pa: Housing pressure [Pa] (sets c).
            n_max_rpm: Top of the speed grid [rpm] (grid 0 .. n_max).
            torque_max_Nm: Top of the torque grid (grid 0 .. max); default the largest
                applied torque in the data (at least 10 N·m).

        Returns:
            ``(w [rad/s] (n_speed,), M [N·m] (n_torque,), eta (n_speed, n_torque))``.
        """
        from models.kes_efficiency import kes_efficiency

        m_top = torque_max_Nm if torque_max_Nm is not None else max(10.0, self.torque_max_Nm)
        w = np.linspace(0.0, n_max_rpm * RPM, n_speed)
        m = np.linspace(0.0, m_top, n_torque)
        a, b, c = self.bus_coefficients(p_Pa)
        eta = np.array([[kes_efficiency(wi, mj, a, b, c) for mj in m] for wi in w])
        return w, m, eta

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types: coefficients with standard errors, residuals, counts, settings."""
        coef = {}
        for name, unit, desc in COEFFICIENTS:
            if name == "J" and not self.J_fitted:
                coef[name] = {"value": self.J, "std_error": None, "unit": unit, "description": desc + " (given)"}
                continue
            coef[name] = {"value": float(getattr(self, name)), "std_error": self.std_errors[name],
                          "unit": unit, "description": desc}
        return {
            "law": "J dw/dt = M_shaft - M_brake - (a + b w + (c_vac + c_gas p/p_ref) w^2)",
            "coefficients": coef, "p_ref_Pa": self.p_ref, "J_fitted": self.J_fitted,
            "residual_rms_rad_s": self.residual_rms_rad_s, "residual_share": self.residual_share,
            "loss_residual_share": self.loss_residual_share, "condition_number": self.condition_number,
            "n_windows": self.n_windows, "n_driven_windows": self.n_driven_windows,
            "n_segments": self.n_segments, "window_s": self.window_s, "ramp_s": self.ramp_s,
            "min_speed_rad_s": self.min_speed_rad_s, "w_max_rad_s": self.w_max_rad_s,
            "torque_max_Nm": self.torque_max_Nm, "p_range_Pa": list(self.p_range_Pa),
            "sources": list(self.sources),
        }


def _trapz(y: np.ndarray, t: np.ndarray) -> float:
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def _window_rows(seg: Segment, i1: int, i2: int, r: int, p_ref: float) -> np.ndarray:
    """[dw_meas, Int phi M_app, Int phi, Int phi w, Int phi w^2, Int phi p/p_ref w^2, w_mean, p_mean, M_mean]."""
    t, w = seg.t[i1:i2 + 1], seg.w[i1:i2 + 1]
    p, m = seg.p[i1:i2 + 1], seg.applied[i1:i2 + 1]
    if r > 0:
        h1, h2 = t[r] - t[0], t[-1] - t[-1 - r]
        phi = np.clip(np.minimum((t - t[0]) / h1, (t[-1] - t) / h2), 0.0, 1.0)
        dw = _trapz(w[-1 - r:], t[-1 - r:]) / h2 - _trapz(w[:r + 1], t[:r + 1]) / h1
    else:
        phi = np.ones_like(t)
        dw = w[-1] - w[0]
    w2 = w * w
    T = t[-1] - t[0]
    return np.array([dw, _trapz(phi * m, t), _trapz(phi, t), _trapz(phi * w, t), _trapz(phi * w2, t),
                     _trapz(phi * (p / p_ref) * w2, t), _trapz(w, t) / T, _trapz(p, t) / T, _trapz(m, t) / T])


def fit_kes_losses(segments: Sequence[Segment | dict | tuple], *, J: float | None = None, p_ref: float = 100.0,
                   window_s: float = 5.0, ramp_s: float | None = None, min_speed_rad_s: float = 2.0,
                   min_torque_Nm: float = 2.0, max_condition: float = 1e8) -> KesFit:
    """Fit (a, b, c_vac, c_gas) and, when ``J`` is None, J to segments of KES stand data.

    Args:
        segments: :class:`Segment` objects, dicts with the same keys, or tuples
            ``(t, w, m_shaft, m_brake, p)``.
        J: Known inertia [kg·m²]; None fits it (needs windows with applied torque).
        p_ref: Reference pressure of ``c_gas`` [Pa].
        window_s: Window length [s]: each segment is cut into equal windows of about this
            length (at least 0.99 of it; a segment of half a window or more gives one window).
        ramp_s: Length of the trapezoid ramps [s] over which the end speeds are averaged;
            default a tenth of ``window_s``; 0 uses the end samples.
        min_speed_rad_s: Windows where the speed falls below this are skipped (the stopped
            rotor and the model's ramp below 1 rad/s).
        min_torque_Nm: A window with mean |M_shaft - M_brake| of at least this counts as driven.
        max_condition: Above this condition number of the scaled design matrix the data
            cannot separate the coefficients (an error naming them).

    Returns:
        A :class:`KesFit`.

    Raises:
        KesFitError: Too few windows for the unknowns; J None without driven windows; all
            windows at one housing pressure (c_vac and c_gas inseparable); an ill-conditioned
            problem (the message names the coefficients involved).
    """
    if window_s <= 0 or p_ref <= 0:
        raise KesFitError("window_s and p_ref must be positive")
    if J is not None and not (np.isfinite(J) and J > 0):
        raise KesFitError(f"J must be a positive inertia in kg·m², got {J!r}")
    ramp = 0.1 * window_s if ramp_s is None else float(ramp_s)
    segs = [_as_segment(s, i) for i, s in enumerate(segments)]
    rows, meta = [], []
    for k, seg in enumerate(segs):
        if seg.t.size < 3 or seg.duration < 0.5 * window_s:
            continue
        n_win = max(1, int(seg.duration / window_s + 0.01))   # (a window 1 % short: the last sample)
        edges = np.searchsorted(seg.t, seg.t[0] + seg.duration * np.arange(n_win + 1) / n_win)
        edges[-1] = seg.t.size - 1
        dt = float(np.median(np.diff(seg.t)))
        r = 0 if ramp <= 0 else max(1, int(round(ramp / dt)))
        for i1, i2 in zip(edges[:-1], edges[1:]):
            if i2 - i1 < max(2, 2 * r + 1):
                continue
            sl = slice(i1, i2 + 1)
            vals = np.concatenate([seg.w[sl], seg.applied[sl], seg.p[sl]])
            if not np.all(np.isfinite(vals)) or np.min(seg.w[sl]) < min_speed_rad_s:
                continue
            rows.append(_window_rows(seg, i1, i2, r, p_ref))
            meta.append((k, seg.t[i1], seg.t[i2]))
    unknowns = ("a", "b", "c_vac", "c_gas") + (("J",) if J is None else ())
    n = len(rows)
    need = len(unknowns) + 1
    if n < need:
        raise KesFitError(f"not enough data: {n} usable window(s) of {window_s:g} s above "
                          f"{min_speed_rad_s:g} rad/s, need at least {need} to fit {', '.join(unknowns)}",
                          hint="record longer segments, or shorten --window-s")
    R = np.array(rows)
    dw, m_int = R[:, 0], R[:, 1]
    losses = R[:, 2:6]
    torque_mean = R[:, 8]
    driven = np.abs(torque_mean) >= min_torque_Nm
    if J is None and not driven.any():
        raise KesFitError(
            "J cannot be identified: no window has applied torque (mean |M_shaft - M_brake| >= "
            f"{min_torque_Nm:g} N·m); free spin-downs determine only M_loss / J",
            field="J", hint="give the inertia (J=..., --inertia-kgm2) or add charge/discharge torque steps")
    p_mean = R[:, 7]
    spread = float(np.ptp(p_mean))
    if spread <= 0.05 * max(float(np.max(np.abs(p_mean))), 1e-3 * p_ref):
        raise KesFitError(
            f"c_vac and c_gas cannot be separated: every window is at a housing pressure of about "
            f"{float(np.mean(p_mean)):.4g} Pa", field="c_gas",
            hint="spin down at two or more housing pressures")
    if J is None:
        A = np.column_stack([losses, dw])
        y = m_int
    else:
        A = losses
        y = m_int - J * dw
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    As = A / scale
    u, sv, vt = np.linalg.svd(As, full_matrices=False)
    cond = float(sv[0] / sv[-1]) if sv[-1] > 0 else float("inf")
    if not cond <= max_condition:
        v = vt[-1]
        names = [unknowns[i] for i in np.argsort(-np.abs(v)) if abs(v[i]) > 0.25]
        raise KesFitError(
            f"the data cannot separate {', '.join(names)} (condition number {cond:.3g} > {max_condition:.3g})",
            field=names[0] if names else "",
            hint="spread the spin-downs over a wider speed range and more housing pressures")
    xs = vt.T @ ((u.T @ y) / sv)
    x = xs / scale
    resid = y - A @ x
    dof = n - len(unknowns)
    s2 = float(resid @ resid) / dof
    cov_s = (vt.T / sv ** 2) @ vt * s2
    cov = cov_s / np.outer(scale, scale)
    se = {name: float(np.sqrt(max(cov[i, i], 0.0))) for i, name in enumerate(unknowns)}
    vals = dict(zip(unknowns, (float(v) for v in x)))
    J_hat = vals.get("J", J)
    if not J_hat > 0:
        raise KesFitError(f"the fitted inertia is not positive (J = {J_hat:.4g} kg·m²): the torque "
                          "windows do not determine it", field="J")
    loss_int = losses @ x[:4]
    dw_pred = (m_int - loss_int) / J_hat
    dw_loss = loss_int / J_hat
    res = dw - dw_pred
    rms = float(np.sqrt(np.mean(res ** 2)))
    rms_dw = float(np.sqrt(np.mean(dw ** 2)))
    rms_loss = float(np.sqrt(np.mean(dw_loss ** 2)))
    used = sorted({k for k, _, _ in meta})
    sources = list(dict.fromkeys(segs[k].source for k in used if segs[k].source))
    w_max = max(float(np.nanmax(s.w)) for s in segs if s.w.size)
    m_max = max(float(np.nanmax(np.abs(s.applied))) for s in segs if s.w.size)
    return KesFit(
        a=vals["a"], b=vals["b"], c_vac=vals["c_vac"], c_gas=vals["c_gas"], J=float(J_hat),
        J_fitted=J is None, std_errors=se, covariance=cov, unknowns=unknowns, p_ref=float(p_ref),
        residual_rms_rad_s=rms, residual_share=rms / rms_dw if rms_dw > 0 else float("inf"),
        loss_residual_share=rms / rms_loss if rms_loss > 0 else float("inf"),
        condition_number=cond, n_windows=n, n_segments=len(used), n_driven_windows=int(driven.sum()),
        windows={"segment": np.array([k for k, _, _ in meta]), "t1": np.array([a for _, a, _ in meta]),
                 "t2": np.array([b for _, _, b in meta]), "dw_meas": dw, "dw_pred": dw_pred,
                 "dw_loss": dw_loss, "w_mean": R[:, 6], "p_mean": p_mean, "torque_mean": torque_mean},
        window_s=float(window_s), ramp_s=ramp, min_speed_rad_s=float(min_speed_rad_s),
        w_max_rad_s=w_max, torque_max_Nm=m_max,
        p_range_Pa=(float(np.min(p_mean)), float(np.max(p_mean))), sources=sources,
    )
