"""``rig emulate`` as a child process: started, waited for, stopped by its PID.

Used by ``rig run --stand emulated`` and by the tests that need an emulator
behind the wire.  The emulator prints one JSON object per line on stdout
(``{"event": "ready", "can_channel": ..., "modbus_port": ...}`` when it is up,
``{"event": "stopped", ...counters}`` at the end); two reader threads collect
those events and its stderr, so neither pipe can fill up and stall it.
If the process that started it dies, the emulator goes to its safe state
(the heartbeat stopped) and then exits by itself (``RIG_EMULATE_PARENT_PID``,
see sim_hw/emulator.py).

Usage analytics: importing this module sets ``RERUN_DISABLE_ANALYTICS=1``
and ``CI=1`` in ``os.environ`` where they are not set
(:func:`drivers.wire_io_process.disable_usage_analytics`): ``rig run``
imports it first, so the controller and every process it starts (emulator,
``rig-wire-io``, the logger that feeds rerun) inherit them; the emulator's
environment gets them in any case.  rerun-sdk 0.46 reads ``CI``, not
``RERUN_DISABLE_ANALYTICS``.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Iterable

from foundation.analytics import ANALYTICS_OFF_ENV, disable_usage_analytics
from foundation.errors import DriverError

ROOT = Path(__file__).resolve().parent.parent
disable_usage_analytics()        # the earliest point of `rig run`: everything it starts inherits it


class EmulatorProcess:
    """Start ``rig emulate`` on ``can_channel`` (rig_unix) and a Modbus port on 127.0.0.1.

    Args:
        stand_config: the stand YAML.
        can_channel: rig_unix channel (a name or an absolute directory).
        modbus_port: 0 picks a free port (reported in the ready event).
        faults: fault specs (``--fault``).
        faults_file: a YAML file of fault specs (``--faults``).
        extra: further arguments for ``rig emulate``.
    """

    def __init__(self, stand_config: str | Path, can_channel: str, *, modbus_port: int = 0,
                 faults: Iterable[str] = (), faults_file: str | Path | None = None,
                 extra: Iterable[str] = ()) -> None:
        cmd = [sys.executable, "-m", "rig.cli", "emulate", "--stand-config", str(stand_config),
               "--can-channel", str(can_channel), "--modbus-port", str(modbus_port), *extra]
        for f in faults:
            cmd += ["--fault", f]
        if faults_file:
            cmd += ["--faults", str(faults_file)]
        env = dict(os.environ, PYTHONUNBUFFERED="1", **ANALYTICS_OFF_ENV)
        env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
        # if this process dies (kill -9) the emulator goes safe on the lost heartbeat, then exits
        env["RIG_EMULATE_PARENT_PID"] = str(os.getpid())
        self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.events: list[dict] = []
        self.stderr: list[str] = []
        threading.Thread(target=self._read, args=(self.proc.stdout, True), daemon=True).start()
        threading.Thread(target=self._read, args=(self.proc.stderr, False), daemon=True).start()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self, stream, is_stdout: bool) -> None:
        for line in stream:
            if is_stdout:
                try:
                    self.events.append(json.loads(line))
                except ValueError:
                    pass
            else:
                self.stderr.append(line)

    def event(self, name: str) -> dict | None:
        """The first event of that name seen so far, or None."""
        return next((e for e in self.events if e.get("event") == name), None)

    def wait_ready(self, timeout_s: float = 120.0) -> dict:
        """The ready event (the first start may compile the model's kernels).

        Raises:
            DriverError: the emulator exited, or was not ready in time.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            ready = self.event("ready")
            if ready is not None:
                return ready
            if self.proc.poll() is not None:
                time.sleep(0.05)                 # let the reader threads take the last lines
                raise DriverError(f"the emulator exited with {self.proc.returncode}: "
                                  f"{''.join(self.stderr).strip()[-2000:]}")
            if time.monotonic() > deadline:
                self.stop()
                raise DriverError(f"the emulator was not ready within {timeout_s:g} s")
            time.sleep(0.05)

    def stop(self, timeout_s: float = 20.0) -> dict | None:
        """SIGTERM by PID and wait; return the 'stopped' event (None if it had to be killed)."""
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
                return None
        deadline = time.monotonic() + 2.0
        while self.event("stopped") is None and time.monotonic() < deadline:
            time.sleep(0.02)
        return self.event("stopped")
