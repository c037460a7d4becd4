"""``rig characterise kes``: the KES loss law measured on the KES stand (seed 000, Eq. 6, Fig. 3).

The stand's logs (``rig.mcap_log.read_log``) have the columns ``kes/speed`` [rad/s],
``kes/shaft_torque`` [N·m, + accelerates the rotor], ``brake/torque`` [N·m] and
``kes/housing_pressure`` [Pa], and the commands ``drive/torque_setpoint``,
``brake/torque_setpoint``, ``vacuum/pressure_setpoint``.  A log is cut into segments at
every command change and every phase (``step_start`` event); :func:`stands.kes.fit.fit_kes_losses`
fits, in integral form::

    J dw/dt = M_shaft - M_brake - (a + b w + (c_vac + c_gas p / p_ref) w^2)

:func:`write_kes_parameters` writes the result in the format the bus model loads
(``kes.losses_file`` of a vehicle config, ``models/bus_params.py``): the bus keys
``loss_torque_constant_Nm``, ``loss_torque_viscous_Nms``, ``loss_torque_windage_Nms2`` with
``c = c_vac + c_gas p / p_ref`` at the operating housing pressure, the fitted inertia, and a
``fit:`` provenance section.

Exit codes of :func:`main`: 0 ok; 2 bad input (a missing or unreadable log, a missing
column, data that cannot identify a coefficient); 1 the fit's residual exceeds the limit
(``--max-residual-share``, default 0.10 of the loss effect) or a loss coefficient comes out
negative beyond its noise.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from foundation.errors import CheckFailed, ConfigError
from stands.kes.fit import COEFFICIENTS, KesFit, KesFitError, Segment, fit_kes_losses

__all__ = ["MEASUREMENTS", "COMMANDS", "segments_from_log", "load_segments", "fit_kes_losses", "KesFit",
           "KesFitError", "Segment", "write_kes_parameters", "add_characterise_target",
           "run_characterise_command", "DEFAULT_MAX_RESIDUAL_SHARE"]

RPM = math.pi / 30.0
#: measured columns a KES stand log must have
MEASUREMENTS = ("kes/speed", "kes/shaft_torque", "brake/torque", "kes/housing_pressure")
#: command columns; a change of any of them starts a new segment (optional in a log)
COMMANDS = ("drive/torque_setpoint", "brake/torque_setpoint", "vacuum/pressure_setpoint")
#: default limit of the residual RMS as a share of the RMS loss-caused speed change
DEFAULT_MAX_RESIDUAL_SHARE = 0.10
_BUS_KEYS = ("loss_torque_constant_Nm", "loss_torque_viscous_Nms", "loss_torque_windage_Nms2")


# ----------------------------------------------------------------------------- logs -> segments
def _on(t_base: np.ndarray, t: np.ndarray, v: np.ndarray, *, hold: bool) -> np.ndarray:
    if t.shape == t_base.shape and np.array_equal(t, t_base):
        return np.asarray(v, dtype=float)
    if hold:   # a command: the last value set (zero-order hold)
        i = np.clip(np.searchsorted(t, t_base, side="right") - 1, 0, len(t) - 1)
        return np.asarray(v, dtype=float)[i]
    return np.interp(t_base, t, v)


def segments_from_log(log, *, source: str | None = None, gap_factor: float = 10.0) -> list[Segment]:
    """Cut a read log into :class:`Segment` s at command changes, phases and time gaps.

    Args:
        log: A :class:`rig.mcap_log.LogData`.
        source: Name for reports and errors (default the log's path).
        gap_factor: A time step larger than this many median steps splits too (a lost chunk).

    Raises:
        KesFitError: A measured column is missing (names the file and the column).
    """
    name = source or str(log.path)
    for col in MEASUREMENTS:
        if not log.has(col):
            raise KesFitError(f"the log has no column '{col}' (a KES stand log needs "
                              f"{', '.join(MEASUREMENTS)})", source=name, field=col,
                              hint="columns in the log: " + (", ".join(log.signal_names()) or "none"))
    t, w, _ = log.signal("kes/speed")
    t = np.asarray(t, dtype=float)
    if t.size < 3:
        raise KesFitError(f"the log has only {t.size} row(s) of kes/speed", source=name, field="kes/speed")
    cols = {}
    for col in MEASUREMENTS[1:]:
        tc, v, _ = log.signal(col)
        cols[col] = _on(t, np.asarray(tc, float), v, hold=False)
    cuts = {0, t.size}
    for col in COMMANDS:
        if log.has(col):
            tc, v, _ = log.signal(col)
            cmd = _on(t, np.asarray(tc, float), v, hold=True)
            cuts.update((np.flatnonzero(np.diff(cmd) != 0) + 1).tolist())
    dt = np.diff(t)
    med = float(np.median(dt)) if dt.size else 0.0
    if med > 0:
        cuts.update((np.flatnonzero(dt > gap_factor * med) + 1).tolist())
    phases = [(float(e["t"]), str(e.get("message", ""))) for e in log.events if e.get("kind") == "step_start"]
    for te in [p[0] for p in phases] + [float(e["t"]) for e in log.events if e.get("kind") == "run_end"]:
        cuts.add(int(np.searchsorted(t, te)))
    edges = sorted(c for c in cuts if 0 <= c <= t.size)
    segs = []
    for i0, i1 in zip(edges[:-1], edges[1:]):
        if i1 - i0 < 3:
            continue
        phase = [n for tp, n in phases if tp <= t[i0]]
        label = f"{phase[-1] if phase else 'run'} @ {t[i0]:.1f} s"
        sl = slice(i0, i1)
        segs.append(Segment(t[sl], np.asarray(w, float)[sl], cols["kes/shaft_torque"][sl],
                            cols["brake/torque"][sl], cols["kes/housing_pressure"][sl], name, label))
    return segs


def load_segments(paths: Sequence[str | Path]) -> list[Segment]:
    """Read logs and cut them into segments (:class:`KesFitError` naming a bad file)."""
    from rig.mcap_log import read_log

    segs: list[Segment] = []
    for p in paths:
        path = Path(p)
        if not path.is_file():
            raise KesFitError("log file not found", source=str(path))
        try:
            log = read_log(path)
        except Exception as exc:  # noqa: BLE001 - anything read_log cannot read is bad input
            raise KesFitError(f"cannot read the log: {exc}", source=str(path)) from None
        segs += segments_from_log(log, source=str(path))
    return segs


# ----------------------------------------------------------------------------- the parameter file
def _num(x: float) -> str:
    """A float as YAML 1.2 core (``repr`` round-trips; never nan/inf in a parameter file)."""
    if not math.isfinite(x):
        return ".nan" if math.isnan(x) else (".inf" if x > 0 else "-.inf")
    return repr(float(x))


def _str(s: Any) -> str:
    return json.dumps(str(s), ensure_ascii=False)


def write_kes_parameters(fit: KesFit, path: str | Path, *, housing_pressure_Pa: float,
                         sources: Sequence[str | Path]) -> Path:
    """Write a KES loss parameter file the bus model loads (``kes.losses_file``).

    Args:
        fit: The fit.
        path: The YAML file to write (parents created).
        housing_pressure_Pa: Operating housing pressure of the bus's KES [Pa]: the file's
            windage is ``c = c_vac + c_gas p / p_ref`` there.
        sources: The logs the fit came from (their sha256 go into ``fit.sources``).

    Returns:
        The path written.

    Raises:
        CheckFailed: A bus coefficient is negative by more than 3 standard errors (a value
            within noise of zero is written as 0 and noted).
        KesFitError: A source file does not exist, or the pressure is not finite and >= 0.
    """
    from foundation.config_loader import sha256_file

    p_op = float(housing_pressure_Pa)
    if not (math.isfinite(p_op) and p_op >= 0):
        raise KesFitError(f"the housing pressure must be >= 0 Pa, got {housing_pressure_Pa!r}",
                          field="housing_pressure_Pa")
    src = []
    for s in sources:
        if not Path(s).is_file():
            raise KesFitError("source log not found", source=str(s))
        src.append((str(s), sha256_file(s)))
    vals = dict(zip(_BUS_KEYS, fit.bus_coefficients(p_op)))
    errs = dict(zip(_BUS_KEYS, (fit.std_errors["a"], fit.std_errors["b"], fit.windage_std_error(p_op))))
    clipped = []
    for k in _BUS_KEYS:
        if vals[k] < 0:
            if vals[k] < -3 * errs[k]:
                raise CheckFailed(f"the fitted {k} = {vals[k]:.4g} is negative by more than 3 standard errors "
                                  f"({errs[k]:.3g}): the loss law does not describe these data")
            clipped.append(k)
            vals[k] = 0.0
    se = fit.std_errors
    now = datetime.now(timezone.utc).isoformat(timespec="seconds")
    L = [
        "# KES loss parameters measured on the KES stand (rig characterise kes).",
        "# Use them in a vehicle config:  kes: {losses_file: <this file>}  (relative to the vehicle file);",
        "# the three loss keys (and inertia_kgm2, if present) replace the vehicle's values.",
        "#   M_loss(w) = a + b w + c w^2 [N·m], w [rad/s]; eta_KES = |M| / (|M| + M_loss)  (seed 000, Eq. 6, Fig. 3)",
        f"#   c = c_vac + c_gas p / p_ref at the operating housing pressure p = {p_op:g} Pa, p_ref = {fit.p_ref:g} Pa",
        "kes:",
        f"  loss_torque_constant_Nm: {_num(vals[_BUS_KEYS[0]])}    # a, +- {errs[_BUS_KEYS[0]]:.3g} N·m (1 sigma)",
        f"  loss_torque_viscous_Nms: {_num(vals[_BUS_KEYS[1]])}    # b, +- {errs[_BUS_KEYS[1]]:.3g} N·m·s",
        f"  loss_torque_windage_Nms2: {_num(vals[_BUS_KEYS[2]])}    # c at {p_op:g} Pa, "
        f"+- {errs[_BUS_KEYS[2]]:.3g} N·m·s^2",
    ]
    if fit.J_fitted:
        L.append(f"  inertia_kgm2: {_num(fit.J)}    # J fitted from the torque steps, +- {se['J']:.3g} kg·m^2")
    L += [
        "# provenance of the fit (not read by the bus model beyond being a mapping)",
        "fit:",
        f"  date_utc: {_str(now)}",
        "  method: \"linear least squares in integral form over windows: J dw = Int (M_shaft - M_brake) dt"
        " - Int M_loss(w, p) dt\"",
        "  law: \"M_loss(w, p) = a + b w + (c_vac + c_gas p / p_ref) w^2\"",
        f"  housing_pressure_Pa: {_num(p_op)}    # operating pressure the kes: values are for",
        f"  pressure_ref_Pa: {_num(fit.p_ref)}",
        "  coefficients:    # value and 1-sigma standard error (residual variance x (A^T A)^-1)",
    ]
    for name, unit, desc in COEFFICIENTS:
        key = {"a": "loss_torque_constant_Nm", "b": "loss_torque_viscous_Nms", "c_vac": "windage_vacuum_Nms2",
               "c_gas": "windage_gas_per_p_ref_Nms2", "J": "inertia_kgm2"}[name]
        if name == "J" and not fit.J_fitted:
            L.append(f"    {key}: {{value: {_num(fit.J)}, given: true}}")
            continue
        L.append(f"    {key}: {{value: {_num(getattr(fit, name))}, std_error: {_num(se[name])}}}    # {desc}")
    L += [
        "  residuals:",
        f"    rms_rad_s: {_num(fit.residual_rms_rad_s)}    # RMS of measured - predicted speed change per window",
        f"    share_of_speed_change: {_num(fit.residual_share)}",
        f"    share_of_loss_effect: {_num(fit.loss_residual_share)}",
        f"  condition_number: {_num(fit.condition_number)}    # of the column-scaled design matrix",
        f"  windows: {fit.n_windows}",
        f"  driven_windows: {fit.n_driven_windows}",
        f"  segments: {fit.n_segments}",
        f"  window_s: {_num(fit.window_s)}",
        f"  housing_pressure_range_Pa: [{_num(fit.p_range_Pa[0])}, {_num(fit.p_range_Pa[1])}]",
        f"  max_speed_rad_s: {_num(fit.w_max_rad_s)}",
    ]
    if clipped:
        L.append("  clipped_to_zero: [" + ", ".join(clipped) + "]    # negative within 3 sigma of zero")
    L.append("  sources:" + ("" if src else " []"))
    for s, h in src:
        L.append(f"    - {{path: {_str(s)}, sha256: {_str(h)}}}")
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(L) + "\n", encoding="utf-8")
    return out


# ----------------------------------------------------------------------------- report and plots
def report_dict(fit: KesFit, housing_pressure_Pa: float, *, n_max_rpm: float = 8000.0,
                torque_max_Nm: float | None = None) -> dict[str, Any]:
    """The fit as JSON types, with the eta_KES map at ``housing_pressure_Pa``."""
    w, m, eta = fit.eta_map(housing_pressure_Pa, n_max_rpm=n_max_rpm, torque_max_Nm=torque_max_Nm,
                            n_speed=17, n_torque=11)
    d = fit.to_dict()
    a, b, c = fit.bus_coefficients(housing_pressure_Pa)
    d["bus"] = {"housing_pressure_Pa": housing_pressure_Pa, "loss_torque_constant_Nm": a,
                "loss_torque_viscous_Nms": b, "loss_torque_windage_Nms2": c}
    d["eta_map"] = {"housing_pressure_Pa": housing_pressure_Pa, "speed_rpm": (w / RPM).tolist(),
                    "torque_Nm": m.tolist(), "eta": eta.tolist()}
    return d


def print_table(fit: KesFit, housing_pressure_Pa: float, limit: float, file=None) -> None:
    from rich.console import Console
    from rich.table import Table

    con = Console(file=file or sys.stdout, highlight=False)
    tab = Table(title="KES loss law  J dw/dt = M_shaft - M_brake - (a + b w + (c_vac + c_gas p/p_ref) w^2)")
    for col in ("coefficient", "value", "± std error", "rel.", "unit"):
        tab.add_column(col, justify="left" if col in ("coefficient", "unit") else "right")
    for name, unit, desc in COEFFICIENTS:
        v = getattr(fit, name)
        if name == "J" and not fit.J_fitted:
            tab.add_row("J (given)", f"{v:.6g}", "-", "-", unit)
            continue
        e = fit.std_errors[name]
        tab.add_row(name, f"{v:.6g}", f"{e:.3g}", f"{e / abs(v):.2%}" if v else "-", unit)
    con.print(tab)
    a, b, c = fit.bus_coefficients(housing_pressure_Pa)
    con.print(f"bus model at p = {housing_pressure_Pa:g} Pa (p_ref {fit.p_ref:g} Pa): a = {a:.6g} N·m, "
              f"b = {b:.6g} N·m·s, c = {c:.6g} N·m·s²")
    verdict = "ok" if fit.loss_residual_share <= limit else f"EXCEEDS the limit {limit:g}"
    con.print(f"residual: RMS {fit.residual_rms_rad_s:.4g} rad/s per window = {fit.residual_share:.3%} of the "
              f"speed change, {fit.loss_residual_share:.3%} of the loss effect ({verdict})")
    con.print(f"{fit.n_windows} windows ({fit.n_driven_windows} driven) of >= {fit.window_s:g} s from "
              f"{fit.n_segments} segments; condition number {fit.condition_number:.3g}; housing pressure "
              f"{fit.p_range_Pa[0]:.4g}..{fit.p_range_Pa[1]:.4g} Pa")
    w, m, eta = fit.eta_map(housing_pressure_Pa, n_speed=5, n_torque=6)
    et = Table(title=f"eta_KES(n, M) at {housing_pressure_Pa:g} Pa")
    et.add_column("n [rpm]", justify="right")
    for mj in m[1:]:
        et.add_column(f"{mj:.4g} N·m", justify="right")
    for wi, row in zip(w, eta):
        et.add_row(f"{wi / RPM:.0f}", *(f"{e:.4f}" for e in row[1:]))
    con.print(et)


def _simulate(fit: KesFit, seg: Segment) -> np.ndarray:
    """The fitted law integrated (RK4, inputs held per sample, at most ~2000 steps) from the first speed.

    Returns ``(t, w)``.
    """
    k_step = max(1, len(seg.t) // 2000)
    t = seg.t[::k_step]
    w = np.empty_like(t)
    w[0] = seg.w[0]
    m, c = seg.applied[::k_step], fit.windage(seg.p[::k_step])
    for k in range(len(w) - 1):
        h = t[k + 1] - t[k]
        f = lambda x: (m[k] - (fit.a + fit.b * x + c[k] * x * x) * (x > 0)) / fit.J  # noqa: E731
        k1 = f(w[k]); k2 = f(w[k] + 0.5 * h * k1); k3 = f(w[k] + 0.5 * h * k2); k4 = f(w[k] + h * k3)
        w[k + 1] = w[k] + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return t, w


def write_plots(fit: KesFit, segments: Sequence[Segment], out_dir: str | Path, housing_pressure_Pa: float,
                *, n_max_rpm: float = 8000.0, max_curves: int = 24) -> list[Path]:
    """PNGs: measured vs fitted spin-downs (and the window residuals); the eta_KES contour map."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    used = sorted(set(fit.windows["segment"].tolist()))
    spins = [segments[k] for k in used if abs(float(np.mean(segments[k].applied))) < 2.0][:max_curves]
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(9, 8), height_ratios=[3, 2])
    for i, seg in enumerate(spins):
        t = seg.t - seg.t[0]
        ax.plot(t, seg.w / RPM, color="0.6", lw=1.0, label="measured" if i == 0 else None)
        ts, ws = _simulate(fit, seg)
        ax.plot(ts - seg.t[0], ws / RPM, "--", color=f"C{i % 10}", lw=1.0,
                label="fitted law" if i == 0 else None)
    ax.set(xlabel="time in segment [s]", ylabel="rotor speed [rpm]",
           title=f"KES spin-downs: measured vs fitted ({len(spins)} segments)")
    ax.grid(alpha=0.3)
    if spins:
        ax.legend()
    win = fit.windows
    sc = ax2.scatter(win["w_mean"] / RPM, win["dw_meas"] - win["dw_pred"], c=win["p_mean"], s=8, cmap="viridis")
    fig.colorbar(sc, ax=ax2, label="housing pressure [Pa]")
    ax2.axhline(0, color="k", lw=0.5)
    ax2.set(xlabel="mean speed of the window [rpm]", ylabel="measured - predicted dw [rad/s]",
            title=f"window residuals (RMS {fit.residual_rms_rad_s:.3g} rad/s)")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    p1 = out / "kes_spin_down.png"
    fig.savefig(p1, dpi=110)
    plt.close(fig)
    w, m, eta = fit.eta_map(housing_pressure_Pa, n_max_rpm=n_max_rpm, n_speed=81, n_torque=81)
    fig, ax = plt.subplots(figsize=(8, 6))
    cs = ax.contourf(w / RPM, m[1:], eta[:, 1:].T, levels=[0, .5, .7, .8, .9, .95, .98, .99, .995, 1.0],
                     cmap="viridis")
    ax.contour(w / RPM, m[1:], eta[:, 1:].T, levels=[.9, .95, .99], colors="w", linewidths=0.7)
    fig.colorbar(cs, ax=ax, label="eta_KES = |M| / (|M| + M_loss)")
    ax.set(xlabel="rotor speed [rpm]", ylabel="applied torque |M| [N·m]",
           title=f"KES efficiency (Eq. 6, Fig. 3) at {housing_pressure_Pa:g} Pa housing pressure")
    fig.tight_layout()
    p2 = out / "kes_efficiency_map.png"
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return [p1, p2]


# ----------------------------------------------------------------------------- command line
_DESCRIPTION = ("Fit the KES loss law J dw/dt = M_shaft - M_brake - (a + b w + (c_vac + c_gas p/p_ref) w^2) "
                "to KES stand logs (spin-downs at several housing pressures, torque steps) and write the "
                "parameter file the bus model loads (kes.losses_file).")


def _add_kes_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG", help="KES stand MCAP logs")
    p.add_argument("--out", metavar="FILE", help="write the parameter file (YAML) for the bus model")
    p.add_argument("--housing-pressure-Pa", type=float, default=None, metavar="P",
                   help="operating housing pressure for the bus values and the eta map "
                        "(default: the lowest window-mean pressure measured)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--plot", metavar="DIR", help="write PNGs: spin-downs measured vs fitted, the eta map")
    p.add_argument("--inertia-kgm2", type=float, default=None, metavar="J",
                   help="known rotor inertia (default: fit it from the torque steps)")
    p.add_argument("--window-s", type=float, default=10.0, help="window length [s] (default 10)")
    p.add_argument("--ramp-s", type=float, default=None,
                   help="averaging ramp at window ends [s] (default a tenth of the window)")
    p.add_argument("--min-speed-rad-s", type=float, default=2.0,
                   help="skip windows below this speed [rad/s] (default 2)")
    p.add_argument("--p-ref-Pa", type=float, default=100.0, help="reference pressure of c_gas [Pa] (default 100)")
    p.add_argument("--max-residual-share", type=float, default=DEFAULT_MAX_RESIDUAL_SHARE,
                   help="exit 1 when the residual RMS exceeds this share of the RMS loss-caused speed "
                        f"change (default {DEFAULT_MAX_RESIDUAL_SHARE:g})")
    p.add_argument("--n-max-rpm", type=float, default=8000.0, help="top speed of the eta map [rpm] (default 8000)")
    p.add_argument("--torque-max-Nm", type=float, default=None,
                   help="top torque of the eta map [N·m] (default: the largest applied torque)")
    p.set_defaults(func=run_characterise_command)


def add_characterise_target(targets) -> argparse.ArgumentParser:
    """Add the target ``kes`` to ``rig characterise`` (the KES stand's ``characterise`` part)."""
    p = targets.add_parser("kes", help="KES (flywheel) losses and inertia", description=_DESCRIPTION)
    _add_kes_arguments(p)
    return p


def run_characterise_command(args: argparse.Namespace) -> int:
    """``rig characterise kes``: 0 ok, 1 residual over the limit (ConfigError, exit 2, for bad input)."""
    for opt in ("window_s", "max_residual_share", "p_ref_Pa", "n_max_rpm"):
        v = getattr(args, opt)
        if not (math.isfinite(v) and v > 0):
            raise ConfigError("<args>", None, "--" + opt.replace("_", "-"), f"must be a positive number, got {v!r}")
    segs = load_segments(args.logs)
    if not segs:
        raise KesFitError("no segment of 3 or more rows in the log(s)", source=", ".join(args.logs))
    fit = fit_kes_losses(segs, J=args.inertia_kgm2, p_ref=args.p_ref_Pa, window_s=args.window_s,
                         ramp_s=args.ramp_s, min_speed_rad_s=args.min_speed_rad_s)
    p_op = fit.p_range_Pa[0] if args.housing_pressure_Pa is None else args.housing_pressure_Pa
    ok = fit.loss_residual_share <= args.max_residual_share
    msg_out = sys.stderr if args.json else sys.stdout
    if args.json:
        d = report_dict(fit, p_op, n_max_rpm=args.n_max_rpm, torque_max_Nm=args.torque_max_Nm)
        d["max_residual_share"], d["ok"] = args.max_residual_share, ok
        print(json.dumps(d, indent=1, allow_nan=False, default=float))
    else:
        print_table(fit, p_op, args.max_residual_share)
    if args.plot:
        for p in write_plots(fit, segs, args.plot, p_op, n_max_rpm=args.n_max_rpm):
            print(f"wrote {p}", file=msg_out)
    if not ok:
        print(f"rig characterise kes: the residual ({fit.loss_residual_share:.3g} of the loss effect) exceeds "
              f"--max-residual-share {args.max_residual_share:g}" + ("; parameter file not written" if args.out
                                                                    else ""), file=sys.stderr)
        return 1
    if args.out:
        write_kes_parameters(fit, args.out, housing_pressure_Pa=p_op, sources=args.logs)
        print(f"wrote {args.out}", file=msg_out)
    return 0
