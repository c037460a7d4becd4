"""The ``rig`` command.

Exit codes (DESIGN.md): 0 success; 1 the run completed but a check or limit
failed; 2 bad input (config, cyclogram, arguments) with a message naming the
file, line and field; 3 hardware or communication failure.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from foundation.errors import ConfigError, RigError
from rig.run_args import add_run_parser, add_simulate_parser


def _cmd_simulate(args: argparse.Namespace) -> int:
    from rig.bus_simulate import is_bus_scenario, main_simulate_bus

    if is_bus_scenario(args.cyclogram):          # `vehicle:` at the top: the city bus model
        return main_simulate_bus(args)
    from foundation.stand_registry import stand_of_file

    return stand_of_file(args.cyclogram).part("simulate")(args)


def _cmd_run(args: argparse.Namespace) -> int:
    from rig.run_setup import run_command

    from rig.run_console import RunConsole, steps_and_exit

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
    return steps_and_exit(res)


def _after_cause(reason: str, cause: str) -> str:
    """What the run's reason says after the trip's cause ("safe after 3.2 s", "flywheels still turning
    after 60 s", the latch)."""
    head = f"safety trip: {cause}"
    tail = reason[len(head):].lstrip("; ") if reason.startswith(head) else reason
    return tail or "safe state applied"


def _cmd_reset(args: argparse.Namespace) -> int:
    from rig.safe_stop import Latch

    if not args.ack.strip():
        raise ConfigError("<args>", None, "--ack", "the acknowledgement must say what was checked")
    from foundation.stand_registry import stand_of_file

    latch = Latch(args.stand, stand_of_file(args.stand_config).part("load_config")(args.stand_config).stand)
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
    from foundation.stand_registry import stand_of_log
    from rig.mcap_log import read_log

    log = _read(args.log, read_log)
    if log.metadata.get("run", {}).get("kind") == "bus":
        from rig.bus_plots import plot_bus_log

        print(f"wrote {plot_bus_log(args.log, args.out)}")
        return 0
    kind = stand_of_log(log.metadata)
    if kind is None:
        raise ConfigError(args.log, None, "metadata.run", "no registered stand wrote this log: nothing to plot it with")
    print(f"wrote {kind.part('plot')(log, args.out)}")
    return 0


def _cmd_emulate(args: argparse.Namespace) -> int:
    """Run the stand emulator in this process until SIGINT/SIGTERM or --duration.

    The stand file's ``stand:`` key picks the stand (foundation/stand_registry.py): its emulator, fault
    switches, and by default its DBC and register map.
    """
    import logging
    import signal

    from foundation.stand_registry import stand_of_file
    from sim_hw.faults import load_fault_file

    kind = stand_of_file(args.stand_config)
    switches = kind.part("fault_switches")
    specs = (load_fault_file(args.faults, switches.parse) if args.faults else []) + list(args.fault or ())
    faults = switches(specs)               # bad specs: ConfigError before anything starts
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="rig emulate: %(levelname)s %(message)s")
    cfg = kind.part("load_config")(args.stand_config)
    codec = kind.part("codec")(args.dbc or kind.path("dbc"))
    rmap = kind.part("register_map")(args.register_map or kind.path("register_map"))
    if args.duration is not None and not args.duration > 0:    # after the files: all checked with --duration 0
        raise ConfigError("<args>", None, "--duration", f"must be > 0 s, got {args.duration:g}")
    if args.modbus_port is not None and not 0 <= args.modbus_port <= 65535:
        raise ConfigError("<args>", None, "--modbus-port", f"must be 0..65535, got {args.modbus_port}")
    emu = kind.part("emulator")(cfg, codec, rmap, args.can_channel, args.modbus_port, faults,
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


def _cmd_stands(args: argparse.Namespace) -> int:
    """``rig stands``: the registered stands (foundation/stand_registry.py)."""
    from foundation.stand_registry import stand_kinds

    kinds = [k.describe() for k in stand_kinds().values()]
    if args.json:
        print(json.dumps({"stands": kinds}, indent=1))
        return 0
    for k in kinds:
        print(f"{k['name']}: {k['description']}")
        print(f"  config {k['config']}, DBC {k['dbc']}, register map {k['register_map']}")
        print("  cyclograms " + (", ".join(k["cyclograms"]) or "none"))
    return 0


def _read(path: str, read_log):
    if not Path(path).is_file():
        raise ConfigError(path, None, "LOG", "no such log file")
    try:
        return read_log(path)
    except ValueError as exc:
        raise ConfigError(path, None, "LOG", str(exc)) from None


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rig", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    add_simulate_parser(sub).set_defaults(func=_cmd_simulate)
    add_run_parser(sub).set_defaults(func=_cmd_run)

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

    st = sub.add_parser("stands", help="list the registered stands (name, files, cyclograms)")
    st.add_argument("--json", action="store_true", help="one JSON object on stdout")
    st.set_defaults(func=_cmd_stands)

    _add_characterise_parser(sub)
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


def _add_characterise_parser(sub) -> None:
    """``rig characterise TARGET``: every registered stand with a ``characterise`` part adds its targets."""
    from foundation.stand_registry import stand_kinds

    p = sub.add_parser("characterise", help="fit a component's loss law to stand logs",
                       description="Characterise a component from stand logs.")
    targets = p.add_subparsers(dest="target", metavar="TARGET", required=True)
    for kind in stand_kinds().values():
        if kind.has("characterise"):
            kind.part("characterise")(targets)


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


def characterise_main(argv: list[str] | None = None) -> int:
    """``rig characterise TARGET LOG...`` with ``argv`` starting at the target: the exit code."""
    return main(["characterise", *(sys.argv[1:] if argv is None else argv)])


if __name__ == "__main__":
    sys.exit(main())
