"""What ``rig run`` shows while it runs: a live status line on a terminal, one line per step elsewhere.

:class:`RunConsole` is the ``progress`` callback of :func:`rig.run.run_cyclogram`
(called every 500 ticks with the run time, the step's name, the tick's
measurements and the run's counters):

* on a terminal (rich): one status line, redrawn in place -- step, run time,
  the stand's key signals (speeds in rpm, pressures in bar), late and skipped
  ticks, and, during a safe stop, the flywheels' speeds against the safe speed
  with the time the coast-down will still take at the rate seen so far;
* elsewhere (CI, a pipe, a log file): one line when a step starts, and during a
  safe stop one line every :data:`SAFE_STOP_EVERY_S` of wall time.

It never prints from the tick: the loop calls it every 500 ticks, and what it
prints is bounded (a run of N steps prints N lines, plus the safe stop's).
The key signals are the first of :data:`KEY_SIGNALS` the stand measures.
"""
from __future__ import annotations

import math
import sys
import time
from typing import Any, TextIO

#: signals shown on the status line when the stand measures them (name, unit shown, factor from SI)
KEY_SIGNALS = (("em/speed", "rpm", 30 / math.pi), ("kes1/speed", "rpm", 30 / math.pi),
               ("kes/speed", "rpm", 30 / math.pi), ("hst/pressure", "bar", 1e-5),
               ("drive/torque", "N·m", 1.0))
#: a safe stop's progress line, when not on a terminal, at most this often [s of wall time]
SAFE_STOP_EVERY_S = 10.0
SAFE_PREFIX = "safe stop: "


class RunConsole:
    """The ``progress`` callback of a wall-clock run (see the module docstring).

    Args:
        stream: Where to write (default stderr).
        live: Redraw one status line (rich) instead of printing lines; default: whether ``stream`` is a
            terminal.
        safe_speed_rpm: The safe flywheel speed, for the safe stop's estimate.
    """

    def __init__(self, stream: TextIO | None = None, live: bool | None = None, safe_speed_rpm: float = 100.0):
        self.stream = stream or sys.stderr
        self.live = self.stream.isatty() if live is None else live
        self.safe_speed_rpm = float(safe_speed_rpm)
        self._label = None
        self._next_safe = 0.0
        self._safe_first: tuple[float, float] | None = None
        self._status = None
        if self.live:
            from rich.console import Console
            from rich.live import Live

            self._status = Live("", console=Console(file=self.stream), refresh_per_second=4, transient=True)
            self._status.start()

    def __call__(self, t: float, label: str, m: Any = None, res: Any = None) -> None:
        safe = label.startswith(SAFE_PREFIX)
        if self._status is not None:
            self._status.update(self._line(t, label, m, res) + (self._eta(t, label) if safe else ""))
            return
        if safe:
            now = time.monotonic()
            if now >= self._next_safe:
                self._next_safe = now + SAFE_STOP_EVERY_S
                print(f"{t:8.1f} s  {label}{self._eta(t, label)}", file=self.stream, flush=True)
        elif label != self._label:
            print(f"{t:8.1f} s  step {label}", file=self.stream, flush=True)
        self._label = label

    def close(self) -> None:
        """End the status line (the terminal keeps what was printed after it)."""
        if self._status is not None:
            self._status.stop()
            self._status = None

    def _line(self, t: float, label: str, m: Any, res: Any) -> str:
        parts = [f"{label:<20.20}", f"t {t:7.1f} s"]
        if m is not None:
            index = m.table.index
            for name, unit, factor in KEY_SIGNALS:
                if name in index:
                    v = m.table.values[index[name]] * factor
                    parts.append(f"{name} {v:7.1f} {unit}")
        if res is not None:
            parts.append(f"late {res.late_ticks}")
        return " | ".join(parts)

    def _eta(self, t: float, label: str) -> str:
        """"; about N min to the safe speed" from the fastest flywheel's fall since the stop began."""
        rpm = _fastest_rpm(label)
        if rpm is None:
            return ""
        if self._safe_first is None:
            self._safe_first = (t, rpm)
        t0, rpm0 = self._safe_first
        rate = (rpm0 - rpm) / (t - t0) if t > t0 else 0.0
        if rpm <= self.safe_speed_rpm:
            return ""
        if rate <= 0:
            left = "time unknown"
        else:
            left = f"about {(rpm - self.safe_speed_rpm) / rate / 60:.0f} min"
        return (f" -> {self.safe_speed_rpm:.0f} rpm, {left}; Ctrl-C leaves the stand in its safe state")


def _fastest_rpm(label: str) -> float | None:
    """The largest "NNN rpm" figure in a safe-stop label ("safe stop: kes1/speed 870 rpm, em/speed 12 rpm")."""
    best = None
    for chunk in label[len(SAFE_PREFIX):].split(","):
        words = chunk.split()
        if len(words) >= 3 and words[-1] == "rpm":
            try:
                v = float(words[-2])
            except ValueError:
                continue
            best = v if best is None else max(best, v)
    return best


def steps_and_exit(res) -> int:
    """Print how each step ended; exit code 0, or 1 when a step failed or the run tripped."""
    for s in res.steps_done:
        print(f"  {s['name']:<16} {s['t_start']:8.3f} .. {s['t_end']:8.3f} s  ({s['end']})")
    return 0 if res.ok else 1
