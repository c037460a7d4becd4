"""The generic part of a stand emulator: lifecycle, the wall-time loop, commands, watchdog, Modbus pushes.

:class:`EmulatorCore` is what every stand's emulator shares (the A7V stand's
:class:`sim_hw.emulator.Emulator`, the KES stand's
:class:`stands.kes.emulator.KesEmulator`); the behaviour is described in
sim_hw/emulator.py.  A subclass supplies the stand: its model
(:meth:`_make_model`, :meth:`_advance`, :meth:`_set_model`, :meth:`_model_command`; or, for one
compiled call per iteration, :meth:`_step`),
the names (:attr:`MODEL_COMMANDS`, :attr:`LATCHED_COMMANDS`, :attr:`ENABLE`,
:attr:`TRIPS`, :attr:`FLAGS`), and what it reports and does
(:meth:`_measurements`, :meth:`_status_values`, :meth:`_modbus_values`,
:meth:`_clamp_command`, :meth:`_apply_safe_state`).
"""
from __future__ import annotations

import gc
import json
import logging
import math
import os
import re
import stat
import threading
import time
from collections import Counter
from typing import Any, Callable, Iterable

import can
import numpy as np

from drivers.can_codec import CanCodec
from drivers.modbus_map import RegisterMap
from foundation.errors import DriverError
from sim_hw.faults import FaultSwitches
from drivers.wire_io import WarnLimiter
from realtime.os_tuning import TIMER_SLACK_NS, set_timer_slack
from sim_hw.emulator_can import CanSide
from sim_hw.modbus_server import ModbusServer

__all__ = ["EmulatorCore", "STATE", "heartbeat_timeout_s", "PARENT_ENV", "PARENT_POLL_S", "ORPHAN_LINGER_S",
           "STALL_NS", "HB_GRACE_S"]

log = logging.getLogger("sim_hw.emulator")

#: STAND_State value table of the DBC
STATE = {"Init": 0, "Standby": 1, "Active": 2, "SafeStop": 3, "Fault": 4}
STALL_NS = 10_000_000    # an iteration this late after the previous one is a stall
HB_GRACE_S = 0.02        # watchdog waits this long after an own stall
PARENT_ENV = "RIG_EMULATE_PARENT_PID"   # set by sim_hw.launcher: exit (safe first) when that parent is gone
PARENT_POLL_S = 0.1      # how often the loop checks its parent
ORPHAN_LINGER_S = 2.0    # in SafeStop this long after the parent went, then stop
_HB_TIMEOUT = re.compile(r"for\s+(\d+(?:\.\d+)?)\s*ms")


def _watched_parent() -> int | None:
    """The PID in ``RIG_EMULATE_PARENT_PID`` (the launcher's), or None (``rig emulate`` on its own)."""
    try:
        return int(os.environ[PARENT_ENV])
    except (KeyError, ValueError):
        return None


def heartbeat_timeout_s(codec: CanCodec) -> float:
    """The heartbeat timeout written in the DBC's RIG_Heartbeat comment ("... for 50 ms ...").

    Falls back to five cycle times if the comment gives none.
    """
    msg = codec.db.get_message_by_name("RIG_Heartbeat")
    m = _HB_TIMEOUT.search(msg.comment or "")
    if m:
        return float(m.group(1)) / 1000.0
    return 5.0 * (codec.cycle_time_s("RIG_Heartbeat") or 0.01)


class EmulatorCore(CanSide):
    """A stand's I/O controller and Modbus gateway around its model (subclass per stand, see the module docstring).

    Args:
        stand_cfg: Validated stand config.
        codec: The DBC codec.
        register_map: The Modbus register map.
        can_channel: python-can channel (for ``rig_unix`` a name or an absolute directory).
        modbus_port: TCP port; ``None`` the map's; ``0`` a free one (see :attr:`modbus_address`).
        faults: Fault switches, or a list of fault specs (config); default none on.
        can_interface: python-can interface name (``rig_unix`` here; ``socketcan`` ...).
        dt: Model tick [s].
        catchup_cap_s: Longest gap integrated in one catch-up [s].
        out: Where the ready and stop lines go (one JSON object per line).
    """

    #: commands the model takes (Modbus writes of other names are ignored)
    MODEL_COMMANDS: tuple[str, ...] = ()
    #: commands refused while the safe state is latched
    LATCHED_COMMANDS: tuple[str, ...] = ()
    #: the command whose value 1 means the stand is Active (else Standby)
    ENABLE: str = ""
    #: causes that put the stand in its safe state; FLAGS = TRIPS + the flags that do not
    TRIPS: tuple[str, ...] = ()
    FLAGS: tuple[str, ...] = ()
    #: the fault switches' class (a stand's own tables)
    FAULTS_CLASS: type[FaultSwitches] = FaultSwitches

    def __init__(self, stand_cfg: Any, codec: CanCodec, register_map: RegisterMap,
                 can_channel: str, modbus_port: int | None = None,
                 faults: FaultSwitches | Iterable[str] | None = None,
                 *, can_interface: str = "rig_unix", dt: float = 1e-3, catchup_cap_s: float = 5.0,
                 out: Callable[[str], None] | None = None) -> None:
        self.cfg = stand_cfg
        self.codec = codec
        self.map = register_map
        self.can_channel = can_channel
        self.can_interface = can_interface
        if faults is None or isinstance(faults, FaultSwitches):
            self.faults = faults if faults is not None else self.FAULTS_CLASS()
        else:                                   # specs from a config file: ["can_drop=0.1", ...]
            self.faults = self.FAULTS_CLASS(faults)
        self.dt = float(dt)
        self.model = self._make_model()
        self._cap = max(1, int(round(catchup_cap_s / self.dt)))
        self._out = np.zeros((self._cap, self._row_width()))
        self._row = self.model.initial_row()
        self._print = out or (lambda line: print(line, flush=True))
        self.hb_timeout_s = heartbeat_timeout_s(codec)
        # frames this node sends cyclically, with their signal ranges
        self._tx: list[tuple[str, int, list[tuple[str, float, float]]]] = []
        for name in codec.frames_from("STAND"):
            period = codec.cycle_time_s(name)
            if period:
                sigs = [(s, codec.signal(s).minimum_si, codec.signal(s).maximum_si)
                        for s in codec.frame_signals(name)]
                self._tx.append((name, int(round(period * 1e9)), sigs))
        self._tx_counter = {name: 0 for name, _p, _s in self._tx}
        self._tx_due = {name: 0 for name, _p, _s in self._tx}
        self._rx_counter: dict[str, int] = {}
        # Modbus: measured signals grouped by poll period
        self._mb_groups: dict[int, list[str]] = {}
        for s in register_map.signals.values():
            if not s.writable:
                self._mb_groups.setdefault(int(round(s.poll_period_s * 1e9)), []).append(s.name)
        self._mb_due = {p: 0 for p in self._mb_groups}
        self.server = ModbusServer(register_map, port=modbus_port)
        self.bus: can.BusABC | None = None
        self._lock = threading.Lock()
        self._pending: dict[str, float] = {}
        self._commanded: dict[str, float] = {}
        #: the received value last applied to the model, per command (cleared when the safe state or a
        #: reset changes the model's commands behind it)
        self._applied: dict[str, float] = {}
        self._n: Counter[str] = Counter()
        self._flags = dict.fromkeys(self.FLAGS, False)
        self._state = STATE["Init"]
        self._hb_seen = False
        self._hb_last_ns = 0
        self._hb_count: float | None = None
        self._hb_grace_ns = 0
        self._reset_requested = False
        self._fault_version = -1
        self._mb_faults: tuple[bool, int] = (False, 0)
        self._stop = threading.Event()
        self._stall_max_ns = 0
        self._started = False

    # ------------------------------------------------------------------ lifecycle
    @property
    def modbus_address(self) -> tuple[str, int]:
        """``(host, port)`` the Modbus server listens on (after :meth:`start`)."""
        return self.server.address

    def start(self) -> None:
        """Open the CAN bus, start the Modbus server, warm the model up (frames are read in :meth:`run`).

        Raises:
            DriverError: The bus cannot be opened or the port cannot be bound.
        """
        self.model.warm_up()
        self._row = self.model.initial_row()
        try:
            extra = {"rescan_s": 0.05} if self.can_interface == "rig_unix" else {}   # a 1 kHz node
            self.bus = can.Bus(interface=self.can_interface, channel=self.can_channel, **extra)
        except (can.CanError, OSError, ValueError) as exc:
            raise DriverError(f"emulator: cannot open CAN {self.can_interface}:{self.can_channel}: {exc}") from exc
        try:
            self.server.on_write(self._on_modbus_write)
            self.server.start()
        except Exception:
            self.bus.shutdown()
            raise
        self._push_modbus(force=True, now=0)
        self._apply_fault_switches()
        self._rx_warn = WarnLimiter(log)
        self._rx_limits = self._rx_ranges()
        self._tx_setup()
        self._rx_setup()
        self._started = True
        host, port = self.modbus_address
        self._print(json.dumps({"event": "ready", "can_interface": self.can_interface,
                                "can_channel": str(self.can_channel), "modbus_host": host,
                                "modbus_port": port, "heartbeat_timeout_s": self.hb_timeout_s,
                                "faults": self.faults.describe()}))

    def request_stop(self) -> None:
        """Make :meth:`run` return after its current iteration (safe from a signal handler)."""
        self._stop.set()

    def close(self) -> dict[str, Any]:
        """Safe state, one last STAND_Status, bus closed, server stopped; print and return the counters."""
        if not self._started:
            return self.counters()
        self._started = False
        self._apply_safe_state()
        self._state = STATE["SafeStop"]
        name = "STAND_Status"
        if name in self._tx_counter:
            self._send(name, self._status_values(), count_drop=False)
        if self.bus is not None:
            self.bus.shutdown()
        self.server.stop()
        counters = self.counters()
        self._print(json.dumps({"event": "stopped", "counters": counters}, default=float))
        return counters

    def counters(self) -> dict[str, Any]:
        """Loop, CAN and Modbus counters (JSON-friendly)."""
        with self._lock:
            out: dict[str, Any] = dict(self._n)
        out["stall_max_s"] = self._stall_max_ns / 1e9
        out["model_time_s"] = self.model.t
        out["state"] = next(k for k, v in STATE.items() if v == self._state)
        out["flags"] = {k: v for k, v in self._flags.items() if v}
        out["faults"] = self.faults.describe()
        if self.bus is not None and hasattr(self.bus, "stats"):
            try:
                out["bus"] = dict(self.bus.stats())
            except Exception:  # noqa: BLE001 - statistics only
                pass
        try:
            out["modbus"] = dict(self.server.stats())
        except Exception:  # noqa: BLE001
            pass
        return out

    # ------------------------------------------------------------------ the loop
    def run(self, duration_s: float | None = None) -> None:
        """Run the loop until :meth:`request_stop` or ``duration_s`` of wall time."""
        if not self._started:
            raise RuntimeError("start() the emulator first")
        dt_ns = int(round(self.dt * 1e9))
        set_timer_slack(TIMER_SLACK_NS)          # sleeps end at the tick, not up to 50 µs later
        gc.collect()
        gc.freeze()
        t0 = time.perf_counter_ns()
        end = None if duration_s is None else t0 + int(duration_s * 1e9)
        done = 0
        last = t0
        for name in self._tx_due:
            self._tx_due[name] = t0
        for p in self._mb_due:
            self._mb_due[p] = t0
        self._state = STATE["Standby"]
        parent = _watched_parent()
        parent_due = t0
        orphan_ns: int | None = None
        while not self._stop.is_set():
            now = time.perf_counter_ns()
            if end is not None and now >= end:
                break
            if parent is not None and now >= parent_due:
                parent_due = now + int(PARENT_POLL_S * 1e9)
                if orphan_ns is None and os.getppid() != parent:
                    orphan_ns = now
                    self._orphaned(parent)
                if (orphan_ns is not None and now - orphan_ns >= ORPHAN_LINGER_S * 1e9
                        and (self._tripped() or not self._hb_seen)):
                    log.warning("emulator: in safe state, parent gone: stopping")
                    break
            gap, last = now - last, now
            if gap > STALL_NS:
                self._n["stalls"] += 1
                self._stall_max_ns = max(self._stall_max_ns, gap)
                self._hb_grace_ns = now + int(HB_GRACE_S * 1e9)
            due = (now - t0) // dt_ns - done
            if due > self._cap:
                skipped = due - self._cap
                t0 += skipped * dt_ns
                self._n["catchups_capped"] += 1
                self._n["ticks_skipped"] += skipped
                due = self._cap
            self._drain_rx()
            self._apply_commands()
            self._supervise(now)
            k = self._step(int(due) if due > 0 else 0, now)
            if k > 0:
                done += k
                self._n["ticks"] += k
                if k > 1:
                    self._n["late_iterations"] += 1
                    self._n["catchup_ticks"] += k - 1
            self._n["iterations"] += 1
            self._wait_tick(t0 + (done + 1) * dt_ns)

    def _orphaned(self, parent: int) -> None:
        """The parent (the controller) is gone: count it; pipes to it lead nowhere now."""
        self._n["parent_lost"] += 1
        null = None
        for fd in (1, 2):
            try:
                if stat.S_ISFIFO(os.fstat(fd).st_mode):
                    null = os.open(os.devnull, os.O_WRONLY) if null is None else null
                    os.dup2(null, fd)
            except OSError:
                pass
        if null is not None:
            os.close(null)
        log.warning("emulator: parent %d gone (t = %.3f s); stopping once in the safe state", parent, self.model.t)

    # ------------------------------------------------------------------ commands
    def _queue(self, values: dict[str, float], source: str) -> None:
        with self._lock:
            self._pending.update(values)
            self._n[f"commands_{source}"] += 1

    def _on_modbus_write(self, name: str, value: float) -> None:
        if name in self.MODEL_COMMANDS:
            self._queue({name: float(value)}, "modbus")

    def _apply_commands(self) -> None:
        if self._pending or self._reset_requested:      # (read without the lock: a miss waits one tick)
            with self._lock:
                pending, self._pending = self._pending, {}
                reset, self._reset_requested = self._reset_requested, False
        else:
            pending, reset = {}, False
        if reset:
            self._operator_reset()
        tripped = self._tripped()
        applied = self._applied
        for name, value in pending.items():
            self._commanded[name] = value
            if tripped and name in self.LATCHED_COMMANDS:
                self._n["commands_refused_safe_state"] += 1
                continue
            if applied.get(name) == value:              # the controller repeats its command every tick
                continue
            applied[name] = value
            self._set_model(name, self._clamp_command(name, value))
        if not tripped:
            self._state = STATE["Active"] if self._model_command(self.ENABLE) >= 0.5 else STATE["Standby"]
        if self.faults.version != self._fault_version:
            self._apply_fault_switches()

    def _apply_fault_switches(self) -> None:
        f = self.faults
        self._fault_version = f.version
        wanted = (f.modbus_silence, f.modbus_exception)
        if wanted == self._mb_faults:
            return
        if wanted[0] != self._mb_faults[0]:
            self.server.silence(f.modbus_silence)
        if wanted[1] != self._mb_faults[1]:
            if f.modbus_exception:
                self.server.exception(True, f.modbus_exception)
            else:
                self.server.exception(False)
        self._mb_faults = wanted

    # ------------------------------------------------------------------ safety
    def _tripped(self) -> bool:
        return any(self._flags[k] for k in self.TRIPS)

    def _trip(self, cause: str) -> None:
        if self._flags[cause]:
            return
        first = not self._tripped()
        self._flags[cause] = True
        self._n[f"trip_{cause}"] += 1
        if first:
            self._n["safe_stops"] += 1
            self._applied.clear()
            self._apply_safe_state()
            self._state = STATE["SafeStop"]
        log.warning("emulator: %s -> safe state (t = %.3f s)", cause, self.model.t)

    def _operator_reset(self) -> None:
        self._applied.clear()
        self._flags = dict.fromkeys(self.FLAGS, False)
        self._hb_seen = False          # re-armed by the next heartbeat
        self._state = STATE["Standby"]
        self._n["operator_resets"] += 1
        log.info("emulator: operator reset (clear_all), latched flags cleared")

    def _supervise(self, now: int) -> None:
        if self.faults.estop:
            self._trip("estop")
        if (self._hb_seen and now > self._hb_grace_ns
                and now - self._hb_last_ns > self.hb_timeout_s * 1e9):
            self._trip("heartbeat_lost")

    # ------------------------------------------------------------------ publishing
    # ------------------------------------------------------------------ the stand (subclasses)
    def _make_model(self) -> Any:
        """The stand model (with ``warm_up``, ``initial_row`` and ``t``), built from ``self.cfg`` and ``self.dt``."""
        raise NotImplementedError

    def _row_width(self) -> int:
        """Length of the model's log row."""
        raise NotImplementedError

    def _advance(self, n: int) -> int:
        """Advance the model ``n`` ticks into ``self._out``, set ``self._row`` to the last row; return the ticks done."""
        raise NotImplementedError

    def _step(self, n: int, now: int) -> int:
        """One iteration's work: ``n`` ticks of the model (``n`` may be 0), then what is due at ``now`` [ns]
        published; returns the ticks done.  A stand may do both in one compiled call."""
        k = self._advance(n) if n > 0 else 0
        self._publish(now)
        return k

    def _set_model(self, name: str, value: float) -> None:
        """Apply a (clamped) command to the model."""
        raise NotImplementedError

    def _model_command(self, name: str) -> float:
        """The command the model holds now."""
        raise NotImplementedError

    def _clamp_command(self, name: str, value: float) -> float:
        """A received command limited to what the stand's actuator can do."""
        return value

    def _apply_safe_state(self) -> None:
        """Put the model in the stand's safe state (and read the coils back as applied)."""
        raise NotImplementedError

    def _measurements(self) -> dict[str, float]:
        """The values the STAND frames report now (canonical names, SI), after the sensor faults; may trip."""
        raise NotImplementedError

    def _status_values(self) -> dict[str, float]:
        """The STAND_Status frame's values."""
        raise NotImplementedError

    def _modbus_values(self) -> dict[str, float]:
        """The measured Modbus registers' values (SI)."""
        raise NotImplementedError

    def _push_modbus(self, now: int, force: bool = False) -> None:
        values: dict[str, float] | None = None
        for period, names in self._mb_groups.items():
            if not force and now < self._mb_due[period]:
                continue
            self._mb_due[period] = max(self._mb_due[period] + period, now)
            if values is None:
                values = self._modbus_values()
            batch = {n: values[n] for n in names if n in values and math.isfinite(values[n])}
            if batch:
                self.server.set_measurements(batch)
                self._n["modbus_pushes"] += 1
