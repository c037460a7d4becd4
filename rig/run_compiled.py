"""A wall-clock run of ticks in one kernel: the loop goes back to Python only when something happens.

``rig run`` against a wire stand (``--stand emulated|lab`` on ``rig_unix``) spends a tick in
about ten short calls from the interpreter, and after every sleep the interpreter runs from
cold caches: that, not the work, was most of ``timing/work_us``.  Here the tick of
:func:`rig.run.run_cyclogram` -- wait, read, the step's ramp, the supervisor and its caps, write,
the log row, the step's end -- runs inside :func:`run_ticks_body`, compiled, without the GIL
(the Modbus poller thread and the logger's feeder run meanwhile), tick after tick, and returns
to :class:`CompiledTicks` only

* at the end of a tick that needs the interpreter: a supervisor level changed, the step ended,
  a Modbus command changed, frames to explain, a peer that did not take the frames, every
  :data:`SEGMENT_TICKS` ticks (progress, Ctrl-C), a signal;
* in the middle of a tick, as the Python tick leaves it: a trip (nothing written), a failed
  receive, a command outside its DBC range, too many consecutive overruns.

What a tick does and in which order is the Python tick's, kernel for kernel (the same
``read_tick``, supervisor kernel, ``pack_send``, condition kernel); the test
``tests/integration/test_run_compiled.py`` runs one cyclogram both ways on the emulated stand and
compares the logs.  Each stand's supervisor provides its kernel as a thin cached wrapper of
:func:`run_ticks_body` (``rig.supervisor.Supervisor.compiled``); without a supervisor
:func:`run_ticks_unsupervised` runs.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from drivers.wire_compiled import W_RANGE, W_READ_ERROR, wire_read, wire_write
from realtime.clock_calls import AVAILABLE as CLOCK_CALLS
from realtime.clock_calls import C_EINTR, C_LAST_K, C_NEXT_K, C_NOW_K, C_TICKS, monotonic_ns, realtime_s
from realtime.clock_calls import wall_done, wall_wait
from realtime.condition_kernel import evaluate
from rig.supervisor_kernel import CHANGED as _CHANGED
from rig.supervisor_kernel import LEVELS

__all__ = ["CompiledTicks", "run_ticks_body", "run_ticks_unsupervised", "SEGMENT_TICKS", "AVAILABLE"]

AVAILABLE = CLOCK_CALLS
#: a run of ticks returns at least this often (progress every 0.5 s at 1 kHz, Ctrl-C)
SEGMENT_TICKS = 500

#: what :func:`run_ticks_body` returns, beside the wire's ``W_*`` bits (drivers.wire_compiled, < 64)
R_SUPERVISOR = 64       # a level changed (transitions to log)
R_STEP_END = 128        # the step ended (how: ``r_end``)
R_PERIOD = 256          # SEGMENT_TICKS ticks, or a signal
R_TRIP = 512            # the supervisor's safe stop: the tick ended before the write
R_ABORT = 1024          # the overrun policy's limit (the tick was done, not logged)
#: mid-tick returns
R_MIDTICK = R_TRIP | R_ABORT | W_RANGE | W_READ_ERROR

#: ``r_int`` (int64): how the step ended, late ticks, log overflows, the supervisor's top level, the wall
#: time of the last tick's start [ns], the last tick's time during the tick [ticks] (events are logged at it)
I_END, I_LATE, I_OVERFLOWS, I_TOP, I_WALL_NS, I_TK = range(6)
N_INT = 6
END_CODES = {1: "condition", 2: "duration", 3: "timeout", 4: "stopped"}
END_OF = {v: k for k, v in END_CODES.items()}


@njit(cache=True, error_model="numpy")
def _ring_push(hdr, rows, row):
    """:meth:`realtime.ring_buffer.RowRing.push`: False (and counted) when the ring is full."""
    w = hdr[0]
    cap = rows.shape[0]
    if w - hdr[1] >= cap:
        hdr[2] += 1
        return False
    s = w % cap
    for i in range(row.shape[0]):
        rows[s, i] = row[i]
    hdr[0] = w + 1
    return True


@njit(error_model="numpy", inline="always")    # inlined: the supervisor kernel becomes a direct call
def run_ticks_body(supervise, clk, dt, rd, wr, hb, wacc, wfacc, sup, stp, ring, row, cmd, out, r_int, max_ticks):
    """Ticks until one needs the interpreter (see the module docstring); returns the ``R_*``/``W_*`` bits.

    ``supervise(values, ages, cmd3, t, args) -> level | CHANGED`` is the stand's supervisor kernel
    (``sup = (on, cmd_idx, cmd3, level, args, cap_row, cap_cmd, cap_val)``); ``stp`` the step:
    ``(k0, limit, first_check, end_code, ramp_ticks, ramp_idx, ramp_v0, ramp_v1, cond, stop_at_s)``
    with ``cond`` the lowered condition's arrays; ``ring = (on, header, rows)`` the logger's ring.
    """
    values, ages = rd[1][-2], rd[1][-1]
    sup_on, sup_idx, cmd3, level, sup_args, cap_row, cap_cmd, cap_val = sup
    k0, limit, first_check, end_code, ramp_ticks, ramp_idx, ramp_v0, ramp_v1, cond, stop_at_s = stp
    col, fn, op, thr, hold, join_or, held, rate, prev, seen = cond
    log_on, hdr, rows = ring
    n_m, n_c = values.shape[0], cmd.shape[0]
    dt_ns = dt * 1e9
    bits = 0
    for _ in range(max_ticks):
        k = clk[C_NEXT_K]
        elapsed = k - clk[C_LAST_K]
        if ramp_ticks > 0:                                   # _StepState.before_tick
            a = min(1.0, (k - k0) / ramp_ticks)
            for j in range(ramp_idx.shape[0]):
                cmd[ramp_idx[j]] = ramp_v0[j] + (ramp_v1[j] - ramp_v0[j]) * a
        late_ns, wall_ns = wall_wait(clk)
        t0 = monotonic_ns()
        r_int[I_WALL_NS] = wall_ns
        r_int[I_TK] = clk[C_NOW_K]
        t = clk[C_NOW_K] * dt
        bits |= wire_read(monotonic_ns() * 1e-9, rd, wacc, wfacc)
        if bits & W_READ_ERROR:
            return bits
        for j in range(n_c):
            out[j] = cmd[j]
        if sup_on:
            for j in range(sup_idx.shape[0]):
                cmd3[j] = cmd[sup_idx[j]] if sup_idx[j] >= 0 else 0.0
            r = supervise(values, ages, cmd3, t, sup_args)
            top = r & (_CHANGED - 1)
            r_int[I_TOP] = top
            if r & _CHANGED:
                bits |= R_SUPERVISOR
            if top >= 3:
                return bits | R_TRIP
            if top >= 2:                                     # LimitSupervisor.apply_caps
                for j in range(cap_row.shape[0]):
                    if level[cap_row[j]] >= 2 and out[cap_cmd[j]] > cap_val[j]:
                        out[cap_cmd[j]] = cap_val[j]
        bits |= wire_write(t, realtime_s(), out, wr, hb, wacc)
        if bits & W_RANGE:
            return bits
        if wall_done(clk):
            return bits | R_ABORT
        row[0] = clk[C_NOW_K] * dt
        for j in range(n_m):
            row[1 + j] = values[j]
        for j in range(n_c):
            row[1 + n_m + j] = out[j]
        e = k - k0                                           # _StepState.finished
        end = 0
        if col.shape[0] > 0 and e > first_check:
            if evaluate(row, dt, col, fn, op, thr, hold, join_or, held, rate, prev, seen, elapsed):
                end = 1
        if end == 0 and e >= limit:
            end = end_code
        if row[0] >= stop_at_s - 1e-9:
            end = 4
        base = 1 + n_m + n_c
        row[base] = late_ns * 1e-3
        row[base + 1] = (monotonic_ns() - t0) * 1e-3
        row[base + 2] = 1.0 if late_ns > dt_ns else 0.0
        row[base + 3] = wall_ns * 1e-9
        if late_ns > dt_ns:
            r_int[I_LATE] += 1
        if log_on and not _ring_push(hdr, rows, row):
            r_int[I_OVERFLOWS] += 1
        if end:
            r_int[I_END] = end
            bits |= R_STEP_END
        if clk[C_TICKS] % SEGMENT_TICKS == 0 or clk[C_EINTR]:
            clk[C_EINTR] = 0
            bits |= R_PERIOD
        if bits:
            return bits
    return bits | R_PERIOD


@njit(cache=True, error_model="numpy")
def _no_supervisor(values, ages, cmd3, t, args):
    return 0


@njit(cache=True, nogil=True, error_model="numpy")
def run_ticks_unsupervised(clk, dt, rd, wr, hb, wacc, wfacc, sup, stp, ring, row, cmd, out, r_int, max_ticks):
    """:func:`run_ticks_body` without a supervisor."""
    return run_ticks_body(_no_supervisor, clk, dt, rd, wr, hb, wacc, wfacc, sup, stp, ring, row, cmd, out, r_int,
                          max_ticks)


_EMPTY_I = np.zeros(0, dtype=np.int64)
_EMPTY_F = np.zeros(0)
#: the sup tuple of a run without a supervisor
NO_SUPERVISOR = (False, _EMPTY_I, _EMPTY_F, _EMPTY_I, (0.0,), _EMPTY_I, _EMPTY_I, _EMPTY_F)


class CompiledTicks:
    """The Python side of a compiled run: the arrays handed to the kernel, and what happens between runs.

    Made by :meth:`for_run` (None where the run cannot be compiled: not a wall-clock run, a coupling,
    a stand or supervisor without kernels); :meth:`run_step` runs one cyclogram step.
    """

    def __init__(self, wire, kernel, sup: tuple, supervisor, ck, cmds: tuple[str, ...], dt: float,
                 row: np.ndarray) -> None:
        self.wire, self.kernel, self.sup, self.supervisor = wire, kernel, sup, supervisor
        self.ck, self.cmds, self.dt, self.row = ck, cmds, float(dt), row
        self.index = {n: i for i, n in enumerate(cmds)}
        self.log = None
        self.ring = (False, np.zeros(8, dtype=np.int64), np.zeros((1, row.shape[0])))
        self.cmd = np.zeros(len(cmds))
        self.out = np.zeros(len(cmds))
        self.r_int = np.zeros(N_INT, dtype=np.int64)

    @classmethod
    def for_run(cls, stand, supervisor, ck, cmds: tuple[str, ...], dt: float, row: np.ndarray,
                coupling=None) -> "CompiledTicks | None":
        """The compiled run for ``stand`` and ``supervisor`` (None: no supervisor), or None."""
        if not AVAILABLE or coupling is not None or getattr(ck, "name", "") != "wall":
            return None
        wire = stand.compiled_wire(cmds)
        if wire is None:
            return None
        if supervisor is None:
            kernel, sup = run_ticks_unsupervised, NO_SUPERVISOR
        else:
            parts = supervisor.compiled(cmds)
            if parts is None:
                return None
            kernel, sup = parts
        return cls(wire, kernel, sup, supervisor, ck, cmds, dt, row)

    def load(self, log) -> None:
        """Log to ``log`` (a :class:`rig.log_process.LogProcess`: its ring; else its ``event`` only), and load
        the kernel now (from the cache, or compile it), not in the first tick: a call of no ticks."""
        self.log = log
        ring = getattr(log, "ring", None)
        if ring is not None:
            self.ring = (True, ring._hdr, ring._rows)
        rd, wr = self.wire.begin()
        stp = self._step_arrays(0, 0, 0, 2, 0, {}, None, math.inf)
        self.kernel(self.ck.state_array(), self.dt, rd, wr, self.wire.hb, self.wire.acc, self.wire.facc, self.sup,
                    stp, self.ring, self.row, self.cmd, self.out, self.r_int, 0)
        self.wire.acc[:] = 0

    def _step_arrays(self, k0: int, limit: int, first_check: int, end_code: int, ramp_ticks: int,
                     ramp: dict[str, tuple[float, float]], cond, stop_at_s: float) -> tuple:
        names = list(ramp)
        if cond is None:
            z = np.zeros(0, dtype=np.int64)
            c = (z, z, z, np.zeros(0), z, False, z.copy(), np.zeros(0), np.zeros(0), z.copy())
        else:
            c = (cond.col, cond.fn, cond.op, cond.thr, cond.hold, cond.join_or, cond.held, cond.rate, cond.prev,
                 cond.seen)
        return (int(k0), int(limit), int(first_check), int(end_code), int(ramp_ticks if names else 0),
                np.array([self.index[n] for n in names], dtype=np.int64),
                np.array([ramp[n][0] for n in names]), np.array([ramp[n][1] for n in names]), c, float(stop_at_s))

    def run_step(self, st, commands: dict[str, float], res, progress, stop_at_s: float | None) -> str | None:
        """Run the step ``st`` (a :class:`rig.run._StepState`, just started) to its end; returns how it ended
        ("condition", "duration", "timeout", "stopped", "trip"), or None when this step needs the Python
        tick (a target that is not a command of the stand: its write fails there, as it should).

        Raises:
            DriverError: The stand tripped on the wire (a failed receive, a command outside its range).
            OverrunAbort: The overrun policy's limit.
        """
        if not commands.keys() <= self.index.keys():
            return None
        step = st.step
        end_code = 2 if st.cond is None or step.duration_s is not None else 3
        stp = self._step_arrays(st.k0, st.limit, st.first_check, end_code, st.ramp_ticks, st.ramp, st.cond,
                                math.inf if stop_at_s is None else stop_at_s)
        cmd, ck, wire = self.cmd, self.ck, self.wire
        cmd[:] = [commands[n] for n in self.cmds]
        while True:
            clk = ck.state_array()
            rd, wr = wire.begin()
            self.r_int[:] = 0
            bits = self.kernel(clk, self.dt, rd, wr, wire.hb, wire.acc, wire.facc, self.sup, stp, self.ring,
                               self.row, cmd, self.out, self.r_int, SEGMENT_TICKS)
            ck.load_state(clk, int(self.r_int[I_WALL_NS]))
            commands.update(zip(self.cmds, cmd.tolist()))
            res.late_ticks += int(self.r_int[I_LATE])
            res.log_overflows += int(self.r_int[I_OVERFLOWS])
            wire.end(bits & 63)                                      # raises on a trip on the wire
            end = self._after(bits, res)
            if end is not None:
                return end
            if progress is not None and bits & R_PERIOD and ck.ticks % SEGMENT_TICKS == 0:
                progress(ck.now, step.name, wire.measurements, res)
            if bits & R_STEP_END:
                end = END_CODES[int(self.r_int[I_END])]
                if end == "stopped":
                    res.reason = f"stopped at {ck.now:.3f} s"
                return end

    def _after(self, bits: int, res) -> str | None:
        """The supervisor's transitions and trip, and the overrun policy's abort, after a run of ticks."""
        sv, ck = self.supervisor, self.ck
        if sv is not None:
            t = int(self.r_int[I_TK]) * self.dt             # the tick's time while it ran (ck.now then)
            top = int(self.r_int[I_TOP]) | (_CHANGED if bits & R_SUPERVISOR else 0)
            for tr in sv.settle(top, self.wire.measurements):
                self.log.event(t, "supervisor", f"{tr.limit}: {LEVELS[tr.old]} -> {LEVELS[tr.new]}", tr.values)
            if bits & R_TRIP:
                trip = sv.trip()
                res.ok, res.reason, res.trip = False, f"safety trip: {trip.cause}", trip
                self.log.event(t, "trip", trip.cause, trip.values)
                return "trip"
        if bits & R_ABORT:
            raise ck.overrun_abort()
        return None
