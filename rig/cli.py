"""The ``rig`` command.

Exit codes (DESIGN.md): 0 success; 1 the run completed but a check or limit
failed; 2 bad input (config, cyclogram, arguments) with a message naming the
file, line and field; 3 hardware or communication failure.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from foundation.errors import ConfigError, RigError


def _cpu_arg(text: str) -> int | None:
    """``--cpu``: a CPU number, ``auto`` or ``none`` (:func:`realtime.os_tuning.loop_cpu`)."""
    from realtime.os_tuning import loop_cpu

    try:
        return loop_cpu(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _steps_and_exit(res) -> int:
    """Print how each step ended; exit code 0, or 1 when a step failed or the run tripped."""
    for s in res.steps_done:
        print(f"  {s['name']:<16} {s['t_start']:8.3f} .. {s['t_end']:8.3f} s  ({s['end']})")
    return 0 if res.ok else 1


def _cmd_simulate(args: argparse.Namespace) -> int:
    from rig.bus_simulate import is_bus_scenario, main_simulate_bus

    if is_bus_scenario(args.cyclogram):          # `vehicle:` at the top: the city bus model
        return main_simulate_bus(args)
    from rig.kes_run import is_kes_cyclogram

    if is_kes_cyclogram(args.cyclogram):         # `stand: kes`: the flywheel characterisation stand
        return _simulate_kes(args)
    from rig.simulate import cyclogram_horizon_s, simulate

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
    return _steps_and_exit(res)


def _simulate_kes(args: argparse.Namespace) -> int:
    from rig.kes_run import simulate_kes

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
    return _steps_and_exit(res)


def _cmd_run(args: argparse.Namespace) -> int:
    from rig.run_setup import run_command

    from rig.run_console import RunConsole

    args.console = None if args.quiet else RunConsole()
    try:
        res = run_command(args)
    finally:
        if args.console is not None:
            args.console.close()
    print(f"wrote {res.log_path}: {res.sim_time_s:.2f} s in {res.ticks} ticks, {res.wall_time_s:.2f} s wall; "
          f"late ticks {res.late_ticks}, skipped {res.skipped_ticks}, log overflows {res.log_overflows}; "
          f"{res.reason}")
    if res.trip is not None:
        print(f"TRIPPED: {res.trip.cause}. The stand was left in its safe state "
              f"({_after_cause(res.reason, res.trip.cause)}); the log is {res.log_path}; "
              f"`rig review {res.log_path}` shows what led to it", file=sys.stderr)
    return _steps_and_exit(res)


def _after_cause(reason: str, cause: str) -> str:
    """What the run's reason says after the trip's cause ("safe after 3.2 s", "flywheels still turning
    after 60 s", the latch)."""
    head = f"safety trip: {cause}"
    tail = reason[len(head):].lstrip("; ") if reason.startswith(head) else reason
    return tail or "safe state applied"


def _cmd_reset(args: argparse.Namespace) -> int:
    from rig.safe_stop import Latch
    from rig.simulate import load_stand

    if not args.ack.strip():
        raise ConfigError("<args>", None, "--ack", "the acknowledgement must say what was checked")
    from rig.kes_run import is_kes_cyclogram

    if is_kes_cyclogram(args.stand_config):     # the KES stand's file (`stand: kes`)
        from models.kes_stand_params import load_kes_stand_config

        latch = Latch(args.stand, load_kes_stand_config(args.stand_config).stand)
    else:
        latch = Latch(args.stand, load_stand(args.stand_config).stand)
    rec = latch.clear(args.ack.strip())
    if rec is None:
        print(f"the {latch.key} stand is not latched")
    else:
        print(f"cleared the latch of the {latch.key} stand: {rec.get('cause')} ({rec.get('utc')}, "
              f"log {rec.get('log')}); acknowledged: {args.ack.strip()}")
    return 0


def _cmd_review(args: argparse.Namespace) -> int:
    from rig.mcap_log import read_log
    from rig.review import format_summary, review_summary

    log = _read(args.log, read_log)
    summary = review_summary(log)
    if args.report:
        from rig.report import write_report

        path = write_report(log, summary, args.report)
        if not args.json:
            print(f"wrote {path} and {path.parent / 'summary.json'}")
    if args.json:
        print(json.dumps(summary, indent=1, allow_nan=False))
    else:
        print(format_summary(summary, brief=args.brief))
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from rig.export import export_log
    from rig.mcap_log import read_log

    log = _read(args.log, read_log)
    paths = export_log(log, args.format, args.out)
    print(f"wrote {len(paths)} file(s) to {args.out} ({args.format})" + (" (log was truncated)" if log.truncated else ""))
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    from rig.mcap_log import read_log
    from rig.plots import plot_stand_run

    log = _read(args.log, read_log)
    if log.metadata.get("run", {}).get("kind") == "bus":
        from rig.bus_plots import plot_bus_log

        print(f"wrote {plot_bus_log(args.log, args.out)}")
        return 0
    path = plot_stand_run(log, args.out)
    print(f"wrote {path}")
    return 0


def _cmd_emulate(args: argparse.Namespace) -> int:
    """Run the stand emulator in this process until SIGINT/SIGTERM or --duration.

    The stand file's ``stand:`` key picks the emulator: ``kes`` the KES flywheel stand
    (sim_hw/kes_emulator.py, default files config/can/kes.dbc and config/modbus/kes.yaml),
    anything else the A7V/ZM44 + KES stand (sim_hw/emulator.py, config/can/a7v_zm44_kes.dbc and
    config/modbus/a7v_zm44_kes.yaml).
    """
    import logging
    import signal

    from foundation.config_loader import load_yaml
    from sim_hw.faults import FaultSwitches, load_fault_file

    try:
        kes = load_yaml(args.stand_config)[0].get("stand") == "kes"
    except ConfigError:
        kes = False                        # the A7V path below reports the bad file, as it always did
    if kes:
        from sim_hw.kes_faults import KesFaultSwitches as switches
    else:
        switches = FaultSwitches
    specs = (load_fault_file(args.faults, switches.parse) if args.faults else []) + list(args.fault or ())
    faults = switches(specs)               # bad specs: ConfigError before anything starts
    from drivers.can_codec import CanCodec
    from drivers.modbus_map import load_register_map

    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="rig emulate: %(levelname)s %(message)s")
    root = Path(__file__).resolve().parents[1] / "config"
    if kes:
        from drivers.kes_stand_profile import kes_codec, load_kes_register_map
        from models.kes_stand_params import load_kes_stand_config
        from sim_hw.kes_emulator import KesEmulator as emulator

        cfg = load_kes_stand_config(args.stand_config)
        codec = kes_codec(args.dbc)
        rmap = load_kes_register_map(args.register_map)
    else:
        from rig.simulate import load_stand
        from sim_hw.emulator import Emulator as emulator

        cfg = load_stand(args.stand_config)
        codec = CanCodec(args.dbc or root / "can" / "a7v_zm44_kes.dbc")
        rmap = load_register_map(args.register_map or root / "modbus" / "a7v_zm44_kes.yaml")
    if args.duration is not None and not args.duration > 0:    # after the files: all checked with --duration 0
        raise ConfigError("<args>", None, "--duration", f"must be > 0 s, got {args.duration:g}")
    if args.modbus_port is not None and not 0 <= args.modbus_port <= 65535:
        raise ConfigError("<args>", None, "--modbus-port", f"must be 0..65535, got {args.modbus_port}")
    emu = emulator(cfg, codec, rmap, args.can_channel, args.modbus_port, faults,
                   can_interface=args.can_interface)

    def stop(signum, _frame):
        emu.request_stop()

    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        emu.start()
        emu.run(args.duration)
    finally:
        emu.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


def _read(path: str, read_log):
    if not Path(path).is_file():
        raise ConfigError(path, None, "LOG", "no such log file")
    try:
        return read_log(path)
    except ValueError as exc:
        raise ConfigError(path, None, "LOG", str(exc)) from None


LOG_PRECISIONS = ("float32", "float64")
LOG_PRECISION_HELP = ("float64: store every signal exactly; default: commands exactly, everything else as "
                      "float32 (relative rounding <= 6e-8, half the size)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rig", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("simulate", help="run a cyclogram on the stand model alone (stepped clock)")
    s.add_argument("cyclogram", help="cyclogram YAML, e.g. config/cyclograms/stand_regimes_ab.yaml")
    s.add_argument("--out", required=True, help="MCAP log to write")
    s.add_argument("--stand-config", help="stand YAML (default: config/stands/<stand>.yaml)")
    s.add_argument("--dt", type=float, default=1e-3, help="control tick [s] (default 0.001)")
    s.add_argument("--log-precision", choices=LOG_PRECISIONS, help=LOG_PRECISION_HELP)
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--progress", action="store_true", help="progress bar even when not on a terminal")
    s.set_defaults(func=_cmd_simulate)

    ru = sub.add_parser("run", help="run a cyclogram against a stand (emulated, lab, or --fast in-process)")
    ru.add_argument("cyclogram")
    ru.add_argument("--out", required=True, help="MCAP log to write")
    ru.add_argument("--stand", choices=("emulated", "lab"), default="emulated")
    ru.add_argument("--stand-config", help="stand YAML (default: config/stands/<stand>.yaml)")
    ru.add_argument("--fast", action="store_true", help="the in-process model on the stepped clock")
    ru.add_argument("--quiet", action="store_true",
                    help="no status line (on a terminal) or step lines (elsewhere) while the run goes on")
    ru.add_argument("--log-precision", choices=LOG_PRECISIONS, help=LOG_PRECISION_HELP)
    ru.add_argument("--fault", action="append", metavar="SPEC", help="emulator fault switch (see rig emulate)")
    ru.add_argument("--faults", metavar="FILE", help="emulator fault switches from a YAML file (see rig emulate)")
    ru.add_argument("--can-interface", default="socketcan", help="lab: python-can interface")
    ru.add_argument("--can-channel", default="can0", help="lab: CAN channel")
    ru.add_argument("--max-signal-age", type=float, default=0.1, help="oldest measurement the run accepts [s]")
    ru.add_argument("--safe-wait", type=float, default=2400.0, metavar="S",
                    help="after a safe stop, wait at most S seconds for the flywheels to slow down (default 2400)")
    ru.add_argument("--overrun", choices=("skip", "catch_up"), default="skip",
                    help="a late tick: skip the missed deadlines (count them) or run them back to back")
    ru.add_argument("--max-overruns", type=int, default=0, metavar="N",
                    help="abort after N consecutive overruns (default 0: never)")
    ru.add_argument("--cpu", type=_cpu_arg, default="auto", metavar="N|auto|none",
                    help="pin the loop to CPU N, the helpers off it (when permitted); default auto: the last "
                         "CPU when there are two or more")
    ru.add_argument("--fifo", type=int, default=0, metavar="PRIO",
                    help="SCHED_FIFO at this priority and locked memory (when permitted; default off)")
    ru.add_argument("--tick", choices=("compiled", "python"), default="compiled",
                    help="wall clock: run the ticks in one compiled loop that returns to Python only for "
                         "events (default), or tick by tick in Python (the reference; also where a stand "
                         "or its supervisor has no kernels)")
    ru.add_argument("--live", nargs="?", const="rrd", metavar="URL",
                    help="decimated live traces to rerun: a headless LOG.rrd beside the log (default), "
                         "or a viewer's gRPC URL (e.g. rerun+http://127.0.0.1:9876/proxy)")
    ru.set_defaults(func=_cmd_run)

    r = sub.add_parser("review", help="summarise a run log (also a truncated one)")
    r.add_argument("log")
    r.add_argument("--json", action="store_true", help="one JSON object on stdout")
    r.add_argument("--brief", action="store_true", help="text without the per-signal table")
    r.add_argument("--report", metavar="DIR", help="also write DIR/index.html (self-contained) and DIR/summary.json")
    r.set_defaults(func=_cmd_review)

    e = sub.add_parser("export", help="export a run log")
    e.add_argument("log")
    e.add_argument("--format", default="csv", help="csv (a directory), mdf4 (an .mf4 file, asammdf) or "
                                                   "parquet (a directory, pyarrow)")
    e.add_argument("--out", required=True, help="output directory")
    e.set_defaults(func=_cmd_export)

    em = sub.add_parser("emulate", help="run the stand emulator (CAN + Modbus, real time) on its own")
    em.add_argument("--stand-config", required=True,
                    help="stand YAML: config/stands/a7v_zm44_kes.yaml or config/stands/kes.yaml (its `stand:` "
                         "key picks the emulator)")
    em.add_argument("--can-interface", default="rig_unix", help="python-can interface (default rig_unix)")
    em.add_argument("--can-channel", default="rig0", help="CAN channel (rig_unix: a name or an absolute directory)")
    em.add_argument("--modbus-port", type=int, default=None,
                    help="Modbus TCP port on 127.0.0.1 (default: the register map's; 0: a free port)")
    em.add_argument("--faults", metavar="FILE", help="YAML file with a list 'faults: [SPEC, ...]'")
    em.add_argument("--fault", action="append", metavar="SPEC",
                    help="fault switch, repeatable: can_drop=0.1, freeze=hst/pressure, bias=hst/pressure:2e5, "
                         "latency=em/speed:0.02, modbus_silence, modbus_exception=4, overpressure, overspeed, estop; "
                         "KES stand also: vacuum_loss, bearing_overheat=W, vibration_rise=m/s, brake_failure=share, "
                         "containment_open (sensors kes/speed, kes/housing_pressure, ...)")
    em.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: run until signalled)")
    em.add_argument("--dbc", help="DBC file (default config/can/<stand>.dbc: a7v_zm44_kes.dbc or kes.dbc)")
    em.add_argument("--register-map", help="Modbus register map (default config/modbus/<stand>.yaml)")
    em.set_defaults(func=_cmd_emulate)

    rs = sub.add_parser("reset", help="acknowledge a safe stop: clear the stand's latch (rig/safe_stop.py)")
    rs.add_argument("--stand", choices=("emulated", "lab"), default="emulated")
    rs.add_argument("--stand-config", default=str(Path(__file__).resolve().parent.parent / "config" / "stands"
                                                  / "a7v_zm44_kes.yaml"), help="stand YAML")
    rs.add_argument("--ack", required=True, metavar="TEXT", help="what the operator checked (kept in the history)")
    rs.set_defaults(func=_cmd_reset)

    pl = sub.add_parser("plot", help="plot a stand run like Fig. 8 of seed 000 (PNG)")
    pl.add_argument("log")
    pl.add_argument("--out", required=True, help="PNG file to write")
    pl.set_defaults(func=_cmd_plot)

    from rig.characterise_kes import add_characterise_parser
    add_characterise_parser(sub)
    from rig.compare import add_compare_parser
    from rig.replay import add_replay_parser
    from rig.fault_campaign import add_faults_parser
    from rig.recovery_sweep import add_sweep_parser
    from rig.scale import add_scale_parser

    add_sweep_parser(sub)
    add_scale_parser(sub)
    add_faults_parser(sub)
    add_compare_parser(sub)
    add_replay_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    from foundation.analytics import disable_usage_analytics

    disable_usage_analytics()                 # rerun's usage analytics off here and in every child
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ConfigError as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except RigError as exc:
        print(f"rig: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("rig: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:          # e.g. `rig review LOG | head`
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
