"""Setting up ``rig run``: the cyclogram's stand runs it (its ``run`` part, foundation/stand_registry.py);
what every stand's run shares lives here: the emulator child process, the tick choice, the latch after a
safe stop.
"""
from __future__ import annotations

import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from rig.run import RunResult
from rig.safe_stop import Latch
from sim_hw.launcher import EmulatorProcess


@contextmanager
def emulator_process(stand_config: Path, faults: list[str], timeout_s: float = 120.0,
                     faults_file: str | None = None) -> Iterator[dict]:
    """Start ``rig emulate`` on a private channel and a free port; yield its ready event (and pid)."""
    chan = Path(tempfile.mkdtemp(prefix="rig-can-"))
    emu = EmulatorProcess(stand_config, str(chan), faults=faults, faults_file=faults_file)
    try:
        ready = dict(emu.wait_ready(timeout_s))
        ready.setdefault("can_channel", str(chan))
        ready["pid"] = emu.pid
        yield ready
    finally:
        emu.stop()
        shutil.rmtree(chan, ignore_errors=True)


def run_command(args) -> RunResult:
    """Carry out ``rig run`` as parsed by the CLI: the cyclogram's stand (its ``stand:`` key) runs it."""
    from foundation.stand_registry import stand_of_file

    return stand_of_file(args.cyclogram).part("run")(args)


def compiled_tick(args) -> bool:
    """``rig run --tick``: the compiled loop (default) or the Python tick."""
    return getattr(args, "tick", "compiled") == "compiled"


def latch_after_trip(latch: Latch, res: RunResult) -> RunResult:
    """A run that ended in a safe stop latches its stand (rig/safe_stop.py)."""
    if res.trip is not None:
        latch.set(res.trip, res.log_path)
        res.reason += f"; the stand is latched until `rig reset --ack TEXT` ({latch.path})"
    return res
