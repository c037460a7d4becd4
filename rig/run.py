"""``rig run``: a cyclogram against a :class:`drivers.stand.Stand`, tick by tick.

The composition root of a run against a stand — the in-process model
(``--fast``, stepped clock), the emulator over the wire (``--stand emulated``,
wall clock) or a lab stand (``--stand lab``).  One tick::

    wait   the clock's next deadline (wall) — lateness recorded
    read   the stand's newest measurements (never blocks)
    update the cyclogram step -> commands
    check  the supervisor (rig/supervisor.py): warn, derate (caps the commands
           written), or safe stop (rig/safe_stop.py: the safe state, then the
           loop keeps reading and logging until the flywheels are below the
           safe speed)
    couple an optional per-tick coupling (the bus in the loop, rig/bus_hil.py)
           sees the measurements, may set commands, adds its own log columns
    write  the commands (CAN every tick, Modbus on change, never blocks)
    log    one row into the logger process's shared-memory ring

Step semantics are those of ``rig simulate`` (``rig/simulate.py``): ``set``
applies its targets at the step start, ``ramp`` moves them linearly, the step
ends on its ``until`` condition (evaluated by the same kernel as the stepped
loop), its duration or its timeout.

Time is the clock's: on the wall clock a tick's time is its deadline (``k dt``,
skipped deadlines included, so they are gaps in the log's ``t``) and every tick
knows the time since the previous one (``elapsed dt``): the stand's read, the
step's duration, ramp and timeout, the condition's holds and rates and the
coupling all go by it (:class:`_StepState`, ``realtime/condition_kernel.py``).
On the stepped clock every tick is one ``dt``.  ``timing/wall_s`` is the wall
time since the loop started at the start of each tick (wall clock: from its
start, so ``wall_s - t`` is the tick's lateness; stepped: measured from the
loop's start).
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from drivers.signals import A7V_ZM44_KES_SIGNALS
from drivers.stand import Stand
from realtime.clock import TIMING_SIGNALS, SteppedClock
from realtime.condition_kernel import evaluate, lower
from realtime.os_tuning import restore, tune
from realtime.wall_clock import OverrunAbort, OverrunPolicy, WallClock
from rig.cyclogram import Cyclogram, Step
from rig.log_process import ChannelSpec, LogProcess
from rig.envelope import check_envelope
from rig.run_compiled import CompiledTicks
from rig.safe_stop import SAFE_SPEED_RPM, SAFE_WAIT_MAX_S, Trip, wait_speeds
from rig.supervisor import LEVELS, Supervisor


#: GIL switch interval while the wall clock runs [s] (Python's default 5 ms):
#: measured over 1 min on the emulated rig, ticks later than 1 ms fell from
#: ~100/min to ~19/min with 0.2 ms; 0.05 ms did no better
SWITCH_INTERVAL_S = 2e-4
#: spin before each deadline with SCHED_FIFO [µs] (FIELD_NOTES: p50 lateness ~0.2 µs at 1 kHz)
SPIN_US = 200.0
#: a wall-clock log's ``run.t_axis``: ``t`` is the tick's deadline, ``k dt`` (rig/replay.py reads it)
T_AXIS_DEADLINES = "deadlines: t = k dt, a skipped deadline is a gap in t"


@dataclass
class RunResult:
    """How a run ended."""

    log_path: Path | None
    ok: bool
    reason: str
    ticks: int
    sim_time_s: float
    wall_time_s: float
    late_ticks: int = 0
    skipped_ticks: int = 0
    log_overflows: int = 0
    steps_done: list[dict] = field(default_factory=list)
    trip: Trip | None = None


class _StepState:
    """One step in progress: its targets, ramps, condition and time budget.

    Times are whole ticks of the clock's time (``k dt``; on the wall clock the
    deadlines', skipped ones included), counted from the step's start ``k0``:
    the step ends on the first tick at or past ``round(duration / dt)`` ticks
    (timeout likewise), the condition is checked after ``round(min_duration /
    dt)``, a ramp's fraction is ``(k - k0) / round(duration / dt)``, clipped
    to 1.  On the stepped clock (one tick of time per tick run) these are the
    tick counts of ``rig simulate``.
    """

    def __init__(self, step: Step, commands: dict[str, float], dt: float, columns: dict[str, int], k0: int = 0):
        self.step = step
        self.k0 = k0
        ticks = lambda s: max(0, int(round((s or 0.0) / dt)))
        self.ramp_ticks = 0
        self.ramp: dict[str, tuple[float, float]] = {}
        if step.action == "set":
            commands.update(step.targets)
        elif step.action == "ramp":
            self.ramp_ticks = max(1, ticks(step.duration_s))
            self.ramp = {n: (commands.get(n, 0.0), v) for n, v in step.targets.items()}
        if step.until is None:
            self.limit = ticks(step.duration_s)
            self.first_check = self.limit + 1
            self.cond = None
        else:
            self.limit = ticks(step.duration_s if step.duration_s is not None else step.timeout_s)
            self.first_check = min(self.limit, ticks(step.min_duration_s))
            self.cond = lower(step.until, columns, dt)

    def before_tick(self, commands: dict[str, float], k: int) -> None:
        """Commands of the coming tick, whose time is ``k`` ticks (ramps: the fraction at its end)."""
        if self.ramp:
            a = min(1.0, (k - self.k0) / self.ramp_ticks)
            for n, (v0, v1) in self.ramp.items():
                commands[n] = v0 + (v1 - v0) * a

    def finished(self, row: np.ndarray, dt: float, k: int, elapsed: int = 1) -> str | None:
        """After the tick of time ``k`` ticks (``elapsed`` ticks after the previous one) and its row:
        "condition", "duration", "timeout" or None."""
        e = k - self.k0
        c = self.cond
        if c is not None and e > self.first_check:
            if evaluate(row, dt, c.col, c.fn, c.op, c.thr, c.hold, c.join_or, c.held, c.rate, c.prev, c.seen,
                        elapsed):
                return "condition"
        if e >= self.limit:
            if c is None or self.step.duration_s is not None:
                return "duration"
            return "timeout"
        return None


class _NoLog:
    """The logger's interface, writing nothing (``out=None``)."""

    pid = None

    def push(self, row) -> bool:
        return True

    def event(self, *args) -> None:
        pass

    def close(self) -> None:
        pass


def _warm_up_kernels(width: int) -> None:
    """Load the compiled condition kernel now: its first call costs 0.1-0.3 s."""
    z = np.zeros(1, dtype=np.int64)
    evaluate(np.zeros(width), 1e-3, z, z, z, np.zeros(1), z + 1, False, z.copy(), np.zeros(1),
             np.zeros(1), z.copy(), 1)


def run_cyclogram(stand: Stand, cyc: Cyclogram, out: str | Path | None, *, clock: str = "wall", dt: float = 1e-3,
                  safety: Supervisor | None = None, metadata: dict[str, dict[str, str]] | None = None,
                  realtime_tuning: bool = True, progress=None, live: dict | None = None,
                  overrun: OverrunPolicy | None = None, cpu: int | None = None,
                  fifo_priority: int = 0, rt_helpers: tuple[int, ...] = (), coupling=None,
                  stand_config=None, safe_wait_max_s: float = SAFE_WAIT_MAX_S,
                  stop_at_s: float | None = None, log_precision: str | None = None,
                  safe_policy=None, compiled: bool = True) -> RunResult:
    """Run ``cyc`` on a configured (INACTIVE) ``stand``; the log goes to ``out`` (None: no log, for the
    fault campaign's cases, whose results are the supervisor's transitions).

    The stand is activated for the run and put back to INACTIVE (through its
    safe state) at the end, also after a trip or an error.  With
    ``fifo_priority`` the stand's wire I/O process and the ``rt_helpers``
    (the emulated stand) run at SCHED_FIFO one below the loop.

    ``coupling`` (optional) is an object with ``channels`` (a list of
    ``(topic, ((name, unit), ...))`` logged after the timing columns),
    ``metadata()`` (a dict of strings for the log), ``step_start(step, t, commands)``
    and ``tick(t, measurements, commands, out)``: called every tick after
    the read, it may change ``commands`` and fills ``out`` (its columns of the row).

    With ``stand_config`` the cyclogram is checked against the stand's
    envelope first (:func:`rig.envelope.check_envelope`: CyclogramError,
    nothing started).  After a safe stop the loop waits at most
    ``safe_wait_max_s`` for the flywheels; ``safe_policy`` (optional, e.g. the KES stand's braking
    within the brake's rating) is an object whose ``commands(m, dt)`` gives, every tick of that wait,
    safe-state commands to apply (:meth:`drivers.stand.Stand.hold_safe`) and whose ``reason`` says
    what it does.  ``stop_at_s`` ends the run at that run time (step end "stopped"; the fault
    campaign's horizon).  With ``compiled`` (the default) a wall-clock run whose stand and supervisor
    have kernels runs its ticks in one (:mod:`rig.run_compiled`); otherwise, and with
    ``compiled=False``, the tick below runs in Python.
    """
    if stand_config is not None:
        check_envelope(cyc, stand_config)
    meas = tuple(s.name for s in stand.measured)
    cmds = tuple(s.name for s in stand.commands)
    columns = {name: i for i, name in enumerate(("t",) + meas + cmds)}
    width = len(columns) + len(TIMING_SIGNALS)
    units = {s.name: s.unit for s in A7V_ZM44_KES_SIGNALS}
    units.update({s.name: s.unit for s in stand.measured + stand.commands})
    n_m, n_c = len(meas), len(cmds)
    n_timing = width
    specs = [
        ChannelSpec("/measurements", tuple((n, units.get(n, "-")) for n in meas), 1, 1 + n_m),
        ChannelSpec("/commands", tuple((n, units.get(n, "-")) for n in cmds), 1 + n_m, 1 + n_m + n_c),
        ChannelSpec("/timing", TIMING_SIGNALS, 1 + n_m + n_c, width),
    ]
    for topic, sigs in (coupling.channels if coupling is not None else ()):
        specs.append(ChannelSpec(topic, tuple(sigs), width, width + len(sigs)))
        width += len(sigs)
    for name in cmds:
        stand.claim(name, "cyclogram")
    md = dict(metadata or {})
    md.setdefault("run", {})
    pol = overrun or OverrunPolicy()
    md["run"] = {**md["run"], "clock": clock, "dt_s": repr(dt), "cyclogram": cyc.name, "stand_kind": cyc.stand,
                 "overrun_policy": f"{pol.mode}, abort after {pol.max_consecutive or 'never'}",
                 "started_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                 "command": " ".join(sys.argv), "log_precision": log_precision or "default"}
    if clock == "wall":                       # for rig replay: older wall-clock logs counted only the ticks run
        md["run"]["t_axis"] = T_AXIS_DEADLINES
    if coupling is not None:
        md["bus_in_the_loop"] = coupling.metadata()
    row = np.zeros(width)
    ck = WallClock(dt, overrun, spin_us=SPIN_US if fifo_priority > 0 else 0.0) if clock == "wall" else SteppedClock(dt)
    fast = CompiledTicks.for_run(stand, safety, ck, cmds, dt, row, coupling) if compiled else None
    md["run"]["tick"] = "compiled (rig/run_compiled.py)" if fast is not None else "python"
    log = (LogProcess(out, specs, width, md, live=live, precision=log_precision).start() if out is not None
           else _NoLog())
    commands = {name: 0.0 for name in cmds}
    if "a7v/displacement_setpoint" in commands:
        commands["a7v/displacement_setpoint"] = 1.0
    commands.update(cyc.initial)
    coupled = row[n_timing:]
    # (the wall clock sleeps then spins only where SCHED_FIFO makes the wake-up prompt; elsewhere the
    # scheduler decides when the loop runs again anyway, and sleeping to the deadline, 1 µs timer slack,
    # saves the spin)
    res = RunResult(Path(out) if out is not None else None, True, "completed", 0, 0.0, 0.0)
    _warm_up_kernels(width)
    tuning = None
    switch0 = sys.getswitchinterval()
    if realtime_tuning and clock == "wall":
        # with io="thread" the CAN receive thread and the Modbus poller share
        # this process: a short switch interval lets the loop take the GIL
        # back soon after its sleep instead of up to 5 ms later
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        wire_io = [p for p in getattr(stand, "helper_pids", list)() if p]
        tuning = tune(cpu=cpu, fifo_priority=fifo_priority, lock_memory=fifo_priority > 0, freeze_gc=True,
                      helpers=[p for p in [log.pid, *wire_io, *rt_helpers] if p],
                      rt_helpers=[*wire_io, *rt_helpers])
        log.event(0.0, "os_tuning", ", ".join(tuning.applied) or "none",
                  {k: 1.0 for k in tuning.skipped} if tuning.skipped else None)
    if fast is not None:
        fast.load(log)                        # from the cache (or compiled) now, not in the first tick
    wall0 = time.perf_counter()
    try:
        stand.activate()
        if clock == "wall":
            ck.start()
        loop0_ns = time.perf_counter_ns()     # the stepped clock's timing/wall_s is measured from here
        for step in cyc.steps:
            t_start = ck.now
            st = _StepState(step, commands, dt, columns, round(t_start / dt))
            log.event(t_start, "step_start", step.name, {"index": float(step.index), "line": float(step.line)})
            if coupling is not None:
                coupling.step_start(step, t_start, commands)
            end = "duration" if st.limit == 0 and st.cond is None else None
            if end is None and fast is not None:
                end = fast.run_step(st, commands, res, progress, stop_at_s)
            while end is None:
                k, elapsed = ck.next_tick, ck.elapsed      # the tick's time k dt, elapsed dt after the last one
                st.before_tick(commands, k)
                late_ns = ck.wait() if clock == "wall" else 0
                t0 = time.perf_counter_ns()
                wall_s = ck.wall_s if clock == "wall" else (t0 - loop0_ns) * 1e-9
                m = stand.read(ck.now, elapsed * dt)      # the stand ran for the time that passed
                if coupling is not None:
                    coupling.tick(ck.now, m, commands, coupled)
                out = commands
                if safety is not None:
                    for tr in safety.check(m, ck.now, commands):
                        log.event(ck.now, "supervisor", f"{tr.limit}: {LEVELS[tr.old]} -> {LEVELS[tr.new]}",
                                  tr.values)
                    trip = safety.trip()
                    if trip is not None:
                        res.ok, res.reason, res.trip = False, f"safety trip: {trip.cause}", trip
                        log.event(ck.now, "trip", trip.cause, trip.values)
                        end = "trip"
                        break
                    out = safety.apply_caps(commands)
                stand.write(ck.now, dt, out)
                if clock == "wall":
                    ck.done()
                else:
                    ck.advance(1)
                row[0] = ck.now
                row[1:1 + n_m] = m.table.values
                row[1 + n_m:1 + n_m + n_c] = [out[n] for n in cmds]
                end = st.finished(row, dt, k, elapsed)
                if stop_at_s is not None and ck.now >= stop_at_s - 1e-9:
                    end, res.reason = "stopped", f"stopped at {ck.now:.3f} s"
                work_us = (time.perf_counter_ns() - t0) * 1e-3
                row[1 + n_m + n_c:n_timing] = (late_ns * 1e-3, work_us, 1.0 if late_ns > dt * 1e9 else 0.0, wall_s)
                if late_ns > dt * 1e9:
                    res.late_ticks += 1
                if not log.push(row):
                    res.log_overflows += 1
                if progress is not None and ck.ticks % 500 == 0:
                    progress(ck.now, step.name, m, res)
            res.steps_done.append({"name": step.name, "t_start": t_start, "t_end": ck.now, "end": end})
            log.event(ck.now, "step_end", f"{step.name}: {end}", {"index": float(step.index)})
            if end == "stopped":
                break
            if end == "trip":
                _safe_stop(stand, ck, clock, dt, log, row, n_m, cmds, res, progress, safe_wait_max_s,
                           _safe_speed(stand_config), safe_policy, loop0_ns)
                break
            if end == "timeout" and step.on_timeout == "fail":
                res.ok, res.reason = False, f"step '{step.name}' (line {step.line}) timed out"
                log.event(ck.now, "step_timeout", res.reason, {"index": float(step.index)})
                break
    except OverrunAbort as exc:
        res.ok, res.reason = False, str(exc)
        log.event(ck.now, "overrun_abort", str(exc), {})
    except BaseException as exc:       # the log says why the run ended, then the error goes on
        res.ok, res.reason = False, f"{type(exc).__name__}: {exc}"
        log.event(ck.now, "error", res.reason, {})
        raise
    finally:
        stand.deactivate()
        sys.setswitchinterval(switch0)
        if tuning is not None:
            restore(tuning)
        res.ticks = ck.ticks
        res.sim_time_s = ck.now
        res.wall_time_s = time.perf_counter() - wall0
        if clock == "wall":
            res.skipped_ticks = ck.skipped
        stats = {"late_ticks": res.late_ticks, "skipped_ticks": res.skipped_ticks,
                 "log_overflows": res.log_overflows}
        wire = getattr(stand, "stats", None)
        if callable(wire):
            stats.update({f"wire_{k}": v for k, v in wire().items() if isinstance(v, (int, float))})
        log.event(ck.now, "run_end", res.reason, {k: float(v) for k, v in stats.items()})
        log.close()
    return res


def _safe_speed(cfg) -> float:
    """The safe flywheel speed [rad/s]: the stand file's ``limits.safe_speed_rpm``, else the default."""
    rpm = getattr(getattr(cfg, "limits", None), "safe_speed_rpm", None) or SAFE_SPEED_RPM
    return rpm * np.pi / 30.0


def _safe_stop(stand: Stand, ck, clock: str, dt: float, log: LogProcess, row: np.ndarray, n_m: int,
               cmds: tuple[str, ...], res: RunResult, progress, wait_max_s: float, safe_w: float,
               policy=None, loop0_ns: int = 0) -> None:
    """The safe state, then tick on (read and log) until the flywheels are below ``safe_w``; ``policy``
    (optional) changes safe-state commands every tick (see :func:`run_cyclogram`).  The wait is on the
    clock's time (the wall clock's: deadlines, skipped ones included); ``loop0_ns`` is where the stepped
    clock's ``timing/wall_s`` counts from."""
    stand.deactivate()                        # the stand's safe state (A7V: displacement minimum, relief
    safe = {n: stand.safe_commands.get(n, row[1 + n_m + i]) for i, n in enumerate(cmds)}   # vented, EM off)
    if "rig/heartbeat" in safe:
        safe["rig/heartbeat"] = 0.0           # heartbeat stopped
    t0 = ck.now
    what = ", ".join(f"{n} = {v:g}" for n, v in stand.safe_commands.items())
    log.event(t0, "safe_stop", f"safe state applied ({what}), heartbeat stopped; waiting for the flywheels",
              {"safe_speed_rad_s": safe_w})
    reason = None
    while True:
        elapsed = ck.elapsed
        late_ns = ck.wait() if clock == "wall" else 0
        t_work = time.perf_counter_ns()
        wall_s = ck.wall_s if clock == "wall" else (t_work - loop0_ns) * 1e-9
        m = stand.read(ck.now, elapsed * dt)
        if policy is not None:
            held = policy.commands(m, dt)
            stand.hold_safe(held)
            safe.update({n: v for n, v in held.items() if n in safe})
            if policy.reason != reason:
                reason = policy.reason
                log.event(ck.now, "safe_stop_policy", reason, {k: float(v) for k, v in held.items()})
        if clock == "wall":
            ck.done()
        else:
            ck.advance(1)
        row[0] = ck.now
        row[1:1 + n_m] = m.table.values
        row[1 + n_m:1 + n_m + len(cmds)] = [safe[n] for n in cmds]
        c_t = 1 + n_m + len(cmds)
        row[c_t:c_t + len(TIMING_SIGNALS)] = (late_ns * 1e-3, (time.perf_counter_ns() - t_work) * 1e-3,
                                             1.0 if late_ns > dt * 1e9 else 0.0, wall_s)
        row[c_t + len(TIMING_SIGNALS):] = np.nan    # no coupling during the safe stop
        log.push(row)
        ok, speeds = wait_speeds(m, safe_w)
        stale = [n for n in speeds if not m.age(n) <= 0.5]
        if stale:
            log.event(ck.now, "safe_unconfirmed", "flywheel speeds unknown (stale: " + ", ".join(stale) + ")",
                      speeds)
            res.reason += "; safe state applied, flywheel speeds unknown"
            return
        if ok:
            log.event(ck.now, "safe", "every flywheel below the safe speed", speeds)
            res.reason += f"; safe after {ck.now - t0:.1f} s"
            return
        if ck.now - t0 >= wait_max_s:
            log.event(ck.now, "safe_stop_timeout", f"flywheels still turning after {wait_max_s:g} s", speeds)
            res.reason += f"; flywheels still turning after {wait_max_s:g} s"
            return
        if progress is not None and ck.ticks % 500 == 0:
            progress(ck.now, "safe stop: " + ", ".join(f"{n} {v * 30 / np.pi:.0f} rpm" for n, v in speeds.items()),
                     m, res)
