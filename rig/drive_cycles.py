"""Vehicle drive cycles: speed traces from CSV files and trapezoid definitions.

A drive cycle is a vehicle speed over time.  The rig uses them as the
driver's demand for the supervisory control law and for the
energy-recovery sweep (seed 000, Fig. 5).  Two file forms, chosen by suffix:

* ``.csv`` -- a measured or published trace.  ``#`` lines are comments
  (``# name: ...`` and ``# source: ...`` comment lines set the cycle's name
  and source); the first other line is the header.  Columns carry their
  unit in the name: ``time_s`` and exactly one of ``speed_kmh``,
  ``speed_mps`` or ``speed_mph``; other columns are ignored::

      # name: udds
      time_s,speed_kmh
      0,0
      1,0

* ``.yaml`` / ``.yml`` -- a cycle built of trapezoids (accelerate from rest,
  cruise, brake to rest, stand), the way the UITP SORT bus cycles are
  defined::

      drive_cycle: sort2_like
      source: "..."
      initial_stop_s: 0
      repeat: 1
      trapezoids:
        - {target_speed_kmh: 20, distance_m: 100, accel_mps2: 1.0, decel_mps2: 0.8, stop_s: 20}

Everything past this module is SI: time [s], speed [m/s], acceleration
[m/s^2], distance [m].  Errors are :class:`~foundation.errors.ConfigError` (exit
code 2) naming the file, the line and the field::

    config/drive_cycles/x.csv:14: speed_kmh: speed must be >= 0 (got -1.5)

Trapezoids
----------
:func:`trapezoid_cycle` is the simple cycle of Fig. 5a: from rest,
accelerate at ``a`` up to ``v_max``, cruise, brake at the same ``|a|`` to
rest, so that the distance covered is exactly ``distance_m``; then stand
for ``stop_s``.  If ``v_max`` cannot be reached within the distance
(``v_max^2 / a > distance``) the profile becomes a triangle with peak speed
``sqrt(a * distance)`` and ``triangular`` is set.  The distance array of a
trapezoid cycle is the exact integral of the piecewise-linear speed (not a
sum over samples), so ``distance_m[-1]`` equals the requested distance to
rounding, whatever ``dt`` is.  The corners of the profile generally fall
between samples; the sampled speed is exact at every sample.

For sampled traces (CSV, resampling) ``distance_m`` is the cumulative
trapezoidal integral of the samples, which is exact for the piecewise-linear
speed the samples describe.  Acceleration is the central difference of the
samples (one-sided at the two ends), ``numpy.gradient``.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Any

import numpy as np
import pydantic
from pydantic import BaseModel, ConfigDict, Field

from foundation.config_loader import error_from_validation, format_path, load_yaml
from foundation.errors import ConfigError

__all__ = [
    "DriveCycle",
    "TrapezoidCycle",
    "MPH_TO_KMH",
    "FIG5_DISTANCE_M",
    "FIG5_STOP_S",
    "load_drive_cycle",
    "load_csv_cycle",
    "load_trapezoid_yaml",
    "resample",
    "trapezoid_cycle",
    "cycle_from_samples",
]

#: 1 mile = 1609.344 m exactly, so 1 mph = 1.609344 km/h.
MPH_TO_KMH = 1.609344
#: Distance per cycle of the Fig. 5a sweep [m]: one urban bus-stop spacing
#: (seed 000 keeps "covered mileage over the cycle" constant; 500 m is the
#: value we chose, typical of urban bus lines, 300-600 m).
FIG5_DISTANCE_M = 500.0
#: Standstill at the end of each Fig. 5a cycle [s] (a bus-stop dwell).
FIG5_STOP_S = 20.0

_SPEED_COLUMNS = {"speed_kmh": 1.0 / 3.6, "speed_mps": 1.0, "speed_mph": MPH_TO_KMH / 3.6}
#: the fastest speed a drive cycle may ask for
MAX_SPEED_KMH = 300.0


@dataclass(frozen=True)
class DriveCycle:
    """A speed trace on a time grid, in SI units.

    Attributes:
        name: Short name (``"udds"``), from the file or the caller.
        source: Where the data came from (free text, for logs and reports).
        time_s: Sample times [s], strictly increasing, starting where the
            file starts (normally 0).
        speed_mps: Vehicle speed [m/s], >= 0.
        accel_mps2: Acceleration [m/s^2]: central differences of the speed.
        distance_m: Distance covered since the first sample [m].
    """

    name: str
    source: str
    time_s: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    distance_m: np.ndarray

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample [s]."""
        return float(self.time_s[-1] - self.time_s[0])

    @property
    def total_distance_m(self) -> float:
        """Distance over the whole cycle [m]."""
        return float(self.distance_m[-1])

    @property
    def max_speed_kmh(self) -> float:
        """Highest sampled speed [km/h]."""
        return float(self.speed_mps.max() * 3.6)

    @property
    def mean_speed_kmh(self) -> float:
        """Distance over duration, stops included [km/h]."""
        return self.total_distance_m / self.duration_s * 3.6 if self.duration_s > 0 else 0.0

    @property
    def dt_s(self) -> float | None:
        """The sample step [s] if the grid is uniform (to 1e-9 relative), else ``None``."""
        steps = np.diff(self.time_s)
        return float(steps[0]) if np.allclose(steps, steps[0], rtol=1e-9, atol=0.0) else None


@dataclass(frozen=True)
class TrapezoidCycle(DriveCycle):
    """A :class:`DriveCycle` made by :func:`trapezoid_cycle`, with its geometry.

    Attributes:
        triangular: ``True`` if ``v_max`` could not be reached within the
            distance and the profile is a triangle.
        peak_speed_mps: Highest speed of the profile [m/s] (``v_max`` or the
            triangle's peak).
        accel_time_s: Duration of the acceleration phase [s].
        cruise_time_s: Duration of the constant-speed phase [s] (0 if triangular).
        decel_time_s: Duration of the braking phase [s].
        stop_time_s: Standstill after the braking phase [s].
    """

    triangular: bool
    peak_speed_mps: float
    accel_time_s: float
    cruise_time_s: float
    decel_time_s: float
    stop_time_s: float


def cycle_from_samples(
    time_s: Any, speed_mps: Any, *, name: str = "", source: str = ""
) -> DriveCycle:
    """Build a :class:`DriveCycle` from samples (no checks beyond shape).

    Args:
        time_s: Strictly increasing sample times [s].
        speed_mps: Speeds [m/s], same length, at least 2 samples.
        name: Cycle name.
        source: Provenance text.

    Returns:
        The cycle with acceleration (central differences) and distance
        (cumulative trapezoidal integral).

    Raises:
        ValueError: Fewer than 2 samples, length mismatch, time not
            strictly increasing.
    """
    t = np.asarray(time_s, dtype=np.float64).copy()
    v = np.asarray(speed_mps, dtype=np.float64).copy()
    if t.ndim != 1 or t.shape != v.shape or t.size < 2:
        raise ValueError("time and speed must be 1-D arrays of the same length >= 2")
    if not np.all(np.diff(t) > 0):
        raise ValueError("time must be strictly increasing")
    accel = np.gradient(v, t)
    dist = np.concatenate(([0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))))
    return DriveCycle(name, source, t, v, accel, dist)


def resample(cycle: DriveCycle, dt_s: float) -> DriveCycle:
    """Linear interpolation of a cycle onto a uniform grid.

    The grid starts at the first sample and runs in steps of ``dt_s`` up to
    the last sample (the last grid point is the last sample if the duration
    is a multiple of ``dt_s``, to 1e-9 s).

    Args:
        cycle: Any cycle.
        dt_s: Step [s], > 0.

    Returns:
        A new :class:`DriveCycle` (the same name and source); acceleration
        and distance are recomputed from the resampled speed.

    Raises:
        ValueError: ``dt_s`` not positive or larger than the duration.
    """
    if not (dt_s > 0) or not math.isfinite(dt_s):
        raise ValueError(f"dt_s must be > 0 (got {dt_s!r})")
    t0, t1 = float(cycle.time_s[0]), float(cycle.time_s[-1])
    n = int(math.floor((t1 - t0) / dt_s + 1e-9))
    if n < 1:
        raise ValueError(f"dt_s = {dt_s} s is longer than the cycle ({t1 - t0} s)")
    t = t0 + np.arange(n + 1) * dt_s
    v = np.interp(t, cycle.time_s, cycle.speed_mps)
    return cycle_from_samples(t, v, name=cycle.name, source=cycle.source)


# --------------------------------------------------------------------------- trapezoids

def _phases(accel: float, decel: float, v_max: float, distance: float) -> tuple[float, ...]:
    """(v_peak, t_acc, t_cruise, t_dec, triangular) of one trapeze from rest to rest."""
    d_ramps = v_max ** 2 / (2 * accel) + v_max ** 2 / (2 * decel)
    if d_ramps <= distance:
        return v_max, v_max / accel, (distance - d_ramps) / v_max, v_max / decel, 0.0
    v_peak = math.sqrt(2 * distance * accel * decel / (accel + decel))
    return v_peak, v_peak / accel, 0.0, v_peak / decel, 1.0


def _trapeze_samples(t: np.ndarray, v_peak: float, accel: float, decel: float,
                     t_acc: float, t_cru: float, t_dec: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact speed and distance of one trapeze at times ``t`` from its start."""
    t1, t2, t3 = t_acc, t_acc + t_cru, t_acc + t_cru + t_dec
    d1 = 0.5 * accel * t_acc ** 2
    d2 = d1 + v_peak * t_cru
    d3 = d2 + v_peak * t_dec - 0.5 * decel * t_dec ** 2
    v = np.empty_like(t)
    s = np.empty_like(t)
    a = t < t1
    v[a], s[a] = accel * t[a], 0.5 * accel * t[a] ** 2
    c = (t >= t1) & (t < t2)
    v[c], s[c] = v_peak, d1 + v_peak * (t[c] - t1)
    b = (t >= t2) & (t < t3)
    tb = t[b] - t2
    v[b], s[b] = v_peak - decel * tb, d2 + v_peak * tb - 0.5 * decel * tb ** 2
    r = t >= t3
    v[r], s[r] = 0.0, d3
    return np.maximum(v, 0.0), s


def _check_positive(**values: float) -> None:
    for key, val in values.items():
        if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
            raise ValueError(f"{key} must be a finite number > 0 (got {val!r})")


def trapezoid_cycle(
    a_mps2: float,
    vmax_kmh: float,
    distance_m: float = FIG5_DISTANCE_M,
    dt_s: float = 0.1,
    stop_s: float = FIG5_STOP_S,
    *,
    decel_mps2: float | None = None,
    name: str = "",
) -> TrapezoidCycle:
    """The simple trapezoidal cycle of seed 000, Fig. 5a, at constant distance.

    From rest: accelerate at ``a_mps2`` to ``vmax_kmh``, cruise, brake at
    ``decel_mps2`` (default: the same ``|a|``) to rest, covering exactly
    ``distance_m``; then stand still for ``stop_s``.  If ``v_max`` cannot be
    reached within the distance the profile is a triangle (no cruise) with
    the peak speed that covers the distance, and ``triangular`` is ``True``.

    Args:
        a_mps2: Acceleration magnitude [m/s^2], > 0.
        vmax_kmh: Target (cruise) speed [km/h], > 0.
        distance_m: Distance from start to stop [m], > 0.
        dt_s: Sample step [s], > 0.  The grid runs from 0 to the first
            multiple of ``dt_s`` at or after the end of the standstill.
        stop_s: Standstill after braking [s], >= 0.
        decel_mps2: Braking deceleration magnitude [m/s^2]; default ``a_mps2``.
        name: Cycle name; default ``"trapezoid_a<a>_v<v>_d<d>"``.

    Returns:
        A :class:`TrapezoidCycle`; ``distance_m`` is the exact integral of
        the piecewise-linear speed, so its last value is ``distance_m``.

    Raises:
        ValueError: A parameter is not a finite positive number (``stop_s``
            may be 0).
    """
    decel = a_mps2 if decel_mps2 is None else decel_mps2
    _check_positive(a_mps2=a_mps2, vmax_kmh=vmax_kmh, distance_m=distance_m, dt_s=dt_s,
                    decel_mps2=decel)
    if not (math.isfinite(stop_s) and stop_s >= 0):
        raise ValueError(f"stop_s must be >= 0 (got {stop_s!r})")
    v_peak, t_acc, t_cru, t_dec, tri = _phases(a_mps2, decel, vmax_kmh / 3.6, distance_m)
    t_end = t_acc + t_cru + t_dec + stop_s
    n = int(math.ceil(t_end / dt_s - 1e-9))
    t = np.arange(n + 1) * dt_s
    v, s = _trapeze_samples(t, v_peak, a_mps2, decel, t_acc, t_cru, t_dec)
    s[t >= t_acc + t_cru + t_dec] = distance_m  # exact, not d3 with its rounding
    accel = np.gradient(v, t)
    label = name or f"trapezoid_a{a_mps2:g}_v{vmax_kmh:g}_d{distance_m:g}"
    source = (f"trapezoid: |a| = {a_mps2:g}/{decel:g} m/s^2, v_max = {vmax_kmh:g} km/h, "
              f"{distance_m:g} m, stop {stop_s:g} s" + (" (triangular)" if tri else ""))
    return TrapezoidCycle(label, source, t, v, accel, s, bool(tri), v_peak, t_acc, t_cru,
                          t_dec, float(stop_s))


# --------------------------------------------------------------------------- YAML form

#: the longest drive cycle [s] (a week) and the most samples one may have
MAX_CYCLE_S = 7 * 24 * 3600.0
MAX_SAMPLES = 20_000_000

class _Trapeze(BaseModel):
    # strict: ``true`` is not a speed and ``"yes"`` not a bool (integers still are floats)
    model_config = ConfigDict(extra="forbid", strict=True)
    target_speed_kmh: float = Field(gt=0, le=200, description="cruise (target) speed",
                                    json_schema_extra={"unit": "km/h"})
    distance_m: float = Field(gt=0, le=1e6, description="distance from start to stop",
                              json_schema_extra={"unit": "m"})
    accel_mps2: float = Field(gt=0, le=10, description="acceleration from rest",
                              json_schema_extra={"unit": "m/s^2"})
    decel_mps2: float | None = Field(default=None, gt=0, le=10,
                                     description="braking deceleration magnitude "
                                                 "(default: accel_mps2)",
                                     json_schema_extra={"unit": "m/s^2"})
    stop_s: float = Field(default=0.0, ge=0, le=MAX_CYCLE_S, description="standstill after braking",
                          json_schema_extra={"unit": "s"})
    allow_triangular: bool = Field(default=False, description="accept a trapeze whose "
                                   "target speed cannot be reached within its distance")
    description: str = ""


class _TrapezoidFile(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    drive_cycle: str = Field(min_length=1, description="name of the cycle")
    description: str = ""
    source: str = ""
    dt_s: float = Field(default=0.1, gt=0, le=10, description="sample step",
                        json_schema_extra={"unit": "s"})
    initial_stop_s: float = Field(default=0.0, ge=0, le=MAX_CYCLE_S, description="standstill before the "
                                  "first trapeze", json_schema_extra={"unit": "s"})
    repeat: int = Field(default=1, ge=1, le=1000, description="how often the trapezoid "
                        "sequence is driven")
    trapezoids: list[_Trapeze] = Field(min_length=1, description="the trapezes, in order")


def load_trapezoid_yaml(path: str | PathLike[str], *, dt_s: float | None = None) -> DriveCycle:
    """Build a cycle from a YAML list of trapezes (see the module docstring).

    Args:
        path: The YAML file.
        dt_s: Sample step [s]; default the file's ``dt_s`` (0.1 s if absent).

    Returns:
        The cycle: ``initial_stop_s`` standstill, then the trapezes in order,
        the sequence ``repeat`` times.  Distance is exact at the end of
        every trapeze (sum of the trapezes' distances).

    Raises:
        ConfigError: File problems, unknown or invalid keys, or a trapeze
            whose target speed cannot be reached within its distance (unless
            it says ``allow_triangular: true``), with the trapeze's line.
    """
    name = str(path)
    data, lines = load_yaml(path)
    try:
        spec = _TrapezoidFile.model_validate(data)
    except pydantic.ValidationError as exc:
        raise error_from_validation(exc, data, lines, path, _TrapezoidFile) from None
    step = spec.dt_s if dt_s is None else dt_s
    pieces = []
    for i, tz in enumerate(spec.trapezoids):
        decel = tz.decel_mps2 or tz.accel_mps2
        v = tz.target_speed_kmh / 3.6
        needed = v * v / (2 * tz.accel_mps2) + v * v / (2 * decel)
        if needed > tz.distance_m and not tz.allow_triangular:
            loc = ("trapezoids", i, "distance_m")
            raise ConfigError(
                name, lines.line(loc), format_path(loc),
                f"{tz.target_speed_kmh:g} km/h cannot be reached within {tz.distance_m:g} m "
                f"at {tz.accel_mps2:g}/{decel:g} m/s^2 (needs {needed:.1f} m)",
                "give a longer distance, a lower target speed, or 'allow_triangular: true'")
        pieces.append(tz)
    seq = pieces * spec.repeat
    total = spec.initial_stop_s + spec.repeat * sum(
        sum(_phases(tz.accel_mps2, tz.decel_mps2 or tz.accel_mps2, tz.target_speed_kmh / 3.6,
                    tz.distance_m)[1:4]) + tz.stop_s for tz in pieces)
    if total > MAX_CYCLE_S:
        raise ConfigError(name, lines.line(("repeat",) if "repeat" in data else ("trapezoids",)),
                          "repeat" if "repeat" in data else "trapezoids",
                          f"the cycle would last {total:.4g} s, more than a week ({MAX_CYCLE_S:g} s)")
    if total / step > MAX_SAMPLES:
        loc = ("dt_s",) if "dt_s" in data and dt_s is None else ()
        raise ConfigError(name, lines.line(loc), format_path(loc) or "dt_s",
                          f"{total:.4g} s at dt_s = {step:g} s would be {total / step:.3g} samples "
                          f"(at most {MAX_SAMPLES:g})")
    # Exact piecewise evaluation on one global grid.
    starts, t_cursor = [], spec.initial_stop_s
    geo = []
    for tz in seq:
        decel = tz.decel_mps2 or tz.accel_mps2
        g = _phases(tz.accel_mps2, decel, tz.target_speed_kmh / 3.6, tz.distance_m)
        geo.append((tz, decel, g))
        starts.append(t_cursor)
        t_cursor += g[1] + g[2] + g[3] + tz.stop_s
    n = int(math.ceil(t_cursor / step - 1e-9))
    t = np.arange(n + 1) * step
    v = np.zeros_like(t)
    s = np.zeros_like(t)
    d_before = 0.0
    for t0, (tz, decel, (vp, ta, tc, td, _)) in zip(starts, geo):
        m = t >= t0
        vv, ss = _trapeze_samples(t[m] - t0, vp, tz.accel_mps2, decel, ta, tc, td)
        inside = (t[m] - t0) < ta + tc + td
        v[m] = np.where(inside, vv, v[m])
        ss = np.where(inside, ss, tz.distance_m)
        s[m] = d_before + ss
        d_before += tz.distance_m
    source = spec.source or f"trapezoids from {name}"
    return DriveCycle(spec.drive_cycle, source, t, v, np.gradient(v, t), s)


# --------------------------------------------------------------------------- CSV form

def _csv_error(path: str, line: int | None, field: str, message: str, hint: str = "") -> ConfigError:
    return ConfigError(path, line, field, message, hint)


def load_csv_cycle(path: str | PathLike[str], *, name: str | None = None) -> DriveCycle:
    """Read a speed trace from CSV (see the module docstring for the format).

    Args:
        path: The CSV file.
        name: Cycle name; default the ``# name:`` comment, else the file stem.

    Returns:
        The cycle at the file's own sample times.

    Raises:
        ConfigError: Missing or unreadable file, no header, no ``time_s``
            column, no or several speed columns, a row with too few fields,
            a value that is not a finite number, time not strictly
            increasing, a negative speed, fewer than two rows.  The message
            names the file, the 1-based line and the column.
    """
    fname = str(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise _csv_error(fname, None, "", "file not found") from None
    except OSError as exc:
        raise _csv_error(fname, None, "", f"cannot read the file: {exc}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        row = raw.split(b"\n")[line - 1]
        column = raw[raw.rfind(b"\n", 0, exc.start) + 1: exc.start].count(b",")
        header = next((ln for ln in raw.decode("utf-8", "replace").splitlines()
                       if ln.strip() and not ln.strip().startswith("#")), "")
        names = [c.strip() for c in header.split(",")]
        field = names[column] if line > 1 and column < len(names) and row.strip()[:1] != b"#" else ""
        raise _csv_error(fname, line, field or "text", f"the file is not UTF-8 text (byte "
                         f"0x{raw[exc.start]:02x})") from None
    meta: dict[str, str] = {}
    header: list[str] | None = None
    header_line = 0
    t_col = v_col = -1
    v_name = ""
    times: list[float] = []
    speeds: list[float] = []
    lines_of: list[int] = []
    for lineno, row in _numbered_rows(text):
        if header is None:
            header, header_line = [c.strip() for c in row], lineno
            t_col, v_col, v_name = _columns(fname, lineno, header)
            continue
        if len(row) <= max(t_col, v_col):
            raise _csv_error(fname, lineno, "", f"expected {len(header)} fields "
                             f"({','.join(header)}), got {len(row)}")
        t_val = _number(fname, lineno, "time_s", row[t_col])
        v_val = _number(fname, lineno, v_name, row[v_col])
        if times and not t_val > times[-1]:
            raise _csv_error(fname, lineno, "time_s", f"time must increase strictly "
                             f"(got {t_val:g} s after {times[-1]:g} s on line {lines_of[-1]})")
        if v_val < 0:
            raise _csv_error(fname, lineno, v_name, f"speed must be >= 0 (got {v_val:g})")
        if v_val * _SPEED_COLUMNS[v_name] * 3.6 > MAX_SPEED_KMH:
            raise _csv_error(fname, lineno, v_name, f"speed {v_val:g} is above {MAX_SPEED_KMH:g} km/h")
        if not 0 <= t_val <= MAX_CYCLE_S:
            raise _csv_error(fname, lineno, "time_s", f"time {t_val:g} s is outside 0 .. {MAX_CYCLE_S:g} s "
                             "(a week)")
        times.append(t_val)
        speeds.append(v_val)
        lines_of.append(lineno)
    for raw in text.splitlines():
        s = raw.strip()
        if s.startswith("#") and ":" in s:
            key, _, val = s[1:].partition(":")
            if key.strip().lower() in ("name", "source") and key.strip().lower() not in meta:
                meta[key.strip().lower()] = val.strip()
    if header is None:
        raise _csv_error(fname, text.count("\n") + 1, "time_s",
                         "no header line; expected e.g. 'time_s,speed_kmh'")
    if len(times) < 2:
        raise _csv_error(fname, header_line, "time_s", f"need at least 2 data rows, got {len(times)}")
    scale = _SPEED_COLUMNS[v_name]
    return cycle_from_samples(np.array(times), np.array(speeds) * scale,
                              name=name or meta.get("name") or Path(path).stem,
                              source=meta.get("source", fname))


def _numbered_rows(text: str):
    """Yield (1-based line, fields) for every non-blank, non-comment line."""
    for lineno, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if not s or s.startswith("#"):
            continue
        yield lineno, next(csv.reader([s]))


def _columns(path: str, line: int, header: list[str]) -> tuple[int, int, str]:
    if "time_s" not in header:
        raise _csv_error(path, line, "time_s", f"missing column 'time_s' (header: {','.join(header)})",
                         "expected a header like 'time_s,speed_kmh'")
    speed = [c for c in header if c in _SPEED_COLUMNS]
    if not speed:
        raise _csv_error(path, line, "speed_kmh",
                         f"missing speed column (header: {','.join(header)}); expected one of "
                         + ", ".join(_SPEED_COLUMNS))
    if len(speed) > 1:
        raise _csv_error(path, line, speed[1], f"several speed columns ({', '.join(speed)}); "
                         "give exactly one")
    return header.index("time_s"), header.index(speed[0]), speed[0]


def _number(path: str, line: int, field: str, text: str) -> float:
    try:
        val = float(text)
    except ValueError:
        raise _csv_error(path, line, field, f"not a number: {text.strip()!r}") from None
    if not math.isfinite(val):
        raise _csv_error(path, line, field, f"not a finite number: {text.strip()!r}")
    return val


def load_drive_cycle(path: str | PathLike[str], *, dt_s: float | None = None) -> DriveCycle:
    """Load a drive cycle from a CSV trace or a trapezoid YAML file.

    Args:
        path: ``.csv``, ``.yaml`` or ``.yml`` file.
        dt_s: Resample to this uniform step [s] (linear interpolation); for
            YAML, the sample step.  ``None``: the CSV's own samples, the
            YAML's ``dt_s``.

    Returns:
        The cycle.

    Raises:
        ConfigError: Unknown suffix, or any problem in the file.
    """
    suffix = Path(path).suffix.lower()
    if suffix in (".yaml", ".yml"):
        return load_trapezoid_yaml(path, dt_s=dt_s)
    if suffix != ".csv":
        raise ConfigError(str(path), None, "", f"unknown drive-cycle file type '{suffix}'; "
                          "expected .csv or .yaml")
    cycle = load_csv_cycle(path)
    if dt_s is None:
        return cycle
    try:
        return resample(cycle, dt_s)
    except ValueError as exc:
        raise ConfigError(str(path), None, "dt_s", str(exc)) from None
