"""Replaying a log of the A7V/ZM44 + KES stand (its ``replay_kind``, ``replay_stepped`` and ``replay_wall``
parts; rig/replay.py compares): ``rig simulate`` and ``rig run --fast`` logs run again bit for bit, a
wall-clock log drives :class:`drivers.model_stand.ModelStand` with the log's own commands."""
from __future__ import annotations

import contextlib
import math
from pathlib import Path

import numpy as np

from foundation.errors import ConfigError
from rig.mcap_reader import ChannelData, LogData
from rig.replay import logged_run_args

ROOT = Path(__file__).resolve().parents[2]


def a7v_replay_kind(run: dict) -> tuple[str, str]:
    """A stepped log's kind: ``rig run --fast`` (the in-process model stand) or ``rig simulate``."""
    if str(run.get("stand", "")).startswith("model"):
        return "run_fast", "rig run --fast"
    return "simulate", "rig simulate"


def a7v_replay_stepped(kind: str, log: LogData, files: dict[str, str], out: Path, precision: str | None) -> list[str]:
    """Run the logged ``rig simulate`` or ``rig run --fast`` again into ``out``; notes on what may differ."""
    run, notes = log.metadata.get("run", {}), []
    if kind == "simulate":
        from rig.simulate import simulate
        simulate(files["cyclogram"], out, stand_config=files["stand_config"], dt=float(run.get("dt_s", 1e-3)),
                 log_precision=precision)
        return notes
    from rig.a7v_run import run_a7v_command
    args, ok = logged_run_args(run.get("command", ""), {"cyclogram": files["cyclogram"], "out": str(out),
                               "stand_config": files["stand_config"], "fast": True, "live": None})
    if not ok:
        notes.append("the logged command line could not be read back: `rig run` options at their defaults")
    if args.fault or args.faults:
        notes.append("fault switches of the logged command: " + " ".join((args.fault or []) + [args.faults or ""]))
    run_a7v_command(args)
    return notes


def a7v_replay_wall(log: LogData, files: dict, n: int, dt: float, period: np.ndarray
                    ) -> tuple[dict[str, ChannelData], dict[str, dict], list[str]]:
    """The stand model driven open loop by the log's own /commands, advanced by ``period`` plant ticks per
    row: its /measurements, per-signal tolerances (a DBC bit, the frame's cycle), notes."""
    from drivers.model_stand import ModelStand
    from rig.simulate import load_stand
    meas, cmds = log.channels["/measurements"], log.channels["/commands"]
    run = log.metadata["run"]
    stand = ModelStand(load_stand(files["stand_config"]), dt)
    names = [s.name for s in stand.measured]
    cmd_names = [c for c in cmds.signals if c in {s.name for s in stand.commands}]
    cmd_vals = cmds.values[:n, [cmds.signals.index(c) for c in cmd_names]]
    values = np.empty((n, len(names)))
    with stand:
        stand.activate()
        for k in range(n):
            values[k] = stand.read(0.0, period[k] * dt).table.values
            stand.write(0.0, dt, dict(zip(cmd_names, cmd_vals[k].tolist())))
    rep = {"/measurements": ChannelData("/measurements", names, dict(meas.units), meas.t[:n].copy(),
                                        meas.as_stored(values), meas.precision)}
    per: dict[str, dict] = {}
    with contextlib.suppress(ConfigError, OSError):
        from drivers.can_codec import CanCodec
        codec = CanCodec(files.get("dbc") or ROOT / "config" / "can" / "a7v_zm44_kes.dbc")
        for name in names:
            with contextlib.suppress(KeyError):
                sig = codec.signal(name)
                per[name] = {"quantum": sig.resolution_si,
                             "frame_ticks": int(math.ceil((codec.cycle_time_s(sig.frame) or 0.0) / dt))}
    notes = [f"wall clock: the stand model driven open loop by the log's own /commands from its initial state, "
             f"{int(period.sum() - n)} extra plant ticks for late and skipped ticks; not replayed: stalls of the "
             "stand side, its I/O controller, emulator fault switches"]
    args, _ok = logged_run_args(run.get("command", ""), {})
    if args.fault or args.faults:
        notes.append("the logged run had emulator fault switches: not replayed, expect divergence")
    return rep, per, notes
