"""The command lines of ``rig simulate`` and ``rig run``: the CLI adds them, :mod:`rig.replay` reads a
logged ``rig run`` command line back with the same parser."""
from __future__ import annotations

import argparse

from rig.log_process import LOG_PRECISIONS

LOG_PRECISION_HELP = ("float64: store every signal exactly; default: commands exactly, everything else as "
                      "float32 (relative rounding <= 6e-8, half the size)")


def _cpu_arg(text: str) -> int | None:
    """``--cpu``: a CPU number, ``auto`` or ``none`` (:func:`realtime.os_tuning.loop_cpu`)."""
    from realtime.os_tuning import loop_cpu

    try:
        return loop_cpu(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_simulate_parser(sub) -> argparse.ArgumentParser:
    """``rig simulate`` on the subparsers ``sub``; the caller sets its ``func``."""
    s = sub.add_parser("simulate", help="run a cyclogram on the stand model alone (stepped clock)")
    s.add_argument("cyclogram", help="cyclogram YAML, e.g. config/cyclograms/stand_regimes_ab.yaml")
    s.add_argument("--out", required=True, help="MCAP log to write")
    s.add_argument("--stand-config", help="stand YAML (default: config/stands/<stand>.yaml)")
    s.add_argument("--dt", type=float, default=1e-3, help="control tick [s] (default 0.001)")
    s.add_argument("--log-precision", choices=LOG_PRECISIONS, help=LOG_PRECISION_HELP)
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.add_argument("--progress", action="store_true", help="progress bar even when not on a terminal")
    return s


def add_run_parser(sub) -> argparse.ArgumentParser:
    """``rig run`` on the subparsers ``sub``; the caller sets its ``func``."""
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
    return ru


def run_parser() -> argparse.ArgumentParser:
    """A parser of ``run ...`` alone (no ``func``): what :mod:`rig.replay` reads a logged command line with."""
    p = argparse.ArgumentParser(prog="rig")
    add_run_parser(p.add_subparsers(dest="command", required=True))
    return p
