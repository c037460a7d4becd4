"""Review of a run log: the JSON summary of ``rig review --json`` and its text form.

:func:`review_summary` reduces a :class:`rig.mcap_log.LogData` (also one read from
a truncated file) to plain JSON types: duration and tick rate, phases from the
cyclogram's ``step_start`` events (each with its own signal statistics and
energy balance), per-signal statistics, the energy balance, loop timing,
events, provenance and run metadata. :func:`format_summary` turns that dict
into a compact text report for people.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from rig.bus_hil_review import bus_hil_comparison, format_comparison
from rig.mcap_log import ChannelData, LogData

__all__ = ["review_summary", "format_summary"]

_ENERGY_KINDS = ("input", "stored", "dissipated")
#: channels whose signals get per-phase statistics (only these, to keep the JSON small)
_PHASE_TOPICS = ("/measurements", "/model/simplified")
#: signals whose final value per phase the text report shows
_PHASE_FINALS = ("em/speed", "kes1/speed", "hst/pressure", "vehicle/speed", "kes/speed")   # stand, bus
#: a row within this time of a phase boundary counts as on it [s] (event and row times of one tick
#: are computed separately and may differ by rounding)
_T_TOL = 1e-9
#: SI unit -> (engineering unit, scale, offset) also shown in the text report
_ENGINEERING = {
    "rad/s": ("rpm", 60.0 / (2.0 * math.pi), 0.0),
    "Pa": ("bar", 1e-5, 0.0),
    "K": ("degC", 1.0, -273.15),
    "m/s": ("km/h", 3.6, 0.0),
    "m^3/s": ("L/min", 6e4, 0.0),
}
#: signal name -> (engineering unit, scale, offset) where the unit's default does not fit the quantity
_ENGINEERING_BY_NAME = {
    "kes/vibration": ("mm/s", 1e3, 0.0),          # an rms vibration velocity, not a vehicle's speed
    "kes/housing_pressure": ("mbar", 1e-2, 0.0),  # a vacuum
}


def _eng_unit(name: str, unit: str) -> tuple[str, float, float] | None:
    """How a signal is also shown in the text report (None: SI only)."""
    return _ENGINEERING_BY_NAME.get(name) or _ENGINEERING.get(unit)


def _num(x: Any) -> float | None:
    """A plain float, or None for NaN/inf/missing."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


class _Scratch:
    """A reusable buffer for one column at a time.

    A column of a row-major channel is a strided view: copying it into a contiguous buffer once and
    reducing that is several times faster than reducing the strided view (each pass over it reads every
    row of the channel), and reusing one buffer spares the page faults of a fresh one per column. The
    numbers are the same either way: numpy sums a strided column in the order of its contiguous copy.
    """

    MIN_ROWS = 4096

    def __init__(self) -> None:
        self.buf = np.empty(0)

    def contiguous(self, values: np.ndarray) -> np.ndarray:
        """``values`` itself if contiguous (or short, or not float64), else its copy in the buffer."""
        if values.flags.c_contiguous or values.shape[0] < self.MIN_ROWS or values.dtype != np.float64:
            return values
        if self.buf.shape[0] < values.shape[0]:
            self.buf = np.empty(values.shape[0])
        out = self.buf[:values.shape[0]]
        np.copyto(out, values)
        return out


def _extremes(values: np.ndarray, scratch: _Scratch | None = None) -> tuple[Any, Any, Any] | None:
    """(min, max, mean) over the finite values, None if there are none.

    Without a mask when every value is finite (a finite sum says so: a NaN or an infinity makes it NaN
    or infinite); the numbers are those of the finite values' copy either way.
    """
    n = values.shape[0]
    if n == 0:
        return None
    if values.dtype == np.float64:  # (what read_log gives; other dtypes sum and average differently)
        if scratch is not None:
            values = scratch.contiguous(values)
        total = values.sum()
        if math.isfinite(total):
            return values.min(), values.max(), total / n
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return None
    return finite.min(), finite.max(), finite.mean()


def _stats(values: np.ndarray, scratch: _Scratch | None = None) -> dict[str, float | None]:
    ext = _extremes(values, scratch)
    if ext is None:
        return {"min": None, "max": None, "mean": None, "final": None}
    final = values[-1]
    if not math.isfinite(final):
        final = values[np.isfinite(values)][-1]
    return {"min": _num(ext[0]), "max": _num(ext[1]), "mean": _num(ext[2]), "final": _num(final)}


def _phase_stats(values: np.ndarray, scratch: _Scratch | None = None) -> dict[str, float | None]:
    """min/max/mean over the finite values; initial/final are the first/last row (None if not finite)."""
    ext = _extremes(values, scratch)
    if ext is None:
        extremes: dict[str, float | None] = {"min": None, "max": None, "mean": None}
    else:
        extremes = {"min": _num(ext[0]), "max": _num(ext[1]), "mean": _num(ext[2])}
    return {**extremes, "initial": _num(values[0]), "final": _num(values[-1])}


def _first_last(values: np.ndarray) -> tuple[float, float] | None:
    if values.size and math.isfinite(values[0]) and math.isfinite(values[-1]):
        return float(values[0]), float(values[-1])
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return None
    return float(finite[0]), float(finite[-1])


def _energy_field(name: str) -> tuple[str, str] | None:
    """``"energy/input/em"`` -> ``("input", "em")``; None for other names."""
    parts = name.split("/", 2)
    if len(parts) == 3 and parts[0] == "energy" and parts[1] in _ENERGY_KINDS and parts[2]:
        return parts[1], parts[2]
    return None


def _energy_channel(log: LogData) -> ChannelData | None:
    """The channel with the most energy fields, or None if no channel has any."""
    counts = {topic: sum(_energy_field(s) is not None for s in ch.signals) for topic, ch in log.channels.items()}
    if not counts or max(counts.values()) == 0:
        return None
    return log.channels[max(counts, key=counts.__getitem__)]


def _energy(ch: ChannelData, rows: slice | np.ndarray = slice(None)) -> dict[str, Any]:
    """Energy balance over ``rows`` of an energy channel: each field's last minus first finite value [J]."""
    out: dict[str, Any] = {kind: {} for kind in _ENERGY_KINDS}
    for name in ch.signals:
        field = _energy_field(name)
        if field is not None:
            fl = _first_last(ch[name][rows])
            out[field[0]][field[1]] = None if fl is None else _num(fl[1] - fl[0])
    totals = {kind: float(sum(v for v in out[kind].values() if v is not None)) for kind in _ENERGY_KINDS}
    out["total_input_J"] = totals["input"]
    out["total_stored_change_J"] = totals["stored"]
    out["total_dissipated_J"] = totals["dissipated"]
    residual = totals["input"] - totals["stored"] - totals["dissipated"]
    # relative to the largest term of the balance: the input for a whole run,
    # but a phase with the EM off (regime B) has no input, only a stored
    # energy given up and dissipated
    scale = max(abs(totals["input"]), abs(totals["stored"]), abs(totals["dissipated"]), 1e-12)
    out["residual_fraction"] = _num(abs(residual) / scale)
    return out


def _timing(log: LogData, scratch: _Scratch | None = None) -> dict[str, Any]:
    clock = log.metadata.get("run", {}).get("clock", "unknown")
    for ch in log.channels.values():
        if "timing/lateness_us" in ch.signals and "timing/late" in ch.signals:
            late = ch["timing/late"]
            lateness = ch["timing/lateness_us"]
            copied = scratch.contiguous(lateness) if scratch is not None else lateness
            if copied is not lateness and math.isfinite(copied.sum()):
                lateness = copied          # a copy of only finite values: partitioned in place below
            else:
                lateness = lateness[np.isfinite(lateness)]
            mx = _num(lateness.max()) if lateness.size else 0.0
            pct = (np.percentile(lateness, [50.0, 99.0], overwrite_input=True) if lateness.size else [0.0, 0.0])
            return {"clock": clock, "ticks": len(ch), "late_ticks": int(np.count_nonzero(late > 0.5)),
                    "lateness_us": {"p50": _num(pct[0]), "p99": _num(pct[1]), "max": mx}}
    return {"clock": clock, "ticks": 0, "late_ticks": 0, "lateness_us": {"p50": 0.0, "p99": 0.0, "max": 0.0}}


def _rows(t: np.ndarray, t0: float, t1: float) -> slice | np.ndarray:
    """The rows with ``t0 <= t <= t1`` (within :data:`_T_TOL`), as a slice if ``t`` is sorted."""
    if t.size < 2 or bool(np.all(t[1:] >= t[:-1])):
        i0 = int(np.searchsorted(t, t0 - _T_TOL, side="left"))
        i1 = int(np.searchsorted(t, t1 + _T_TOL, side="right"))
        return slice(i0, max(i0, i1))
    return np.flatnonzero((t >= t0 - _T_TOL) & (t <= t1 + _T_TOL))


def _phase_details(log: LogData, energy_ch: ChannelData | None, t0: float, t1: float,
                   scratch: _Scratch | None = None) -> dict[str, Any]:
    """``signals`` (and ``energy`` if the log has energy fields) of the phase ``[t0, t1]``."""
    signals: dict[str, dict[str, float | None]] = {}
    for topic in _PHASE_TOPICS:
        ch = log.channels.get(topic)
        if ch is None:
            continue
        rows = _rows(ch.t, t0, t1)
        if ch.t[rows].size == 0:
            continue
        block = ch.values[rows]
        for k, name in enumerate(ch.signals):
            if name not in signals:
                signals[name] = _phase_stats(block[:, k], scratch)
    out: dict[str, Any] = {"signals": signals}
    if energy_ch is not None:
        rows = _rows(energy_ch.t, t0, t1)
        out["energy"] = _energy(energy_ch, rows) if energy_ch.t[rows].size else None
    return out


def _phases(log: LogData, t_last: float | None, energy_ch: ChannelData | None,
            scratch: _Scratch | None = None) -> list[dict[str, Any]]:
    starts = [e for e in log.events if e["kind"] == "step_start"]
    ends = [e["t"] for e in log.events if e["kind"] == "run_end"]
    phases = []
    for i, ev in enumerate(starts):
        t0 = float(ev["t"])
        candidates = [float(starts[i + 1]["t"])] if i + 1 < len(starts) else []
        candidates += [t for t in ends if t >= t0]
        if candidates:
            t1 = min(candidates)
        else:
            t1 = max(t0, t_last) if t_last is not None else t0
        phase: dict[str, Any] = {"name": ev["message"], "t_start": t0, "t_end": t1, "duration_s": t1 - t0}
        index = ev.get("values", {}).get("index")
        if index is not None and math.isfinite(index):
            phase["index"] = int(index)
        phase.update(_phase_details(log, energy_ch, t0, t1, scratch))
        phases.append(phase)
    return phases


def review_summary(log: LogData) -> dict[str, Any]:
    """Summarise a log as plain JSON data (the output of ``rig review --json``).

    Args:
        log: A log read with :func:`rig.mcap_log.read_log`.

    Returns:
        A dict with the keys ``duration_s``, ``dt_s``, ``ticks``, ``truncated``, ``phases``, ``signals``,
        ``energy`` (None without energy fields), ``timing``, ``events``, ``provenance``, ``run`` (and ``log``,
        the file name). Numbers are plain floats/ints; missing or non-finite numbers are None.

        Each phase is ``{name, t_start, t_end, duration_s, [index], signals, [energy]}``. Its ``signals``
        hold ``{min, max, mean, initial, final}`` of every signal of ``/measurements`` and
        ``/model/simplified`` over the rows with ``t_start <= t <= t_end`` (boundary rows belong to both
        neighbouring phases; min/max/mean over the finite values, initial/final the first/last row);
        ``{}`` if the phase has no rows. ``energy`` (only if the log has energy fields) is the energy
        balance of the top level over the phase's rows, None if it has none.

        A bus-in-the-loop log adds ``bus_in_the_loop`` (:func:`rig.bus_hil_review.bus_hil_comparison`).
    """
    scratch = _Scratch()
    nonempty = [ch for ch in log.channels.values() if len(ch)]
    if nonempty:
        t_first = min(float(ch.t[0]) for ch in nonempty)
        t_last = max(float(ch.t[-1]) for ch in nonempty)
        main = max(nonempty, key=len)
        dt = _num(np.median(np.diff(main.t), overwrite_input=True)) if len(main) > 1 else None
        duration, ticks = t_last - t_first, len(main)
    else:
        t_last, duration, dt, ticks = None, 0.0, None, 0

    signals: dict[str, dict[str, Any]] = {}
    for ch in log.channels.values():
        if ch.topic.startswith("/timing"):
            continue
        for name in ch.signals:
            if name.startswith("energy/") or name in signals:
                continue
            signals[name] = {"unit": ch.units.get(name, ""), **_stats(ch[name], scratch)}

    energy_ch = _energy_channel(log)
    events = []
    for ev in log.events:
        item: dict[str, Any] = {"t": _num(ev["t"]), "kind": ev["kind"], "message": ev["message"]}
        if ev.get("values"):
            item["values"] = {k: _num(v) for k, v in ev["values"].items()}
        events.append(item)

    summary = {
        "log": str(log.path),
        "duration_s": _num(duration),
        "dt_s": dt,
        "ticks": int(ticks),
        "truncated": bool(log.truncated),
        # a run that ended on its own writes a run_end event; a killed one does not
        "completed": any(e.get("kind") == "run_end" for e in log.events),
        "phases": _phases(log, t_last, energy_ch, scratch),
        "signals": signals,
        "energy": None if energy_ch is None else _energy(energy_ch),
        "timing": _timing(log, scratch),
        "events": events,
        "provenance": dict(log.metadata.get("provenance", {})),
        "run": dict(log.metadata.get("run", {})),
    }
    hil = bus_hil_comparison(log)
    if hil is not None:
        summary["bus_in_the_loop"] = hil
    json.dumps(summary, allow_nan=False)  # fail here, not in the caller, if anything is not plain JSON
    return summary


# --------------------------------------------------------------------------- text
def _fmt(x: Any, width: int = 11) -> str:
    if x is None:
        return "-".rjust(width)
    return f"{x:.6g}".rjust(width)


def _eng(x: float | None, unit: str, name: str = "") -> float | None:
    eng = _eng_unit(name, unit)
    if x is None or eng is None:
        return None
    _, scale, offset = eng
    return x * scale + offset


def _phase_line(phase: dict[str, Any], signals: dict[str, Any]) -> str:
    """``"energy in 1.2 kJ, em/speed 1146 rpm, ..."``: a phase's energy input and a few final values."""
    parts = []
    energy = phase.get("energy")
    if energy:
        parts.append(f"energy in {_fmt(energy['total_input_J'] / 1e3, 0)} kJ")
    for name in _PHASE_FINALS:
        final = (phase.get("signals") or {}).get(name, {}).get("final")
        if final is None:
            continue
        unit = (signals.get(name) or {}).get("unit", "")
        if _eng_unit(name, unit) is not None:
            final, unit = _eng(final, unit, name), _eng_unit(name, unit)[0]
        parts.append(f"{name} {final:.4g}{' ' + unit if unit else ''}")
    return ", ".join(parts)


def format_summary(summary: dict[str, Any], brief: bool = False) -> str:
    """Format a :func:`review_summary` dict as a compact text report.

    Args:
        summary: The dict returned by :func:`review_summary`.
        brief: Leave out the per-signal table (``rig review --brief``: phases, energy, timing, events).

    Returns:
        Multi-line plain text.
    """
    lines: list[str] = []
    if summary.get("log"):
        lines.append(f"Log {summary['log']}")
    if summary.get("truncated"):
        lines.append("WARNING: log is truncated (writer killed?): data after the last complete chunk is lost")
    if not summary.get("completed", True):
        lines.append("WARNING: the run did not finish (no run_end event): the controller was stopped or killed")
    run = summary.get("run") or {}
    if run:
        lines.append("Run: " + ", ".join(f"{k}={v}" for k, v in sorted(run.items())))
    dt = summary.get("dt_s")
    dt_text = f", dt {dt * 1e3:.4g} ms" if dt else ""
    lines.append(f"Duration {_fmt(summary.get('duration_s'), 0)} s, {summary.get('ticks', 0)} ticks{dt_text}")

    phases = summary.get("phases") or []
    if phases:
        lines.append("")
        lines.append(f"Phases ({len(phases)}):")
        for i, ph in enumerate(phases, start=1):
            dur = ph["t_end"] - ph["t_start"]
            lines.append(f"  {i:>3}  {ph['name'][:40]:<40} {ph['t_start']:>10.3f} .. {ph['t_end']:>10.3f} s"
                         f"  ({dur:.3f} s)")
            detail = _phase_line(ph, summary.get("signals") or {})
            if detail:
                lines.append(f"       {detail}")

    signals = {} if brief else summary.get("signals") or {}
    if signals:
        width = max(12, min(32, max(len(n) for n in signals)))
        lines.append("")
        lines.append(f"  {'signal':<{width}} {'unit':<7}{'min':>11} {'max':>11} {'final':>11}")
        for name, st in signals.items():
            unit = st.get("unit", "")
            cells = " ".join(_fmt(st.get(k)) for k in ("min", "max", "final"))
            lines.append(f"  {name[:width]:<{width}} {unit or '-':<7}{cells}")
            if _eng_unit(name, unit) is not None:
                eng = " ".join(_fmt(_eng(st.get(k), unit, name)) for k in ("min", "max", "final"))
                lines.append(f"  {'':<{width}} {_eng_unit(name, unit)[0]:<7}{eng}")

    energy = summary.get("energy")
    if energy:
        lines.append("")
        lines.append("Energy [kJ]:")
        for kind in _ENERGY_KINDS:
            parts = ", ".join(f"{k} {_fmt(None if v is None else v / 1e3, 0)}"
                              for k, v in energy.get(kind, {}).items())
            label = "stored change" if kind == "stored" else kind
            lines.append(f"  {label:<14} {parts or '-'}")
        lines.append(f"  totals: input {_fmt(energy['total_input_J'] / 1e3, 0)}, stored change "
                     f"{_fmt(energy['total_stored_change_J'] / 1e3, 0)}, dissipated "
                     f"{_fmt(energy['total_dissipated_J'] / 1e3, 0)}")
        res = energy.get("residual_fraction")
        lines.append(f"  balance residual: {'-' if res is None else f'{res * 100:.3g} %'} of the largest term")

    timing = summary.get("timing") or {}
    if timing and not timing.get("ticks"):
        lines.append("")
        lines.append(f"Timing: no timing channel (clock {timing.get('clock', 'unknown')})")
    elif timing:
        lines.append("")
        lat = timing.get("lateness_us", {})
        ticks = timing.get("ticks", 0)
        late = timing.get("late_ticks", 0)
        share = f" ({100.0 * late / ticks:.3g} %)" if ticks else ""
        lines.append(f"Timing: clock {timing.get('clock', 'unknown')}, {ticks} ticks, {late} late{share}; "
                     f"lateness p50 {_fmt(lat.get('p50'), 0)} us, p99 {_fmt(lat.get('p99'), 0)} us, "
                     f"max {_fmt(lat.get('max'), 0)} us")

    events = [e for e in summary.get("events") or [] if e.get("kind") not in ("step_start",)]
    if events:
        lines.append("")
        lines.append(f"Events ({len(events)}, step starts not shown):")
        for ev in events[:30]:
            vals = ev.get("values") or {}
            extra = (" [" + ", ".join(f"{k}={_fmt(v, 0)}" for k, v in vals.items()) + "]") if vals else ""
            lines.append(f"  {_fmt(ev.get('t'), 10)} s  {ev.get('kind', ''):<12} {ev.get('message', '')}{extra}")
        if len(events) > 30:
            lines.append(f"  ... {len(events) - 30} more")

    if summary.get("bus_in_the_loop"):
        lines += format_comparison(summary["bus_in_the_loop"])

    prov = summary.get("provenance") or {}
    if prov:
        lines.append("")
        keys = [k for k in ("git_revision", "git", "host", "cyclogram") if k in prov] or sorted(prov)[:4]
        lines.append("Provenance: " + ", ".join(f"{k}={prov[k]}" for k in keys))
    return "\n".join(lines) + "\n"
