"""``rig simulate``: run a cyclogram on the stand model alone, on the stepped clock.

The composition root of an offline run: stand config → :class:`StandModel`,
cyclogram → steps, :class:`SteppedClock`, and an MCAP log.  Each step becomes
one or two segments of ticks (``min_duration`` without the ``until`` check,
then the rest with it) that the model runs in compiled blocks; every block's
rows go to the log's channels as they come, so a killed run keeps all but the
last open chunk.

Step semantics (see ``rig/cyclogram.py``): ``set`` applies its targets at the
step start, ``ramp`` moves them linearly over its duration, ``hold``/``wait``
keep the commands; the step ends when its ``until`` condition holds, when its
duration is over, or at its timeout (``on_timeout: fail`` ends the run with
exit code 1, ``next`` goes on).
"""
from __future__ import annotations

import getpass
import importlib.metadata
import json
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable

import numpy as np

from drivers.signals import A7V_ZM44_KES_SIGNALS, SignalSpec
from models.stand_model import COLUMNS, GROUPS, StandModel
from models.stand_params import StandConfig
from realtime.clock import TIMING_SIGNALS, SteppedClock, TimingRecorder
from realtime.condition_kernel import lower
from foundation.config_loader import load_model, sha256_file
from rig.cyclogram import Cyclogram, Step, load_cyclogram
from foundation.errors import ConfigError
from rig.log_process import ChannelSpec, LogProcess

BLOCK_TICKS = 2000
_PACKAGES = ("numpy", "numba", "llvmlite", "mcap", "protobuf", "pydantic", "PyYAML",
             "python-can", "pymodbus", "rerun-sdk", "rich", "matplotlib", "hil-rig")


def model_signals() -> list[SignalSpec]:
    """Every column of the model's log row as a signal (for cyclogram conditions)."""
    known = {s.name: s for s in A7V_ZM44_KES_SIGNALS}
    out = []
    for name, unit, topic in COLUMNS[1:]:
        out.append(known.get(name, SignalSpec(name, unit, "model")))
    return out


def resolve_stand_config(cyc: Cyclogram, stand_config: str | Path | None) -> Path:
    """The stand file: given on the command line, or ``<cyclogram dir>/../stands/<stand>.yaml``."""
    if stand_config is not None:
        return Path(stand_config)
    guess = cyc.path.resolve().parent.parent / "stands" / f"{cyc.stand}.yaml"
    if not guess.is_file():
        raise ConfigError(str(cyc.path), None, "stand",
                          f"no stand config for '{cyc.stand}' at {guess}",
                          "name one with --stand-config FILE")
    return guess


def check_stand_matches(cyc: Cyclogram, stand_path: Path, cfg: StandConfig) -> None:
    """ConfigError at the cyclogram's ``stand:`` line when it names another stand than the stand file."""
    if cyc.stand != cfg.stand:
        from foundation.config_loader import load_yaml

        _data, lines = load_yaml(cyc.path)
        raise ConfigError(str(cyc.path), lines.line(("stand",)), "stand",
                          f"cyclogram is for stand '{cyc.stand}', {stand_path} is '{cfg.stand}'")


def load_stand(path: str | Path) -> StandConfig:
    """Load and validate a stand file (ConfigError with file, line and field)."""
    from models.stand_params import check_consistency

    cfg = load_model(path, StandConfig)
    bad = check_consistency(cfg)
    if bad:
        from foundation.config_loader import load_yaml

        _data, lines = load_yaml(path)
        fld, msg = bad[0]
        raise ConfigError(str(path), lines.line(tuple(fld.split("."))), fld, msg)
    return cfg


def provenance(files: dict[str, Path]) -> dict[str, str]:
    """Git revision, sha256 of the input files, package versions, host."""
    prov: dict[str, str] = {}
    root = Path(__file__).resolve().parent.parent
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True,
                             text=True, timeout=5).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5).stdout.strip()
        prov["git_revision"] = (rev or "unknown") + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        prov["git_revision"] = "unknown"
    for key, path in files.items():
        prov[f"{key}_path"] = str(path)
        prov[f"{key}_sha256"] = sha256_file(path)
    versions = {}
    for pkg in _PACKAGES:
        try:
            versions[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            pass
    prov["packages"] = json.dumps(versions, sort_keys=True)
    prov["python"] = sys.version.split()[0]
    prov["host"] = platform.node()
    prov["platform"] = platform.platform()
    try:
        prov["user"] = getpass.getuser()
    except (KeyError, OSError):
        prov["user"] = "unknown"
    return prov


@dataclass
class SimResult:
    """Outcome of a run: how it ended and where the log is."""

    log_path: Path
    ok: bool
    reason: str
    sim_time_s: float
    wall_time_s: float
    ticks: int
    steps_done: list[dict] = field(default_factory=list)

    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


def channel_specs() -> list[ChannelSpec]:
    """The log channels of a stand run: the model row's groups, then the timing columns."""
    specs, col = [], 1
    for topic, sigs in GROUPS:
        specs.append(ChannelSpec(topic, tuple(sigs), col, col + len(sigs)))
        col += len(sigs)
    specs.append(ChannelSpec("/timing", TIMING_SIGNALS, col, col + len(TIMING_SIGNALS)))
    return specs


ROW_WIDTH = len(COLUMNS) + len(TIMING_SIGNALS)
C_TIMING = len(COLUMNS)


def simulate(cyclogram_path: str | Path, out: str | Path, *, stand_config: str | Path | None = None,
             dt: float = 1e-3, progress: Callable[[float, str], None] | None = None,
             log_precision: str | None = None) -> SimResult:
    """Run a stand cyclogram on the model alone and write an MCAP log.

    Args:
        cyclogram_path: the cyclogram YAML.
        out: the MCAP file to write.
        stand_config: the stand YAML (default: from the cyclogram's ``stand``).
        dt: control tick [s].
        progress: called as ``progress(t_sim, step_name)`` after every block.

    Returns:
        A :class:`SimResult`; ``ok`` is False when a step timed out with
        ``on_timeout: fail``.

    Raises:
        ConfigError: bad cyclogram or stand file (nothing is written then).
    """
    cyc = load_cyclogram(cyclogram_path, model_signals())
    stand_path = resolve_stand_config(cyc, stand_config)
    cfg = load_stand(stand_path)
    check_stand_matches(cyc, stand_path, cfg)
    from rig.envelope import check_envelope

    check_envelope(cyc, cfg)                  # the same envelope as rig run: exit 2, nothing written
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    started = datetime.now(timezone.utc).isoformat(timespec="seconds")
    model = StandModel(cfg, dt)
    clock = SteppedClock(dt)
    metadata = {
        "provenance": provenance({"stand_config": stand_path, "cyclogram": cyc.path}),
        "run": {"clock": clock.name, "dt_s": repr(dt), "cyclogram": cyc.name, "stand": cfg.stand,
                "stand_kind": cfg.stand,
                "started_utc": started, "command": " ".join(sys.argv),
                "compensator_setpoint_Pa": repr(model.compensator_setpoint_Pa),
                "log_precision": log_precision or "default"},
    }
    log = LogProcess(out, channel_specs(), ROW_WIDTH, metadata, precision=log_precision).start()   # starts while we compile
    model.warm_up()
    for name, value in cyc.initial.items():
        model.set_command(name, value)
    wall0 = time.perf_counter()
    buf = np.zeros((BLOCK_TICKS, ROW_WIDTH))
    timer = TimingRecorder()
    ok, reason = True, "completed"
    steps_done: list[dict] = []
    try:
        first = np.zeros((1, ROW_WIDTH))
        first[0, :len(COLUMNS)] = model.initial_row()
        log.push_block_wait(first)
        for step in cyc.steps:
            t_start = clock.now
            log.event(t_start, "step_start", step.name, {"index": float(step.index), "line": float(step.line)})
            end = _run_step(step, model, clock, buf, log, timer, progress)
            steps_done.append({"name": step.name, "t_start": t_start, "t_end": clock.now, "end": end})
            log.event(clock.now, "step_end", f"{step.name}: {end}",
                      {"index": float(step.index), "duration_s": clock.now - t_start})
            if end == "timeout" and step.on_timeout == "fail":
                ok, reason = False, f"step '{step.name}' (line {step.line}) timed out"
                log.event(clock.now, "step_timeout", reason, {"index": float(step.index)})
                break
        log.event(clock.now, "run_end", reason, {"ok": 1.0 if ok else 0.0})
    finally:
        log.close()
    wall = time.perf_counter() - wall0
    return SimResult(out, ok, reason, clock.now, wall, clock.ticks, steps_done)


def _run_step(step: Step, model: StandModel, clock: SteppedClock, buf: np.ndarray, log: LogProcess,
              timer: TimingRecorder, progress) -> str:
    """Run one step; returns how it ended: "condition", "duration" or "timeout"."""
    if step.action == "set":
        for name, value in step.targets.items():
            model.set_command(name, value)
    elif step.action == "ramp":
        for name, value in step.targets.items():
            model.ramp_command(name, value, clock.ticks_for(step.duration_s or 0.0))
    if step.until is None:
        _run_ticks(clock.ticks_for(step.duration_s or 0.0), None, model, clock, buf, log, timer, step, progress)
        return "duration"
    limit_s = step.duration_s if step.duration_s is not None else step.timeout_s
    total = clock.ticks_for(limit_s)
    first = min(total, clock.ticks_for(step.min_duration_s))
    _run_ticks(first, None, model, clock, buf, log, timer, step, progress)
    cond = lower(step.until, {name: i for i, (name, _u, _t) in enumerate(COLUMNS)}, model.dt)
    if _run_ticks(total - first, cond, model, clock, buf, log, timer, step, progress):
        return "condition"
    return "duration" if step.duration_s is not None else "timeout"


def _run_ticks(n: int, cond, model: StandModel, clock: SteppedClock, buf: np.ndarray, log: LogProcess,
               timer: TimingRecorder, step: Step, progress) -> bool:
    """Run ``n`` ticks in blocks; True when the condition fired."""
    left = n
    while left > 0:
        k_max = min(left, len(buf))
        timer.start()
        k, fired = model.advance(k_max, buf, cond)
        buf[:k, C_TIMING:C_TIMING + len(TIMING_SIGNALS)] = timer.stop(buf[:k, 0]).values
        log.push_block_wait(buf[:k])
        clock.advance(k)
        left -= k
        if progress is not None:
            progress(clock.now, step.name)
        if fired:
            return True
    return False


def cyclogram_horizon_s(path: str | Path) -> float:
    """Upper bound of a cyclogram's duration [s] (for progress bars); 0 if unknown."""
    try:
        cyc = load_cyclogram(path, model_signals())
    except ConfigError:
        return 0.0
    total = 0.0
    for s in cyc.steps:
        total += (s.duration_s if s.duration_s is not None else (s.timeout_s or 0.0))
    return total


def simulate_command(args) -> int:
    """``rig simulate`` of an A7V/ZM44 + KES stand cyclogram as parsed by the CLI: a progress bar on a
    terminal, a line on the log written, how each step ended; the exit code."""
    from rig.run_console import steps_and_exit

    horizon = cyclogram_horizon_s(args.cyclogram)
    if args.quiet or not sys.stderr.isatty() and not args.progress:
        res = simulate(args.cyclogram, args.out, stand_config=args.stand_config, dt=args.dt,
                       log_precision=args.log_precision)
    else:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(TextColumn("[bold]{task.fields[step]:<16}"), BarColumn(),
                      TextColumn("{task.completed:7.1f} s simulated"), TimeElapsedColumn(),
                      transient=False) as bar:
            task = bar.add_task("simulate", total=horizon or None, step="")

            def progress(t: float, step: str) -> None:
                bar.update(task, completed=t, step=step)

            res = simulate(args.cyclogram, args.out, stand_config=args.stand_config, dt=args.dt,
                           progress=progress, log_precision=args.log_precision)
            bar.update(task, total=res.sim_time_s, completed=res.sim_time_s)
    print(f"wrote {res.log_path} ({res.log_path.stat().st_size / 1e6:.2f} MB): "
          f"{res.sim_time_s:.1f} s simulated in {res.wall_time_s:.2f} s "
          f"({res.realtime_factor:.0f}x real time), {res.reason}")
    return steps_and_exit(res)
