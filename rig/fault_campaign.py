"""``rig faults``: the fault campaign on the stepped clock — every fault switch at several moments.

::

    rig faults                     # the summary table
    rig faults --json              # {"cases": [{"fault", "moment", "expected", "reaction",
                                   #   "ticks_to_reaction", "max_overshoot_fraction", "ok"}]}
    rig faults --only estop,killed --keep-logs out/faults

Each case runs a cyclogram through :func:`rig.run.run_cyclogram` on the
stepped clock against :class:`sim_hw.stepped_stand.SteppedFaultStand` (the
model with the emulator's I/O behaviour) and the full supervisor, injects one
fault at a moment (a step's start plus an offset, taken from a nominal run of
the same cyclogram, which is deterministic), and runs on for
:data:`HORIZON_S` (and the safe stop for at most 2 s).  The cases of one
moment share the run up to it: one run per moment forks into its faults
there (:mod:`rig.fault_branches`; the same cases as runs from the start,
``--one-run-per-case``, which ``--keep-logs`` implies).  The cyclograms:
``stand_regimes_ab.yaml`` (moments in the spin-up, regime A, regime B) and
the bus braking cyclogram ``bus_hil_charge_and_brake.yaml`` with the bus in
the loop (moments in mode I / regime A and in the mode III stop).

Per case: the *reaction* is the supervisor's highest level after the fault
(``none``, ``warn``, ``derate``, ``safe stop``); *ticks_to_reaction* the
ticks from the fault to the first transition to that level; the *overshoot*
the largest ``(true - limit) / limit`` after the fault of the true plant's
pressure, EM and KES1 speed (not the faulted readings), 0 when below.  A
case is ok when the reaction is the expected one (:func:`expected`, derived
from the table's thresholds and the stand's physics, see its docstring) and
the overshoot is at most :data:`MARGIN`.  Exit code 1 when any case is not ok.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from rig.supervisor import LEVELS, Supervisor

__all__ = ["FAULTS", "MOMENTS", "expected", "run_campaign", "add_faults_parser"]

ROOT = Path(__file__).resolve().parent.parent
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"
CYCLOGRAMS = {"stand_regimes_ab": ROOT / "config" / "cyclograms" / "stand_regimes_ab.yaml",
              "bus_braking": ROOT / "config" / "cyclograms" / "bus_hil_charge_and_brake.yaml"}
#: observation after the fault [s]; the safe stop's wait is cut at SAFE_WAIT_S
HORIZON_S = 15.0
SAFE_WAIT_S = 2.0
#: the overshoot a case may show [-] (5 % of a limit)
MARGIN = 0.05
#: (name, kind, target, value): the emulator's fault switches and the two process faults
FAULTS = (
    ("can_drop 1 %", "can_drop", None, 0.01),
    ("can_drop 10 %", "can_drop", None, 0.10),
    ("can_drop 100 %", "can_drop", None, 1.0),
    ("frozen kes1/speed", "freeze", "kes1/speed", 1.0),
    ("biased kes1/speed +80 rad/s", "bias", "kes1/speed", 80.0),
    ("latency hst/pressure 50 ms", "latency", "hst/pressure", 0.05),
    ("modbus silence", "modbus_silence", None, 1.0),
    ("modbus exception 4", "modbus_exception", None, 4.0),
    ("overpressure", "overpressure", None, 1.0),
    ("overspeed", "overspeed", None, 1.0),
    ("e-stop", "estop", None, 1.0),
    ("heartbeat loss", "heartbeat_loss", None, 1.0),
    ("emulator killed", "killed", None, 1.0),
)
#: (moment name, cyclogram, step, offset into the step [s], the flow balance judged within the horizon)
MOMENTS = (
    ("regimes_ab: spin-up +1 s", "stand_regimes_ab", "spin_up_kes2", 1.0, True),
    ("regimes_ab: regime A +10 s", "stand_regimes_ab", "regime_a", 10.0, True),
    ("regimes_ab: regime B +2 s", "stand_regimes_ab", "regime_b", 2.0, True),
    ("bus braking: mode I +10 s", "bus_braking", "regime_a", 10.0, False),
    ("bus braking: mode III +1 s", "bus_braking", "regime_b", 1.0, True),
)


def expected(kind: str, value: float, moment: str, gated: bool) -> str:
    """The reaction a fault must get.

    * frame loss 1 % / 10 %: a signal's age exceeds 50 ms (warn) only after 50 lost updates in a row
      (0.1^50): ``none``; 100 %: every fast signal ages past 0.1 s: ``safe stop``;
    * a frozen or biased KES1 speed: seen only where the circuit is closed (relief set, 5 bar < p_A <
      setting - 3 bar), by the flow balance: a +80 rad/s bias is 0.36 of w_ref (> 0.2, with the flow
      model's own steady error of up to 0.06): ``safe stop``; frozen, the reading falls behind KES1 at
      its acceleration (4-5 rad/s^2 in regime A and B) and passes 0.2 w_ref = 44 rad/s within the 15 s
      horizon: ``safe stop``; in the spin-up (relief vented) neither is visible and neither matters,
      but the fault stays on into regime A, 2.4 s later, inside the horizon: ``safe stop`` there too;
      in the bus's mode I the coupling sets the relief valve to the pressure of the bus's torque, so
      the valve passes flow and the balance is not judged: ``none``; frozen in regime A of
      stand_regimes_ab, the step's own until-condition reads the frozen sensor (its rate is 0) and
      ends regime A a second later, the circuit is vented before the reading is 0.2 w_ref behind,
      and regime B starts after the horizon: ``none`` (the fault shortens the charge, harmlessly);
    * 50 ms latency on p_A: well inside every persistence and horizon: ``none``;
    * Modbus silent or answering with an exception: the slow signals (e-stop, guard, drive current)
      age past 1 s: ``safe stop``;
    * forced overpressure / overspeed readings (1.2 x the limit), the e-stop, the stand's heartbeat
      watchdog, the emulator gone (every signal ages): ``safe stop``.
    """
    if kind == "can_drop":
        return "safe stop" if value >= 1.0 else "none"
    if kind == "freeze" and moment == "regimes_ab: regime A +10 s":
        return "none"
    if kind in ("freeze", "bias"):
        return "safe stop" if gated else "none"
    if kind == "latency":
        return "none"
    return "safe stop"


@dataclass
class Case:
    fault: str
    moment: str
    expected: str
    reaction: str
    ticks_to_reaction: int | None
    max_overshoot_fraction: float
    ok: bool

    def as_dict(self) -> dict:
        return dict(vars(self))


class _Recording(Supervisor):
    """The supervisor, keeping every transition with its run time."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.log: list[tuple[float, int]] = []

    def check(self, m, t, commands):
        out = super().check(m, t, commands)
        for tr in out:
            self.log.append((t, tr.new))
        return out


def _run(name: str, out: Path | None, fault=None, t_fault: float | None = None, stop_at: float | None = None,
         make_stand=None):
    """One run of cyclogram ``name`` on the stepped clock (``fault`` injected at ``t_fault``; the stand
    made by ``make_stand(cfg)`` if given); returns ``(result, stand, supervisor, cfg)``."""
    from drivers.signals import A7V_ZM44_KES_SIGNALS
    from rig.bus_hil import BusCoupling, has_bus_in_the_loop, load_bus_hil
    from rig.cyclogram import load_cyclogram
    from rig.run import run_cyclogram
    from rig.simulate import load_stand
    from sim_hw.stepped_stand import SteppedFaultStand

    cfg = load_stand(STAND)
    cyc = load_cyclogram(CYCLOGRAMS[name], A7V_ZM44_KES_SIGNALS)
    coupling = BusCoupling(load_bus_hil(cyc, cfg), 1e-3) if has_bus_in_the_loop(cyc.path) else None
    stand = SteppedFaultStand(cfg) if make_stand is None else make_stand(cfg)
    if fault is not None:
        _label, kind, target, value = fault
        stand.inject(t_fault, kind, target, value)
    watched = tuple(sorted({t.signal for s in cyc.steps if s.until for t in s.until.terms}))
    with stand:
        sup = _Recording(cfg, tuple(s.name for s in stand.measured), watched)
        res = run_cyclogram(stand, cyc, out, clock="stepped", safety=sup, realtime_tuning=False,
                            coupling=coupling, stand_config=cfg, safe_wait_max_s=SAFE_WAIT_S, stop_at_s=stop_at)
    return res, stand, sup, cfg


def _overshoot(stand, cfg) -> float:
    lim = cfg.limits
    rpm = math.pi / 30
    limits = {"hst/pressure": lim.pressure_max_bar * 1e5, "em/speed": lim.em_speed_max_rpm * rpm,
              "kes1/speed": lim.kes1_speed_max_rpm * rpm}
    worst = 0.0
    for n, v in stand.true_max.items():
        if math.isfinite(v):
            worst = max(worst, (v - limits[n]) / limits[n])
    return worst


def _judge(fault: tuple, moment: str, t_f: float, gated: bool, stand, sup, cfg) -> Case:
    """The case of ``fault`` at ``moment`` (at run time ``t_f``) from its run's supervisor and stand."""
    after = [(t, lv) for t, lv in sup.log if t >= t_f - 1e-9]
    top = max((lv for _t, lv in after), default=0)
    first = next((t for t, lv in after if lv == top), None) if top else None
    ticks = None if first is None else int(round((first - t_f) / 1e-3))
    reaction = LEVELS[top] if top else "none"
    exp = expected(fault[1], fault[3], moment, gated)
    over = _overshoot(stand, cfg)
    return Case(fault[0], moment, exp, reaction, ticks, round(over, 6), reaction == exp and over <= MARGIN)


def _case(job: tuple) -> Case:
    """One case (runs in a worker process): ``(fault, moment, cyclogram, t_fault, gated, log or None)``."""
    fault, moment, cyc, t_f, gated, log = job
    _res, stand, sup, cfg = _run(cyc, log, fault, t_f, t_f + HORIZON_S)
    return _judge(fault, moment, t_f, gated, stand, sup, cfg)


def _moment(job: tuple) -> list[Case]:
    """Every fault of ``faults`` at one moment, one run branched at the moment (:mod:`rig.fault_branches`):
    ``(faults, moment, cyclogram, t_fault, gated)``; the cases in the order of ``faults``."""
    from rig.fault_branches import BranchingStand, collect_branches, finish_branch

    faults, moment, cyc, t_f, gated = job
    _res, stand, sup, cfg = _run(cyc, None, stop_at=t_f + HORIZON_S,
                                 make_stand=lambda c: BranchingStand(c, t_f, faults))
    if stand.branch is None:
        raise RuntimeError(f"the run of {cyc} ended before the moment {moment} (t = {t_f:.3f} s)")
    fault = faults[stand.branch]
    finish_branch(stand, lambda: _judge(fault, moment, t_f, gated, stand, sup, cfg).as_dict())
    cases = {0: _judge(fault, moment, t_f, gated, stand, sup, cfg)}
    cases.update({i: Case(**d) for i, d in collect_branches(stand).items()})
    return [cases[i] for i in range(len(faults))]


def _nominal(job: tuple) -> dict[str, float]:
    """The nominal run of a cyclogram: ``(name, log or None)`` -> each step's start [s]."""
    name, log = job
    res, _stand, sup, _cfg = _run(name, log)
    if sup.log:
        raise RuntimeError(f"the nominal run of {name} is not clean: supervisor transitions {sup.log[:5]}")
    return {s["name"]: s["t_start"] for s in res.steps_done}


def run_campaign(only: list[str] | None = None, keep_logs: Path | None = None, progress=None,
                 workers: int | None = None, branch: bool | None = None) -> list[Case]:
    """Run the cases (``only``: fault names or kinds to keep) on ``workers`` processes; return them in order.

    ``branch``: one run per moment, branched into the faults there (:mod:`rig.fault_branches`; the
    default where it can: no logs kept, ``os.fork``), else one run per case.
    """
    import os

    from rig.fault_branches import FORK_AVAILABLE

    faults = [f for f in FAULTS if not only or f[0] in only or f[1] in only]
    if keep_logs:
        Path(keep_logs).mkdir(parents=True, exist_ok=True)
    log = (lambda name: Path(keep_logs) / f"{name}.mcap") if keep_logs else (lambda name: None)
    if branch is None:
        branch = FORK_AVAILABLE and not keep_logs
    elif branch and (keep_logs or not FORK_AVAILABLE):
        raise ValueError("a branched campaign keeps no logs and needs os.fork")
    workers = max(1, workers or os.cpu_count() or 1)
    names = list(CYCLOGRAMS)
    n_cases = len(faults) * len(MOMENTS)
    cases: dict[tuple[str, str], Case] = {}

    def done(case: Case) -> None:
        cases[(case.fault, case.moment)] = case
        if progress is not None:
            progress(len(cases), n_cases, case)

    with _pool(workers) as run_all:
        starts = dict(zip(names, run_all(_nominal, [(n, log(f"nominal_{n}")) for n in names])))
        if branch:
            jobs = [(faults, moment, cyc, starts[cyc][step] + offset, gated)
                    for moment, cyc, step, offset, gated in MOMENTS]
            for group in run_all(_moment, jobs):
                for case in group:
                    done(case)
        else:
            jobs = []
            for fault in faults:
                for moment, cyc, step, offset, gated in MOMENTS:
                    slug = f"{fault[1]}_{moment.split(':')[0]}_{step}".replace(" ", "_")
                    jobs.append((fault, moment, cyc, starts[cyc][step] + offset, gated, log(slug)))
            for case in run_all(_case, jobs):
                done(case)
    return [cases[(f[0], m[0])] for f in faults for m in MOMENTS]


@contextlib.contextmanager
def _pool(workers: int):
    """``run_all(fn, jobs)``: ``fn`` over ``jobs`` in order, in this process for one worker, else on
    ``workers`` spawned processes (one pool for the whole campaign: each process loads the kernels once)."""
    import multiprocessing as mp
    import os
    from concurrent.futures import ProcessPoolExecutor

    if workers <= 1:
        yield lambda fn, jobs: map(fn, jobs)
        return
    env = dict(os.environ)
    os.environ.setdefault("RERUN_DISABLE_ANALYTICS", "1")
    try:
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
            yield pool.map
    finally:
        os.environ.clear()
        os.environ.update(env)


def format_table(cases: list[Case]) -> str:
    w_f = max(len(c.fault) for c in cases)
    w_m = max(len(c.moment) for c in cases)
    lines = [f"{'fault':<{w_f}}  {'moment':<{w_m}}  {'expected':<9}  {'reaction':<9}  {'ticks':>6}  "
             f"{'overshoot':>9}  ok"]
    for c in cases:
        ticks = "-" if c.ticks_to_reaction is None else str(c.ticks_to_reaction)
        lines.append(f"{c.fault:<{w_f}}  {c.moment:<{w_m}}  {c.expected:<9}  {c.reaction:<9}  {ticks:>6}  "
                     f"{c.max_overshoot_fraction:>9.1%}  {'ok' if c.ok else 'NOT OK'}")
    bad = sum(not c.ok for c in cases)
    lines.append(f"{len(cases)} cases, {bad} not ok (overshoot margin {MARGIN:.0%} of a limit)")
    return "\n".join(lines)


def add_faults_parser(sub) -> None:
    """Add ``rig faults`` to the CLI's subparsers."""
    p = sub.add_parser("faults", help="the fault campaign on the stepped clock (every fault at several moments)",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--json", action="store_true", help="one JSON object {\"cases\": [...]} on stdout")
    p.add_argument("--only", help="comma-separated fault names or kinds (e.g. estop,can_drop)")
    p.add_argument("--keep-logs", type=Path, metavar="DIR", help="write every case's MCAP log into DIR")
    p.add_argument("--workers", type=int, default=None, metavar="N", help="processes (default: the CPUs)")
    p.add_argument("--one-run-per-case", action="store_true",
                   help="run every case from the start (the reference; --keep-logs does so too) instead of one run "
                        "per moment branched into its faults")
    p.set_defaults(func=run_faults_command)


def run_faults_command(args: argparse.Namespace) -> int:
    """Run the campaign; print the table (or JSON); exit 1 when a case is not ok."""
    from foundation.errors import ConfigError

    only = [s.strip() for s in args.only.split(",")] if args.only else None
    known = {f[0] for f in FAULTS} | {f[1] for f in FAULTS}
    if only and not set(only) <= known:
        raise ConfigError("<args>", None, "--only", f"unknown fault(s): {', '.join(sorted(set(only) - known))}",
                          "faults: " + ", ".join(sorted({f[1] for f in FAULTS})))
    t0 = time.perf_counter()

    def progress(i, n, case):
        if not args.json:
            print(f"\r{i}/{n} {case.fault} @ {case.moment}: {case.reaction}".ljust(90), end="", file=sys.stderr,
                  flush=True)

    cases = run_campaign(only, args.keep_logs, progress, args.workers,
                         branch=False if args.one_run_per_case else None)
    if args.json:
        print(json.dumps({"cases": [c.as_dict() for c in cases]}, indent=1))
    else:
        print("\r".ljust(90), end="\r", file=sys.stderr)
        print(format_table(cases))
        print(f"wall time {time.perf_counter() - t0:.1f} s")
    return 0 if all(c.ok for c in cases) else 1
