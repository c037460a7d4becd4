"""``rig simulate`` for bus scenarios: the city bus model on the stepped clock, logged to MCAP.

The bus counterpart of :mod:`rig.simulate`: a scenario (:mod:`rig.bus_scenario`)
-> :class:`models.bus_model.BusModel`, :class:`realtime.clock.SteppedClock`,
and a :class:`rig.log_process.LogProcess` fed block by block, with the same
provenance metadata (git revision, sha256 of the vehicle config, the
scenario and the drive-cycle file, package versions, host).

Each step runs in compiled blocks of ticks (:func:`_run_block`: one
``bus_tick`` per tick, the step's ``until`` condition checked in the same
loop by :func:`realtime.condition_kernel.evaluate`).  A row is logged per
tick on the channels of :data:`rig.bus_scenario.LOG_LAYOUT` (``/measurements``,
``/commands``, ``/model/flows``, ``/model/power``, ``/model/energy``) plus
``/timing``.  Events: ``step_start`` / ``step_end`` per step (a drive cycle
is one step), ``mode_change`` whenever the mode that ran changes,
``energy_balance`` at the end (``residual_J``, ``residual_fraction`` from
:func:`models.bus_model.energy_residual` over the whole run) and
``run_end``.  The run fails (exit code 1) when a step times out with
``on_timeout: fail`` or the energy residual exceeds :data:`RESIDUAL_LIMIT`.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np
from numba import njit

from models import bus_driveline as kern
from models import bus_params as bp
from models.bus_model import BusModel
from realtime.clock import TIMING_SIGNALS, SteppedClock, TimingRecorder
from realtime.condition_kernel import evaluate as cond_evaluate
from realtime.condition_kernel import lower
from rig.bus_scenario import LOG_LAYOUT, MODE_VALUES, BusScenario, BusStep, is_bus_scenario, load_bus_scenario
from rig.log_process import ChannelSpec, LogProcess

__all__ = ["simulate_bus", "main_simulate_bus", "is_bus_scenario", "BusSimResult", "RESIDUAL_LIMIT",
           "channel_specs", "MODE_NAMES"]

BLOCK_TICKS = 2000
#: the run fails when |energy residual| / largest term exceeds this
RESIDUAL_LIMIT = 1e-3
MODE_NAMES = {v: k for k, v in MODE_VALUES.items()}

# raw row of the kernel: t, outputs (O_*), states (S_*), kinetic energy, inputs (U_*)
_R_T = 0
_R_OUT = 1
_R_STATE = _R_OUT + kern.N_OUT
_R_KIN = _R_STATE + kern.N_STATES
_R_IN = _R_KIN + 1
RAW_WIDTH = _R_IN + kern.N_INPUTS


def _raw_column(src: str) -> int:
    kind, _, name = src.partition(":")
    if kind == "out":
        return _R_OUT + kern.OUTPUT_NAMES.index(name)
    if kind == "state":
        return _R_STATE + kern.STATE_NAMES.index(name)
    if kind == "input":
        return _R_IN + kern.INPUT_NAMES.index(name)
    if kind == "kinetic":
        return _R_KIN
    raise ValueError(f"unknown source {src!r}")


#: log row column j <- raw column PERM[j] (column 0 is t); then the timing columns
PERM = np.array([_R_T] + [_raw_column(src) for _t, _n, _u, src in LOG_LAYOUT], dtype=np.int64)
#: signal name -> raw column (conditions are evaluated on the raw row)
RAW_COLUMNS = {name: _raw_column(src) for _t, name, _u, src in LOG_LAYOUT}
ROW_WIDTH = len(PERM) + len(TIMING_SIGNALS)
C_MODE = RAW_COLUMNS["bus/mode"]


def channel_specs() -> list[ChannelSpec]:
    """Channels of a bus log: the topics of LOG_LAYOUT in order, then ``/timing``."""
    specs: list[ChannelSpec] = []
    col = 1
    topics = list(dict.fromkeys(t for t, _n, _u, _s in LOG_LAYOUT))
    for topic in topics:
        sigs = tuple((n, u) for t, n, u, _s in LOG_LAYOUT if t == topic)
        specs.append(ChannelSpec(topic, sigs, col, col + len(sigs)))
        col += len(sigs)
    specs.append(ChannelSpec("/timing", TIMING_SIGNALS, col, col + len(TIMING_SIGNALS)))
    return specs


@njit(cache=True, error_model="numpy")
def _run_block(state, inputs, params, dt, tick0, n, raw, use_trace, t_ref, v_ref, kp,
               use_cond, col, fn, op, thr, hold, join_or, held, rate, prev, seen):
    """Advance up to ``n`` ticks writing raw rows; stop on the first tick the condition holds.

    Returns:
        (ticks done, whether the condition fired).
    """
    out = np.empty(kern.N_OUT)
    dm = params[bp.P_DELTA] * params[bp.P_M]
    for i in range(n):
        if use_trace:
            inputs[kern.U_A_DEM] = kern.driver_demand(state[kern.S_T], state[kern.S_V], t_ref, v_ref, dt, kp)
        kern.bus_tick(state, inputs, params, dt, out)
        r = raw[i]
        r[0] = (tick0 + i + 1) * dt
        for k in range(kern.N_OUT):
            r[_R_OUT + k] = out[k]
        for k in range(kern.N_STATES):
            r[_R_STATE + k] = state[k]
        r[_R_KIN] = 0.5 * dm * state[kern.S_V] * state[kern.S_V]
        for k in range(kern.N_INPUTS):
            r[_R_IN + k] = inputs[k]
        if use_cond:
            if cond_evaluate(r, dt, col, fn, op, thr, hold, join_or, held, rate, prev, seen):
                return i + 1, True
    return n, False


@dataclass
class BusSimResult:
    """Outcome of a bus run."""

    log_path: Path
    ok: bool
    reason: str
    sim_time_s: float
    wall_time_s: float
    ticks: int
    residual_J: float
    residual_fraction: float
    steps_done: list[dict] = field(default_factory=list)
    modes: list[dict] = field(default_factory=list)       # [{mode, t_start, t_end}], consecutive runs
    final: dict[str, float] = field(default_factory=dict)  # final state by name (SI)

    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")

    @property
    def mode_sequence(self) -> list[str]:
        return [m["mode"] for m in self.modes]


class _Runner:
    def __init__(self, sc: BusScenario, model: BusModel, clock: SteppedClock, log: LogProcess,
                 progress: Callable[[float, str], None] | None):
        self.sc, self.model, self.clock, self.log, self.progress = sc, model, clock, log, progress
        self.raw = np.zeros((BLOCK_TICKS, RAW_WIDTH))
        self.timer = TimingRecorder()
        self.mode: int | None = None
        self.modes: list[dict] = []
        self.empty_i = np.zeros(0, dtype=np.int64)
        self.empty_f = np.zeros(0)
        self.t_ref = np.zeros(2)
        self.v_ref = np.zeros(2)
        self.use_trace = False
        gain = sc.driver_gain
        self.kp = float(model.params[bp.P_KP_DRIVER] if gain is None else gain)

    def _modes(self, raw: np.ndarray) -> None:
        m = raw[:, C_MODE]
        t = raw[:, 0]
        idx = np.flatnonzero(np.diff(m) != 0) + 1
        starts = ([0] if self.mode is None or int(m[0]) != self.mode else []) + idx.tolist()
        for i in starts:
            new = int(m[i])
            t0 = float(t[i] - self.clock.dt)          # the tick that ran in the new mode started here
            if self.modes:
                self.modes[-1]["t_end"] = t0
            old = MODE_NAMES.get(self.mode, str(self.mode)) if self.mode is not None else "-"
            name = MODE_NAMES.get(new, str(new))
            self.log.event(t0, "mode_change", f"{old} -> {name}", {"mode": float(new),
                           "previous": float(self.mode) if self.mode is not None else -2.0})
            self.modes.append({"mode": name, "t_start": t0, "t_end": float(t[-1])})
            self.mode = new
        if self.modes:
            self.modes[-1]["t_end"] = float(t[-1])

    def ticks(self, n: int, cond, label: str) -> bool:
        """Run ``n`` ticks in blocks; True when the condition fired."""
        left = n
        st, u, p = self.model.state, self.model.inputs, self.model.params
        while left > 0:
            k_max = min(left, BLOCK_TICKS)
            self.timer.start()
            if cond is None:
                ei, ef = self.empty_i, self.empty_f
                k, fired = _run_block(st, u, p, self.clock.dt, self.clock.ticks, k_max, self.raw,
                                      self.use_trace, self.t_ref, self.v_ref, self.kp,
                                      False, ei, ei, ei, ef, ei, False, ei, ef, ef, ei)
            else:
                c = cond
                k, fired = _run_block(st, u, p, self.clock.dt, self.clock.ticks, k_max, self.raw,
                                      self.use_trace, self.t_ref, self.v_ref, self.kp,
                                      True, c.col, c.fn, c.op, c.thr, c.hold, c.join_or,
                                      c.held, c.rate, c.prev, c.seen)
            raw = self.raw[:k]
            block = np.empty((k, ROW_WIDTH))
            block[:, :len(PERM)] = raw[:, PERM]
            block[:, len(PERM):] = self.timer.stop(raw[:, 0]).values
            self.log.push_block_wait(block)
            self._modes(raw)
            self.clock.advance(k)
            left -= k
            if self.progress is not None:
                self.progress(self.clock.now, label)
            if fired:
                return True
        return False

    def step(self, s: BusStep) -> str:
        """Run one step; how it ended: "condition", "duration" or "timeout"."""
        u = self.model.inputs
        u[kern.U_MODE] = s.mode
        u[kern.U_A_DEM] = s.a_demand
        if s.ice_request is not None:
            u[kern.U_ICE_REQUEST] = s.ice_request
        if s.until is None:
            self.ticks(self.clock.ticks_for(s.duration_s or 0.0), None, s.name)
            return "duration"
        limit = s.duration_s if s.duration_s is not None else s.timeout_s
        total = self.clock.ticks_for(limit)
        first = min(total, self.clock.ticks_for(s.min_duration_s))
        self.ticks(first, None, s.name)
        cond = lower(s.until, RAW_COLUMNS, self.clock.dt)
        if self.ticks(total - first, cond, s.name):
            return "condition"
        return "duration" if s.duration_s is not None else "timeout"

    def cycle(self) -> str:
        cyc = self.sc.drive_cycle
        self.t_ref = np.ascontiguousarray(cyc.time_s - cyc.time_s[0], dtype=np.float64)
        self.v_ref = np.ascontiguousarray(cyc.speed_mps, dtype=np.float64)
        self.use_trace = True
        self.model.inputs[kern.U_MODE] = self.sc.cycle_mode
        self.ticks(self.clock.ticks_for(float(self.t_ref[-1])), None, cyc.name)
        return "duration"


def _progress_bar(sc: BusScenario, enabled: bool):
    """A rich progress bar on a terminal (context manager yielding a callback or None)."""
    from contextlib import contextmanager

    @contextmanager
    def bar():
        if not enabled or not sys.stderr.isatty():
            yield None
            return
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(TextColumn("[bold]{task.fields[step]:<16}"), BarColumn(),
                      TextColumn("{task.completed:7.1f} s simulated"), TimeElapsedColumn(),
                      transient=False) as pr:
            task = pr.add_task("simulate", total=sc.horizon_s or None, step="")
            yield lambda t, step: pr.update(task, completed=t, step=step)

    return bar()


def simulate_bus(path: str | Path, out_mcap: str | Path, *,
                 progress: bool | Callable[[float, str], None] = True,
                 log_precision: str | None = None) -> BusSimResult:
    """Run a bus scenario on the stepped clock and write an MCAP log.

    Args:
        path: the scenario YAML (``vehicle:`` at the top level).
        out_mcap: the MCAP file to write.
        progress: True: a progress bar when stderr is a terminal; False: none;
            a callable: called as ``progress(t_sim, step_name)`` after every block.

    Returns:
        A :class:`BusSimResult` (``ok`` False when a step timed out with
        ``on_timeout: fail`` or the energy residual exceeds RESIDUAL_LIMIT).

    Raises:
        ConfigError: bad scenario, vehicle or drive-cycle file (nothing is written then).
    """
    from rig.simulate import provenance

    sc = load_bus_scenario(path)
    out = Path(out_mcap)
    out.parent.mkdir(parents=True, exist_ok=True)
    model = BusModel.from_config(sc.vehicle_path, sc.dt_s)
    n_ice = None if sc.initial.w_ice is None else sc.initial.w_ice * 30.0 / np.pi
    model.reset(sc.initial.v_mps * 3.6, sc.initial.w_kes * 30.0 / np.pi, sc.initial.ice_on, n_ice)
    clock = SteppedClock(sc.dt_s)
    files = {"vehicle_config": sc.vehicle_path, "scenario": sc.path}
    if sc.drive_cycle_path is not None:
        files["drive_cycle"] = sc.drive_cycle_path
    if model.cfg.kes.losses_file is not None:     # a measured KES loss map (kes.losses_file)
        files["kes_losses"] = Path(model.cfg.kes.losses_file)
    metadata = {
        "provenance": provenance(files),
        "run": {"clock": clock.name, "dt_s": repr(sc.dt_s), "scenario": sc.name, "kind": "bus",
                "vehicle": model.cfg.vehicle,
                "drive_cycle": "" if sc.drive_cycle is None else sc.drive_cycle.name,
                "started_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "command": " ".join(sys.argv),
                "initial": (f"v={sc.initial.v_mps:g} m/s, w_KES={sc.initial.w_kes:g} rad/s, "
                            f"ice={'on' if sc.initial.ice_on else 'off'}"),
                "log_precision": log_precision or "default"},
    }
    log = LogProcess(out, channel_specs(), ROW_WIDTH, metadata, precision=log_precision).start()
    ok, reason = True, "completed"
    steps_done: list[dict] = []
    s0 = model.state.copy()
    wall0 = time.perf_counter()
    with _progress_bar(sc, progress is True) as bar:
        cb = progress if callable(progress) else bar
        runner = _Runner(sc, model, clock, log, cb)
        try:
            items = list(sc.steps) if sc.drive_cycle is None else [None]
            for i, step in enumerate(items):
                name = step.name if step is not None else sc.drive_cycle.name
                t_start = clock.now
                info = {"index": float(i), "line": float(step.line if step is not None else 0)}
                if step is not None:
                    info |= {"mode": float(step.mode), "a_demand": step.a_demand}
                log.event(t_start, "step_start", name, info)
                end = runner.step(step) if step is not None else runner.cycle()
                steps_done.append({"name": name, "t_start": t_start, "t_end": clock.now, "end": end})
                log.event(clock.now, "step_end", f"{name}: {end}",
                          {"index": float(i), "duration_s": clock.now - t_start})
                if end == "timeout" and step.on_timeout == "fail":
                    ok, reason = False, f"step '{name}' (line {step.line}) timed out"
                    log.event(clock.now, "step_timeout", reason, {"index": float(i)})
                    break
            res_j, res_frac = model.energy_residual(s0)
            log.event(clock.now, "energy_balance",
                      f"energy residual {res_j:.4g} J = {res_frac:.3g} of the largest term",
                      {"residual_J": res_j, "residual_fraction": res_frac, "limit": RESIDUAL_LIMIT})
            if ok and not res_frac <= RESIDUAL_LIMIT:
                ok, reason = False, (f"energy residual {res_frac:.3g} of the largest term exceeds "
                                     f"{RESIDUAL_LIMIT:g}")
            log.event(clock.now, "run_end", reason, {"ok": 1.0 if ok else 0.0})
        finally:
            log.close()
    wall = time.perf_counter() - wall0
    return BusSimResult(out, ok, reason, clock.now, wall, clock.ticks, res_j, res_frac, steps_done,
                        runner.modes, model.state_dict())


def main_simulate_bus(args) -> int:
    """``rig simulate SCENARIO --out LOG.mcap`` for a bus scenario; the exit code.

    Uses ``args.cyclogram`` (or ``args.scenario``), ``args.out``, ``args.quiet`` and
    ``args.progress`` if present.  The tick is the scenario's ``dt`` (``--dt`` is
    for stand cyclograms).  A ConfigError propagates (the CLI turns it into exit code 2).
    """
    path = getattr(args, "scenario", None) or getattr(args, "cyclogram")
    quiet = bool(getattr(args, "quiet", False))
    res = simulate_bus(path, args.out, progress=not quiet, log_precision=getattr(args, "log_precision", None))
    print(f"wrote {res.log_path} ({res.log_path.stat().st_size / 1e6:.2f} MB): "
          f"{res.sim_time_s:.1f} s simulated in {res.wall_time_s:.2f} s "
          f"({res.realtime_factor:.0f}x real time), {res.reason}")
    for s in res.steps_done:
        print(f"  {s['name']:<16} {s['t_start']:8.3f} .. {s['t_end']:8.3f} s  ({s['end']})")
    seq = res.mode_sequence
    shown = " ".join(seq) if len(seq) <= 20 else " ".join(seq[:20]) + f" ... ({len(seq)} mode runs)"
    print(f"  modes: {shown}")
    f = res.final
    print(f"  final: v {f['v'] * 3.6:.2f} km/h, n_KES {f['w_KES'] * 30 / np.pi:.0f} rpm, "
          f"distance {f['x']:.0f} m; energy residual {res.residual_J:.4g} J "
          f"({res.residual_fraction:.3g} of the largest term)")
    return 0 if res.ok else 1
