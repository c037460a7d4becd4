"""Replaying a log of the KES stand (its ``replay_kind``, ``replay_stepped`` and ``replay_wall`` parts;
rig/replay.py compares): ``rig simulate`` and ``rig run --fast`` of a KES cyclogram are the same stepped
run, a wall-clock log drives the KES model with the log's own commands."""
from __future__ import annotations

import argparse
import contextlib
import math
from pathlib import Path

import numpy as np

from foundation.errors import ConfigError
from rig.mcap_reader import ChannelData, LogData
from rig.replay import logged_run_args


def kes_replay_kind(run: dict) -> tuple[str, str]:
    """Every stepped KES log is one kind: the stepped run of stands/kes/run.py."""
    return "kes", "KES stand, stepped"


def kes_replay_stepped(kind: str, log: LogData, files: dict[str, str], out: Path, precision: str | None) -> list[str]:
    """Run the logged stepped KES run again into ``out``; notes on what may differ."""
    from stands.kes.run import simulate_kes
    run, notes = log.metadata.get("run", {}), []
    args, _ok = logged_run_args(run.get("command", ""), {})
    if args.fault or args.faults:
        notes.append("fault switches of the logged command are not replayed: " + " ".join(
            (args.fault or []) + [args.faults or ""]))
    simulate_kes(argparse.Namespace(cyclogram=files["cyclogram"], out=str(out), stand_config=files["stand_config"],
                                    log_precision=precision, safe_wait=2400.0))
    return notes


def kes_replay_wall(log: LogData, files: dict, n: int, dt: float, period: np.ndarray
                    ) -> tuple[dict[str, ChannelData], dict[str, dict], list[str]]:
    """A KES stand's wall-clock log: the KES model driven open loop by the log's own /commands, advanced by
    the plant ticks of :func:`rig.replay.plant_periods`, from the log's first measured state."""
    from stands.kes.model import COL, COMMANDS, KesStandModel
    from stands.kes.review import COMPARED, _cfg, _first

    meas, cmds = log.channels["/measurements"], log.channels["/commands"]
    cfg = _cfg(log)
    model = KesStandModel(cfg, dt)
    t_amb = cfg.bearings.ambient_temperature_K
    model.reset(max(_first(meas, "kes/speed", 0.0), 0.0), _first(meas, "kes/housing_pressure", None)
                if "kes/housing_pressure" in meas.signals else None,
                (_first(meas, "kes/bearing_temp_de", t_amb), _first(meas, "kes/bearing_temp_nde", t_amb)))
    names = [nm for nm, _s, _u in COMPARED if nm in meas.signals]
    cols = [COL[nm] for nm in names]
    cmd_names = [c for c in COMMANDS if c in cmds.signals]
    cmd_vals = np.nan_to_num(cmds.values[:n, [cmds.signals.index(c) for c in cmd_names]])
    values = np.empty((n, len(names)))
    row = model.initial_row()
    buf = np.zeros((max(int(period.max(initial=1)), 1), len(COL)))
    for k in range(n):
        if period[k] > 0:
            row = model.advance(int(period[k]), out=buf)[-1]
        values[k] = row[cols]
        model.set_inputs(dict(zip(cmd_names, cmd_vals[k].tolist())))    # the row's commands: from the next tick
    rep = {"/measurements": ChannelData("/measurements", names, dict(meas.units), meas.t[:n].copy(),
                                        meas.as_stored(values), meas.precision)}
    # per signal: 6 sigma of the sensor's noise plus a bit of the DBC and of the sensor (the model has neither),
    # and the signal's frame period as lag
    from stands.kes.profile import kes_codec
    from stands.kes.params import load_kes_stand_config, sensor_noise
    from stands.kes.review import _stand_file

    noise = sensor_noise(load_kes_stand_config(_stand_file(log)))
    per: dict[str, dict] = {}
    with contextlib.suppress(ConfigError, OSError, KeyError):
        codec = kes_codec()
        for name in names:
            sig = codec.signal(name)
            std, res = noise.get(name, (0.0, 0.0))
            per[name] = {"quantum": 6.0 * std + res + sig.resolution_si,
                         "frame_ticks": int(math.ceil((codec.cycle_time_s(sig.frame) or 0.0) / dt))}
    notes = [f"wall clock: the KES stand model driven open loop by the log's own /commands from its first measured "
             f"state, without sensor noise (allowed: 6 sigma of each sensor's), {int(period.sum() - n)} extra plant "
             "ticks for late and skipped ticks; not replayed: stalls of the stand side, its I/O controller, "
             "emulator fault switches"]
    return rep, per, notes
