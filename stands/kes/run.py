"""``rig run`` and ``rig simulate`` for cyclograms of the KES stand (``stand: kes``).

The KES stand (``config/stands/kes.yaml``: the bus-scale flywheel of seed 000,
Table 1, on a drive with a torque transducer, a brake and a vacuum housing)
runs through the same loop as the A7V stand (:func:`rig.run.run_cyclogram`),
with its own parts:

* the stand: ``--fast`` and ``rig simulate``:
  :class:`stands.kes.stepped_stand.KesSteppedStand` (the emulator's plant,
  sensors and own supervision on the stepped clock, seeded); ``--stand
  emulated``: ``rig emulate`` with the KES stand file as a child process and
  :class:`drivers.wire_stand.WireStand` with the KES profile, DBC
  (``config/can/kes.dbc``) and register map (``config/modbus/kes.yaml``);
  ``--stand lab``: the same driver against the real stand;
* the supervisor: :class:`stands.kes.supervisor.KesSupervisor` (overspeed with a
  predictive kinetic-energy margin, vacuum, bearing temperatures, vibration,
  containment, brake power, signal ages);
* the safe stop: drive off, then :class:`stands.kes.safe_stop.KesSafeStopPolicy`
  every tick: the brake within its rated power and energy, or the rotor
  coasts in vacuum.

``rig simulate`` of a KES cyclogram is the ``--fast`` run (the KES model has no
separate model-only loop: its plant is cheap, and the emulator's sensors are
what a characterisation has to cope with); its log has the same channels.
"""
from __future__ import annotations

import sys
from pathlib import Path

from rig.cyclogram import load_cyclogram
from foundation.errors import ConfigError
from rig.run import RunResult, run_cyclogram

ROOT = Path(__file__).resolve().parents[2]
KES_DBC = ROOT / "config" / "can" / "kes.dbc"
KES_MAP = ROOT / "config" / "modbus" / "kes.yaml"

__all__ = ["run_kes_command", "simulate_kes", "simulate_kes_command"]


def _prepare(args):
    """The cyclogram, stand file and config, everything checked before anything starts (exit 2)."""
    from stands.kes.signals import KES_STAND_SIGNALS
    from stands.kes.params import load_kes_stand_config
    from rig.envelope import check_envelope
    from rig.simulate import check_stand_matches, resolve_stand_config

    cyc = load_cyclogram(args.cyclogram, KES_STAND_SIGNALS)
    stand_path = resolve_stand_config(cyc, getattr(args, "stand_config", None))
    cfg = load_kes_stand_config(stand_path)
    check_stand_matches(cyc, stand_path, cfg)
    check_envelope(cyc, cfg)
    safe_wait = getattr(args, "safe_wait", 2400.0)
    if not safe_wait >= 0:
        raise ConfigError("<args>", None, "--safe-wait", f"must be >= 0 s, got {safe_wait:g}")
    return cyc, stand_path, cfg


def parse_kes_fault_spec(spec: str) -> tuple[str, str | None, float]:
    """One fault spec of the KES stand (:mod:`stands.kes.faults`): ``(kind, sensor or None, value)``."""
    from sim_hw.faults import parse_fault_spec
    from stands.kes.faults import KesFaultSwitches as F
    from stands.kes.stepped_stand import EXTRA_FAULTS

    return parse_fault_spec(spec, sensors=F.SENSORS, flags=F.FLAGS + tuple(EXTRA_FAULTS), values=F.VALUE_FAULTS,
                            examples=F.EXAMPLES)


def _fault_specs(args) -> list[str]:
    from sim_hw.faults import load_fault_file

    specs = (load_fault_file(args.faults) if getattr(args, "faults", None) else []) + list(
        getattr(args, "fault", None) or ())
    for spec in specs:
        parse_kes_fault_spec(spec)            # a bad spec: exit 2 before anything starts
    return specs


def _stepped(cfg, specs: list[str], seed: int):
    from stands.kes.stepped_stand import KesSteppedStand

    stand = KesSteppedStand(cfg, seed=seed)
    for spec in specs:
        stand.inject(0.0, *parse_kes_fault_spec(spec))
    return stand


def _supervisor(cfg, stand, cyc, max_age_s: float | None = None):
    from stands.kes.supervisor import KesSupervisor

    watched = tuple(sorted({t.signal for s in cyc.steps if s.until for t in s.until.terms}))
    return KesSupervisor(cfg, tuple(s.name for s in stand.measured), watched, max_age_s=max_age_s)


def run_kes_command(args) -> RunResult:
    """Carry out ``rig run`` for a KES cyclogram as parsed by the CLI (see the module docstring)."""
    from stands.kes.safe_stop import KesSafeStopPolicy
    from rig.safe_stop import Latch
    from rig.simulate import provenance

    cyc, stand_path, cfg = _prepare(args)
    specs = _fault_specs(args)
    live = None
    if args.live:
        live = {"rrd": str(Path(args.out).with_suffix(".rrd"))} if args.live == "rrd" else {"grpc": args.live}
    files = {"stand_config": stand_path, "cyclogram": cyc.path, "dbc": KES_DBC}
    common = dict(live=live, stand_config=cfg, safe_wait_max_s=args.safe_wait, log_precision=args.log_precision,
                  safe_policy=KesSafeStopPolicy(cfg), progress=getattr(args, "console", None))
    if args.fast:
        stand = _stepped(cfg, specs, seed=1)
        md = {"provenance": provenance(files),
              "run": {"stand": "KES model with the emulator's sensors (in-process)", "seed": "1", "kind": "kes"}}
        with stand:
            return run_cyclogram(stand, cyc, args.out, clock="stepped", safety=_supervisor(cfg, stand, cyc),
                                 metadata=md, **common)
    from realtime.wall_clock import OverrunPolicy
    from stands.kes.profile import kes_codec, load_kes_register_map
    from drivers.wire_stand import WireStand
    from rig.run_setup import compiled_tick, emulator_process

    overrun = OverrunPolicy(args.overrun, args.max_overruns)
    codec, rmap = kes_codec(KES_DBC), load_kes_register_map(KES_MAP)
    files["register_map"] = KES_MAP
    md = {"provenance": provenance(files), "run": {"kind": "kes"}}
    latch = Latch(args.stand, cfg.stand)
    latch.check()                             # a safe stop nobody acknowledged: exit 3 before anything starts
    rt = dict(overrun=overrun, cpu=args.cpu, fifo_priority=args.fifo, compiled=compiled_tick(args))
    if args.stand == "emulated":
        with emulator_process(stand_path, specs) as emu:
            md["run"] = {"stand": f"emulated KES stand (pid {emu['pid']})", "kind": "kes"}
            stand = WireStand(cfg, codec, rmap, can_interface="rig_unix", can_channel=emu["can_channel"],
                              modbus_port=int(emu["modbus_port"]))
            with stand:
                safety = _supervisor(cfg, stand, cyc, args.max_signal_age)
                res = run_cyclogram(stand, cyc, args.out, clock="wall", safety=safety, metadata=md,
                                    rt_helpers=(int(emu["pid"]),), **rt, **common)
    else:
        md["run"] = {"stand": f"lab KES stand ({args.can_interface}:{args.can_channel})", "kind": "kes"}
        stand = WireStand(cfg, codec, rmap, can_interface=args.can_interface, can_channel=args.can_channel)
        with stand:
            safety = _supervisor(cfg, stand, cyc, args.max_signal_age)
            res = run_cyclogram(stand, cyc, args.out, clock="wall", safety=safety, metadata=md, **rt, **common)
    from rig.run_setup import latch_after_trip

    return latch_after_trip(latch, res)


def simulate_kes(args, progress=None) -> RunResult:
    """``rig simulate`` of a KES cyclogram: the stepped run of :func:`run_kes_command` (``--fast``)."""
    from stands.kes.safe_stop import KesSafeStopPolicy
    from rig.simulate import provenance

    cyc, stand_path, cfg = _prepare(args)
    stand = _stepped(cfg, [], seed=1)
    md = {"provenance": provenance({"stand_config": stand_path, "cyclogram": cyc.path, "dbc": KES_DBC}),
          "run": {"stand": "KES model with the emulator's sensors (in-process)", "seed": "1",
                  "kind": "kes"}}
    with stand:
        return run_cyclogram(stand, cyc, args.out, clock="stepped", safety=_supervisor(cfg, stand, cyc),
                             metadata=md, stand_config=cfg, progress=progress,
                             log_precision=getattr(args, "log_precision", None),
                             safe_policy=KesSafeStopPolicy(cfg))


def simulate_kes_command(args) -> int:
    """``rig simulate`` of a KES cyclogram as parsed by the CLI; the exit code."""
    from rig.run_console import steps_and_exit

    args.safe_wait = 2400.0
    if args.quiet or not sys.stderr.isatty() and not args.progress:
        res = simulate_kes(args)
    else:
        from rich.progress import Progress, TextColumn, TimeElapsedColumn

        with Progress(TextColumn("[bold]{task.fields[step]:<24}"), TextColumn("{task.completed:8.1f} s simulated"),
                      TimeElapsedColumn(), transient=False) as bar:
            task = bar.add_task("simulate", total=None, step="")
            res = simulate_kes(args, progress=lambda t, step, *_: bar.update(task, completed=t, step=step))
    print(f"wrote {res.log_path} ({res.log_path.stat().st_size / 1e6:.2f} MB): {res.sim_time_s:.1f} s simulated "
          f"in {res.wall_time_s:.2f} s ({res.sim_time_s / max(res.wall_time_s, 1e-9):.0f}x real time), {res.reason}")
    return steps_and_exit(res)
