"""The stand over the wire: the :class:`~drivers.stand.Stand` interface over CAN (python-can + DBC) and Modbus TCP.

:class:`WireStand` is the lab stand and the emulated stand alike (DESIGN.md,
"Stand interface and lifecycle"): only the config differs (CAN interface and
channel, Modbus host and port).  It never asks whether the emulator is
behind the wire::

    stand = WireStand(load_stand(path), CanCodec(dbc), load_register_map(rmap),
                      can_interface="rig_unix", can_channel="rig0")
    stand.configure()                      # bus, receive thread, Modbus poller; waits for data
    m = stand.read(t, period)              # newest values + ages, never blocks
    stand.activate()                       # heartbeat starts with the next write()
    stand.write(t, period, {"a7v/displacement_setpoint": 0.5, "em/enable": 1.0})
    stand.shutdown()

What it guarantees:

* **No blocking in the tick.**  The receive side (CAN reception and the
  :class:`~drivers.modbus_poller.ModbusPoller`) runs in one of three ways:
  ``io="inline"`` (:mod:`drivers.wire_inline`, ``rig_unix``): :meth:`read`
  drains the socket without waiting and takes the records with one compiled
  call, the poller is a thread of this process; ``io="process"``
  (:mod:`drivers.wire_io_process`): a helper process writes a shared-memory
  latest-value table, read without a lock, and the loop's process keeps a
  send-only bus; ``io="thread"`` (:class:`~drivers.wire_io.ThreadIO`): a
  receive thread and the poller thread, short locks.  ``io="auto"`` takes
  inline on ``rig_unix``, the process on ``socketcan`` and the threads
  otherwise (``pcan``, ``kvaser``, ``virtual`` ...).  Apart from the inline
  drain, :meth:`read` copies a table and does no I/O.  :meth:`write` sends ``RIG_Command`` (every
  call) and ``RIG_Heartbeat`` (every 10 ms of the ``t`` passed in, not of the
  wall clock) with ``send(timeout=send_timeout_s)`` — 1 ms by default, the
  longest a send may wait for a full queue; a frame a full peer did not take
  is counted by the bus, not raised.  On ``rig_unix`` the tick's send does not
  wait at all: a peer whose queue is full has not read for ten frames, and a
  millisecond's wait would cost the loop its next deadline and still not get
  the frame through; the frame is dropped for that peer and counted
  (``dropped_full``).  It *queues* the Modbus writes of
  ``em/enable``, ``em/speed_setpoint``, ``valve/px10_reverse`` and
  ``valve/px06``, only when their value changed (range-checked here).  The
  poller sends them at its own rate.
* **Bounded waits.**  :meth:`configure` waits at most ``configure_timeout_s``
  (2 s) for the first STAND frame and the first Modbus answer; if either does
  not come it closes everything it opened and raises ``DriverError`` (exit
  code 3).  After the first STAND frame it waits up to three of the longest
  cycle times more for every cyclic STAND frame to have arrived once (a
  frame that does not come then is no error: its signals read NaN, age inf).  ``require`` says which of the two it waits for (the fault tests
  configure a stand whose CAN or Modbus side is silenced on purpose).
  Starting the helper process (imports, bus) may take up to
  ``io_start_timeout_s`` (20 s) before that.  Modbus requests are bounded by
  the register map's ``timeout_s`` and reconnect with the map's back-off (in
  the poller's thread).  :meth:`shutdown` waits for the receive side at most
  3 s (then ends the helper process it started, by its PID).
* **Ages.**  Every measured signal carries its age [s]: time since the frame
  or register that carried it arrived.  Never received: value NaN, age inf.
  :meth:`stale` lists the signals older than their limit
  (``max(signal_age_limit_s, 3 × their nominal period)``): deciding what a
  stale signal means is the safety supervisor's job, so stale data is *not*
  a trip here.
* **Bad input** is counted (:meth:`stats`), logged (rate-limited WARNING;
  in the ``rig-wire-io`` helper's stderr with ``io="process"``) and never
  taken, so the signal's age grows — never a trip (the reaction to each kind
  is in :mod:`drivers.wire_io`):

  - frame with an id not in the DBC: dropped, ``can_unknown_id`` (rig_unix
    and the thread receive side; a socketcan kernel filter drops such frames
    unseen);
  - STAND frame of the wrong length: dropped, ``can_wrong_length``; any
    undecodable frame (these two, remote and error frames) in
    ``can_decode_errors``;
  - rolling counter equal to the previous one (a frozen sender): frame not
    taken, ``can_counter_repeated``; a skipped counter (lost frames): taken,
    ``can_counter_skipped``;
  - a decoded CAN value NaN or more than half a bit outside the DBC range:
    that signal not taken, ``can_out_of_range`` (the frame's other signals
    are taken);
  - a Modbus value NaN or outside the register map's range: not taken,
    ``modbus_out_of_range``;
  - Modbus exception responses (``modbus_exceptions``, by code in
    ``modbus.exception_codes``), timeouts (``modbus_timeouts``) and lost
    connections (``modbus.connection_errors``, ``modbus_reconnects``): the
    poller's — each request is bounded by the map's ``timeout_s``, the
    connection is closed after a timeout and reopened with the map's
    back-off, a refused write is dropped and counted; the registers keep
    their last values, whose ages grow.
* **What is a trip** (:meth:`~drivers.stand.Stand.safe_state`, state
  INACTIVE, ``DriverError``): any error while sending a frame or queueing a
  Modbus write in :meth:`write` (closed or failed bus, a command outside the
  DBC's or the register map's range), and a failed receive side (the bus
  failed, the helper process died) noticed by :meth:`read` or :meth:`write`.
* **Safe state**: ``RIG_Command`` with displacement 0.2 (minimum) and the
  relief valve vented is sent at once; ``em/enable`` 0 and
  ``em/speed_setpoint`` 0 are queued to Modbus; the heartbeat stops, so the
  stand's own watchdog (50 ms, see the DBC) puts it in its safe state too —
  which latches until an operator reset: :meth:`activate` refuses a stand
  that reports SafeStop or Fault.

``rig/heartbeat`` is a command of the signal table, but the driver owns the
count: a value written for it is ignored.

**Which stand.**  The stand config's ``stand:`` key picks a
:class:`~drivers.stand_profile.StandProfile`: ``"kes"`` the KES flywheel
stand (signal table ``KES_STAND_SIGNALS``; ``RIG_Command`` carries
``drive/torque_setpoint`` and ``brake/torque_setpoint``; Modbus writes
``drive/enable`` and ``vacuum/pressure_setpoint``; safe state
:data:`~stands.kes.profile.KES_SAFE_COMMANDS`: drive off, torque 0,
brake released, vacuum at its nominal pressure, and :meth:`hold_safe` sends a
brake torque in ``RIG_Command`` during the safe stop), anything else the A7V
stand described above.  The codec must be built for the same table
(:func:`stands.kes.profile.kes_codec`).

Not done here: limits, persistence, graded reactions (rig's safety
supervisor); CAN bus error states (python-can backends report them as
exceptions, which trip).
"""
from __future__ import annotations

import logging
import math
import time
from collections import Counter
from typing import Any, Iterable, Mapping

import can
import numpy as np
from numba import njit

from drivers.can_codec import CanCodec
from drivers.can_plan import PACK_OK, CanPlan
from drivers.can_records import RECORD_SIZE, pack_records, pack_send
from drivers.posix_calls import AVAILABLE as POSIX_CALLS
from drivers.modbus_map import RegisterMap
from drivers.wire_compiled import CompiledWire
from drivers.wire_inline import InlineIO
from drivers.wire_io import FrameIntake, ThreadIO, WireIO
from drivers.signals import SignalSpec, SignalTable
from drivers.stand import Lifecycle, Measurements, Stand
from models.stand_params import StandConfig
from foundation.errors import ConfigError, DriverError

__all__ = ["WireStand", "CAN_COMMANDS", "MODBUS_COMMANDS", "PROCESS_IO_INTERFACES", "INLINE_IO_INTERFACES"]

log = logging.getLogger(__name__)

#: commands carried by RIG_Command (CAN, every tick) on the A7V stand (stands.a7v_zm44_kes.profile.A7V_PROFILE)
CAN_COMMANDS = ("a7v/displacement_setpoint", "valve/relief_active", "valve/relief_setpoint")
#: commands written over Modbus when they change on the A7V stand
MODBUS_COMMANDS = ("em/enable", "em/speed_setpoint", "valve/px10_reverse", "valve/px06")
#: STAND_State values that mean "latched, needs an operator reset"
_LATCHED_STATES = {3: "SafeStop", 4: "Fault"}
#: interfaces on which a channel can be opened twice (a receiving helper process and a sending loop)
PROCESS_IO_INTERFACES = ("rig_unix", "socketcan")
#: interfaces whose frames the loop drains itself as raw records (drivers/wire_inline.py)
INLINE_IO_INTERFACES = ("rig_unix",)


#: ``rig_unix`` options of a 1 kHz node: the channel directory is looked at every 50 ms, not every send
RIG_UNIX_TICK_KWARGS = {"rescan_s": 0.05}


def _send_only_kwargs(interface: str) -> dict[str, Any]:
    """python-can options that make a bus send only (nothing queued for it, nothing dropped on its account)."""
    if interface == "rig_unix":
        return {"receive": False, **RIG_UNIX_TICK_KWARGS}
    # socketcan: a kernel filter no frame passes (an extended id nobody uses)
    return {"can_filters": [{"can_id": 0x1FFFFFFF, "can_mask": 0x1FFFFFFF, "extended": True}],
            "receive_own_messages": False}


@njit(cache=True, _nrt=False)
def _assemble(can_v, can_t, can_pos, mb_v, mb_a, mb_idx, now, values, ages):
    """The tick's table from the CAN snapshot (values, arrival stamps [s]) and the Modbus values and ages;
    returns the largest finite age [s] (0 if none)."""
    for k in range(can_pos.shape[0]):
        values[can_pos[k]] = can_v[k]
        ages[can_pos[k]] = now - can_t[k]
    for k in range(mb_idx.shape[0]):
        values[mb_idx[k]] = mb_v[k]
        ages[mb_idx[k]] = mb_a[k]
    worst = 0.0
    for i in range(ages.shape[0]):
        if ages[i] > worst and ages[i] < np.inf:
            worst = ages[i]
    return worst


class WireStand(Stand):
    """A stand over CAN and Modbus (see the module docstring for the guarantees).

    Args:
        cfg: Validated stand configuration (:func:`rig.simulate.load_stand`, or
            :func:`stands.kes.params.load_kes_stand_config` for the KES stand); its
            ``stand:`` key picks the profile (:func:`drivers.stand_profile.profile_for`).
        codec: The DBC codec (config/can/*.dbc).
        register_map: The Modbus register map; its transport gives host, port and timeouts.
        can_interface: python-can interface name (``rig_unix``, ``socketcan``, ``pcan`` ...).
        can_channel: python-can channel (``rig0``, ``can0`` ...).
        modbus_host: Overrides the map's transport host.
        modbus_port: Overrides the map's transport port.
        configure_timeout_s: Longest wait in :meth:`configure` for the first data [s].
        signal_age_limit_s: Age above which a signal is stale, at least 3 nominal periods [s].
        send_timeout_s: Longest wait of one CAN send for a full queue [s].
        require: What :meth:`configure` waits for: ``"can"`` and/or ``"modbus"``.
        can_kwargs: Further python-can bus options (``bitrate`` ...).
        io: Where the receive side runs: ``"process"``, ``"thread"`` or ``"auto"`` (see the module docstring).
        io_start_timeout_s: Longest wait for the helper process to come up [s].
    """

    def __init__(self, cfg: StandConfig, codec: CanCodec, register_map: RegisterMap, *,
                 can_interface: str = "rig_unix", can_channel: str | None = None,
                 modbus_host: str | None = None, modbus_port: int | None = None,
                 configure_timeout_s: float = 2.0, signal_age_limit_s: float = 0.1,
                 send_timeout_s: float = 0.001, require: Iterable[str] = ("can", "modbus"),
                 can_kwargs: Mapping[str, Any] | None = None, io: str = "auto",
                 io_start_timeout_s: float = 20.0) -> None:
        from drivers.stand_profile import profile_for

        self.cfg = cfg
        self.profile = profile = profile_for(getattr(cfg, "stand", None))
        self.safe_commands = profile.safe_commands
        self.codec = codec
        try:
            carried = set(codec.frame_signals(profile.command_frame))
        except ValueError:
            carried = set()
        if carried != set(profile.can_commands):
            raise ConfigError(codec.path, None, profile.command_frame,
                              f"the {profile.name} stand's {profile.command_frame} carries "
                              f"{', '.join(profile.can_commands)}; this DBC's carries {', '.join(sorted(carried)) or 'nothing'}",
                              "use the DBC of the stand the stand config names")
        changes = {k: v for k, v in (("host", modbus_host), ("port", modbus_port)) if v is not None}
        self.map = register_map.with_transport(**changes) if changes else register_map
        self.can_interface = can_interface
        self.can_channel = can_channel
        self.can_kwargs = dict(can_kwargs or {})
        self.configure_timeout_s = float(configure_timeout_s)
        self.signal_age_limit_s = float(signal_age_limit_s)
        self.send_timeout_s = float(send_timeout_s)
        self.require = frozenset(require)
        if not self.require <= {"can", "modbus"}:
            raise ValueError(f"require: expected 'can' and/or 'modbus', got {sorted(self.require)}")
        if io not in ("auto", "inline", "process", "thread"):
            raise ValueError(f"io: expected 'auto', 'inline', 'process' or 'thread', got {io!r}")
        if io == "process" and can_interface not in PROCESS_IO_INTERFACES:
            raise ValueError(f"io='process' needs an interface that opens a channel twice "
                             f"({', '.join(PROCESS_IO_INTERFACES)}), not {can_interface!r}")
        if io == "inline" and can_interface not in INLINE_IO_INTERFACES:
            raise ValueError(f"io='inline' needs an interface that hands over raw records "
                             f"({', '.join(INLINE_IO_INTERFACES)}), not {can_interface!r}")
        self.io_mode = io if io != "auto" else (
            "inline" if can_interface in INLINE_IO_INTERFACES else
            "process" if can_interface in PROCESS_IO_INTERFACES else "thread")
        self.io_start_timeout_s = float(io_start_timeout_s)
        known = {s.name: s for s in profile.signals}
        # CAN: every signal of the cyclic STAND frames
        self._can_frames = {f: codec.frame_signals(f) for f in codec.frames_from("STAND") if codec.cycle_time_s(f)}
        period = {s: codec.cycle_time_s(f) for f, sigs in self._can_frames.items() for s in sigs}
        self.can_measured = [s for sigs in self._can_frames.values() for s in sigs]
        # Modbus: read-only registers are measurements, rw ones are commands (read back)
        mb = self.map.signals
        self.modbus_measured = [n for n, s in mb.items() if not s.writable and n not in period]
        self._mb_commands = [n for n in profile.modbus_commands if n in mb and mb[n].writable]
        period.update({n: mb[n].poll_period_s for n in self.modbus_measured})
        wire = set(self.can_measured) | set(self.modbus_measured)
        specs = [s for s in profile.signals if s.kind == "measured" and s.name in wire]
        specs += [known.get(n) or mb[n].spec() for n in self.can_measured + self.modbus_measured
                  if n not in {s.name for s in specs}]
        commands = [s for s in profile.signals if s.kind == "command"]
        super().__init__(tuple(specs) + tuple(commands))
        self.age_limits = {n: max(self.signal_age_limit_s, 3.0 * period[n]) for n in wire}
        # the measurement table the tick sees
        self._table = SignalTable(self.measured)
        self._ages = np.full(len(self.measured), math.inf)
        self._measurements = Measurements(self._table, self._ages)     # filled in place by every read
        self._can_pos = np.array([self._table.index[n] for n in self.can_measured], dtype=np.int64)
        self._mb_names = tuple(self.modbus_measured)
        self._mb_idx = np.array([self._table.index[n] for n in self._mb_names], dtype=np.int64)
        self._mb_v = np.zeros(len(self._mb_names))
        self._mb_a = np.zeros(len(self._mb_names))
        # the receive side's CAN table (indexed like can_measured)
        self._can_index = {n: i for i, n in enumerate(self.can_measured)}
        self._rx_snap_v = np.full(len(self.can_measured), math.nan)
        self._rx_snap_t = np.full(len(self.can_measured), -math.inf)
        _assemble(self._rx_snap_v, self._rx_snap_t, self._can_pos, self._mb_v, self._mb_a, self._mb_idx, 0.0,
                  self._table.values, self._ages)                         # load the kernel now, not in a tick
        self._n: Counter[str] = Counter()
        self._bus: can.BusABC | None = None
        self._io: WireIO | None = None
        self._cmd = dict(profile.can_commands)
        self._mb_last: dict[str, float] = {}
        self._tx_counter: Counter[str] = Counter()
        self._tx_plan_setup()
        self._hb_period = codec.cycle_time_s(profile.heartbeat_frame) or 0.01
        self._hb_on = False
        self._hb_next: float | None = None
        self._hb_count = 0
        self._worst_age = 0.0
        self._inline_compiled = False            # set by configure(): InlineIO.read_table does the read
        self.last_trip: str | None = None

    def _tx_plan_setup(self) -> None:
        """The compiled plan of the command and heartbeat frames (vector: the command frame's signals,
        then the heartbeat count)."""
        self._tx_frames = frames = (self.profile.command_frame, self.profile.heartbeat_frame)
        names = tuple(n for f in frames for n in self.codec.frame_signals(f))
        self._tx_plan = CanPlan(self.codec, names)
        self._tx_index = {n: i for i, n in enumerate(names)}
        self._tx_k = {f: self._tx_plan.frame(f) for f in frames}
        self._tx_vec = np.zeros(len(names))
        #: the command vector's slots: the command frame's signals (name, index); the heartbeat's count
        self._tx_slots = tuple((n, i) for i, n in enumerate(names) if n in self._cmd)
        hb = [i for i, n in enumerate(names) if n not in self._cmd]
        self._tx_hb_slot = hb[0] if hb else 0
        for n, i in self._tx_slots:
            self._tx_vec[i] = self._cmd[n]
        self._tx_ks = np.array([self._tx_k[f] for f in frames], dtype=np.int64)
        #: the rolling counter of the command frame and the heartbeat, where the next frame starts
        self._tx_counters = np.zeros(2, dtype=np.int64)
        self._tx_codes = np.zeros(2, dtype=np.int64)
        self._tx_buf = np.zeros(2 * RECORD_SIZE, dtype=np.uint8)
        self._tx_views = {n: (self._tx_ks[:n], self._tx_counters[:n], self._tx_codes[:n]) for n in (0, 1, 2)}
        self._tx_records = False
        self._tx_fds = False                    # packed and sent by one kernel (drivers.posix_calls)
        self._tx_errors = np.zeros(4, dtype=np.int64)
        p = self._tx_plan                       # load the kernels now: a first call costs 0.1-0.3 s
        pack_records(p.frames, p.sig_int, p.sig_real, self._tx_ks[:0], self._tx_vec, self._tx_counters[:0], 0.0,
                     self._tx_buf, self._tx_codes[:0])
        if POSIX_CALLS:
            pack_send(p.frames, p.sig_int, p.sig_real, self._tx_ks[:0], self._tx_vec, self._tx_counters[:0], 0.0,
                      self._tx_buf, self._tx_codes[:0], np.zeros(0, dtype=np.int64), self._tx_errors)

    # ------------------------------------------------------------------ lifecycle
    def _on_configure(self) -> None:
        self._reset_tables()
        process = self.io_mode == "process"
        options = {**self.can_kwargs, **(_send_only_kwargs(self.can_interface) if process else
                                         RIG_UNIX_TICK_KWARGS if self.io_mode == "inline" else {})}
        try:
            self._bus = can.Bus(interface=self.can_interface, channel=self.can_channel, **options)
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            raise DriverError(f"cannot open CAN {self.can_interface}:{self.can_channel}: {exc}") from exc
        self._inline_compiled = False
        self._tx_records = hasattr(self._bus, "send_records")
        self._tx_fds = POSIX_CALLS and hasattr(self._bus, "peer_fds")
        try:
            if process:
                from drivers.wire_io_process import ProcessIO

                self._io = ProcessIO(str(self.codec.path), self.map, can_interface=self.can_interface,
                                     can_channel=self.can_channel, can_kwargs=self.can_kwargs,
                                     frames=self._can_frames, can_signals=self.can_measured,
                                     mb_commands=self._mb_commands, start_timeout_s=self.io_start_timeout_s,
                                     signal_specs=self.profile.signals)
            elif self.io_mode == "inline":
                self._io = InlineIO(self.codec, self._can_frames, self.can_measured, self._bus, self.map)
                self._inline_compiled = self._io.compiled
                if self._inline_compiled:
                    self._io.bind_table(self._mb_names, self._can_pos, self._mb_idx, self._table.values, self._ages)
            else:
                self._io = ThreadIO(FrameIntake(self.codec, self._can_frames, self.can_measured), self._bus,
                                    self.map)
            try:
                self._io.start()
            except RuntimeError as exc:
                raise DriverError(f"stand receive side did not start: {exc}") from exc
            self._wait_for_data()
        except BaseException:
            self._close_all()
            raise

    def _wait_for_data(self) -> None:
        end = time.monotonic() + self.configure_timeout_s
        io = self._io
        # after the first STAND frame, give the others up to 3 of the longest cycle times to arrive once,
        # so that the first read() does not show a frame that is merely a millisecond away as missing
        longest = max((self.codec.cycle_time_s(f) or 0.0) for f in self._can_frames) if self._can_frames else 0.0
        others_until: float | None = None
        v, t = np.empty_like(self._rx_snap_v), np.empty_like(self._rx_snap_t)
        while True:
            can_ok = io.counts()["frames_received"] > 0
            if can_ok and others_until is None:
                others_until = min(end, time.monotonic() + 3.0 * longest)
            if can_ok:
                io.snapshot(v, t)
                can_ok = bool(np.isfinite(t).all()) or time.monotonic() >= others_until
            mb = io.mb_stats()
            mb_ok = mb["round_trips"] > 0
            if (can_ok or "can" not in self.require) and (mb_ok or "modbus" not in self.require):
                return
            if io.error() is not None or time.monotonic() > end:
                break
            # inline, these snapshots are the only reads: a queue of ten datagrams at one a millisecond
            # must not overflow between them (the frames it refused would be counted as lost)
            time.sleep(0.002 if self.io_mode == "inline" else 0.01)
        t = self.transport
        missing = []
        err = io.error()
        if "can" in self.require and not can_ok:
            missing.append(f"no STAND frame on CAN {self.can_interface}:{self.can_channel}"
                           + (f" ({err})" if err else ""))
        if "modbus" in self.require and not mb_ok:
            missing.append(f"Modbus {t.host}:{t.port} never answered (timeouts {mb['timeouts']}, "
                           f"connection errors {mb['connection_errors']})")
        raise DriverError(f"stand did not come up within {self.configure_timeout_s:g} s: {'; '.join(missing)}")

    @property
    def transport(self):
        """The Modbus transport in use (host, port, timeouts)."""
        return self.map.transport

    def _on_activate(self) -> None:
        self._check_rx()
        if self._tx_fds:
            self._bus.peer_fds()                # the peers found and connected now (ms), not in the first tick
        if self.io_mode == "inline":
            self._catch_up()
        state = self._latest_can("stand/state")
        if state in _LATCHED_STATES:
            raise DriverError(f"activate() refused: the stand reports {_LATCHED_STATES[state]} "
                              f"(latched until an operator reset)")
        self._hb_on, self._hb_next = True, None
        self._mb_last.clear()

    def _catch_up(self) -> None:
        """Inline reception: nothing drained the socket since :meth:`configure` (the loop was setting up
        its logger), so its queue holds old frames and lost the newer ones.  Drain until every cyclic
        STAND frame has arrived afresh -- at most three of the longest cycle times -- so that the first
        tick does not take a merely unread frame for a stale signal."""
        longest = max((self.codec.cycle_time_s(f) or 0.0) for f in self._can_frames) if self._can_frames else 0.0
        start = time.monotonic()
        end = start + 3.0 * longest + 0.05
        v, t = np.empty_like(self._rx_snap_v), np.empty_like(self._rx_snap_t)
        self._io.discard_queued()               # the old frames out, and their rolling counters: no "lost"
                                                # or "repeated" next for frames the full queue refused
        while True:
            self._io.snapshot(v, t)
            if bool((t >= start).all()) or time.monotonic() > end:
                return
            time.sleep(0.001)

    def _on_shutdown(self) -> None:
        self._close_all()

    def _close_all(self) -> None:
        self._hb_on = False
        self._inline_compiled = False
        if self._io is not None:
            try:
                self._io.stop()
            finally:
                self._io = None
        if self._bus is not None:
            try:
                self._bus.shutdown()
            except Exception as exc:  # noqa: BLE001 - closing anyway
                log.warning("CAN shutdown: %s", exc)
            self._bus = None

    def _reset_tables(self) -> None:
        self._rx_snap_v[:] = math.nan
        self._rx_snap_t[:] = -math.inf
        self._n.clear()
        self._tx_counter.clear()
        self._tx_counters[:] = 0
        self._worst_age = 0.0

    def compiled_wire(self, commands: tuple[str, ...]) -> CompiledWire | None:
        """The tick's read and write as kernels (:mod:`drivers.wire_compiled`) where both are compiled
        (``rig_unix``, ``io="inline"``), else None."""
        if not (self._inline_compiled and self._tx_fds):
            return None
        return CompiledWire(self, tuple(commands))

    def helper_pids(self) -> list[int]:
        """PIDs of helper processes this stand started (the wire I/O process), for CPU placement."""
        pid = getattr(self._io, "pid", None)
        return [pid] if pid else []

    def _check_rx(self) -> None:
        if self._io is not None:
            err = self._io.error()
            if err is not None:
                self._trip(err)

    def _latest_can(self, name: str) -> float:
        if name not in self._can_index or self._io is None:
            return math.nan
        v, t = np.empty_like(self._rx_snap_v), np.empty_like(self._rx_snap_t)
        self._io.snapshot(v, t)
        return float(v[self._can_index[name]])

    # ------------------------------------------------------------------ the tick
    def _read(self, t: float, period: float) -> Measurements:
        if self._inline_compiled:                # one kernel call: drain, Modbus, the table (InlineIO.read_table)
            if self._io._error is not None:
                self._trip(self._io._error)
            worst = self._io.read_bound()
            if worst > self._worst_age:
                self._worst_age = worst
            return self._measurements
        self._check_rx()
        self._io.snapshot(self._rx_snap_v, self._rx_snap_t)
        if self._mb_names:
            self._io.mb_latest_into(self._mb_names, self._mb_v, self._mb_a)
        worst = _assemble(self._rx_snap_v, self._rx_snap_t, self._can_pos, self._mb_v, self._mb_a, self._mb_idx,
                          time.monotonic(), self._table.values, self._ages)
        if worst > self._worst_age:
            self._worst_age = worst
        return self._measurements

    def _write(self, t: float, period: float, commands: Mapping[str, float]) -> None:
        if self._tx_fds:
            return self._write_compiled(t, commands)
        self._check_rx()
        try:
            for name, value in commands.items():
                if name in self._cmd:
                    self._cmd[name] = float(value)
                elif name in self._mb_commands and self._mb_last.get(name) != float(value):
                    self._io.mb_write(name, float(value))
                    self._mb_last[name] = float(value)
            frames = [self.profile.command_frame]
            if self._hb_on and (self._hb_next is None or t >= self._hb_next - 1e-9):
                self._hb_count = (self._hb_count + 1) % 256
                self._n["heartbeats_sent"] += 1
                frames.append(self.profile.heartbeat_frame)
                nxt = t + self._hb_period if self._hb_next is None else self._hb_next + self._hb_period
                self._hb_next = nxt if nxt > t else t + self._hb_period   # after a stall: no burst
            self._send_frames(frames)
        except (can.CanError, OSError, ValueError, KeyError, AttributeError) as exc:
            self._trip(f"write failed: {exc}", exc)

    def _write_compiled(self, t: float, commands: Mapping[str, float]) -> None:
        """:meth:`_write` where one kernel packs the frames and sends them to every peer
        (:func:`drivers.can_records.pack_send`): the commands go straight into the plan's vector, and
        the frames' rolling counters live in ``_tx_counters`` (command frame, heartbeat)."""
        io = self._io
        if not self._inline_compiled or io._error is not None:     # inline: the read saw what error() says
            self._check_rx()
        try:
            vec = self._tx_vec
            for name, i in self._tx_slots:
                v = commands.get(name)
                if v is not None:
                    vec[i] = v
            for name in self._mb_commands:
                v = commands.get(name)
                if v is not None and self._mb_last.get(name) != v:
                    io.mb_write(name, float(v))
                    self._mb_last[name] = float(v)
            n = 1
            if self._hb_on and (self._hb_next is None or t >= self._hb_next - 1e-9):
                self._hb_count = (self._hb_count + 1) % 256
                vec[self._tx_hb_slot] = self._hb_count
                self._n["heartbeats_sent"] += 1
                n = 2
                nxt = t + self._hb_period if self._hb_next is None else self._hb_next + self._hb_period
                self._hb_next = nxt if nxt > t else t + self._hb_period   # after a stall: no burst
            fds = self._bus.peer_fds()
            if fds.shape[0] > self._tx_errors.shape[0]:
                self._tx_errors = np.zeros(fds.shape[0], dtype=np.int64)
            plan = self._tx_plan
            ks, counters, codes = self._tx_views[n]
            size = pack_send(plan.frames, plan.sig_int, plan.sig_real, ks, vec, counters, time.time(), self._tx_buf,
                             codes, fds, self._tx_errors)
            if size == n * RECORD_SIZE:
                self._bus.count_sent(n, fds.shape[0])
            elif size < 0:                  # a peer's queue full (dropped, counted: a tick does not wait), or gone
                self._bus.settle_sent(self._tx_buf[:n * RECORD_SIZE], n, fds, self._tx_errors, timeout=0.0)
            else:
                j = int(next(c for c in codes if c != PACK_OK))
                name = plan.signal_names[j] if j >= 0 else "?"
                raise ValueError(f"{name} = {vec[plan.index[name]]:g} is outside its DBC range" if j >= 0
                                 else "frame buffer too short")
            counters += 1
            self._n["frames_sent"] += n
        except (can.CanError, OSError, ValueError, KeyError, AttributeError) as exc:
            self._trip(f"write failed: {exc}", exc)

    def _send(self, frame: str, values: Mapping[str, float]) -> None:
        """One frame through cantools (the safe state: not on the tick's path); the tick's frames go on
        with the tick's rolling counters."""
        j = self._tx_frames.index(frame) if frame in self._tx_frames else -1
        counter = int(self._tx_counters[j]) if j >= 0 else self._tx_counter[frame]
        msg = self.codec.encode(frame, values, counter=counter)
        if j >= 0:
            self._tx_counters[j] += 1
        else:
            self._tx_counter[frame] += 1
        self._bus.send(msg, timeout=self.send_timeout_s)
        self._n["frames_sent"] += 1

    def _send_frames(self, frames: list[str]) -> None:
        """The tick's frames (the command, and the heartbeat when due) packed by the compiled codec, one
        datagram on ``rig_unix`` (one place in the stand's receive queue; packed and sent to every peer by one
        kernel call, :func:`drivers.can_records.pack_send`), frame by frame elsewhere.

        Raises:
            ValueError: A command outside its DBC range (more than half a bit), naming it.
        """
        plan, vec = self._tx_plan, self._tx_vec
        for name, i in self._tx_index.items():
            vec[i] = self._cmd[name] if name in self._cmd else float(self._hb_count)
        n = len(frames)                                     # the command frame, then the heartbeat (_tx_ks)
        ks, next_counters, codes = self._tx_views[n]
        counters = next_counters.copy()                     # this tick's; the next frames' are one on
        next_counters += 1
        if self._tx_fds:
            fds = self._bus.peer_fds()
            if fds.shape[0] > self._tx_errors.shape[0]:
                self._tx_errors = np.zeros(fds.shape[0], dtype=np.int64)
            size = pack_send(plan.frames, plan.sig_int, plan.sig_real, ks, vec, counters, time.time(), self._tx_buf,
                             codes, fds, self._tx_errors)
            if size == n * RECORD_SIZE:                      # every peer took it
                self._bus.count_sent(n, fds.shape[0])
                self._n["frames_sent"] += n
                return
            if size < 0:                                     # a peer's queue full, or a peer gone
                self._bus.settle_sent(self._tx_buf[:n * RECORD_SIZE], n, fds, self._tx_errors,
                                      timeout=self.send_timeout_s)
                self._n["frames_sent"] += n
                return
        else:
            size = pack_records(plan.frames, plan.sig_int, plan.sig_real, ks, vec, counters, time.time(),
                                self._tx_buf, codes)
        if size != n * RECORD_SIZE:
            j = int(next(c for c in self._tx_codes[:n] if c != PACK_OK))
            name = plan.signal_names[j] if j >= 0 else "?"
            raise ValueError(f"{name} = {vec[plan.index[name]]:g} is outside its DBC range" if j >= 0
                             else "frame buffer too short")
        if self._tx_records:
            self._bus.send_records(self._tx_buf[:size], timeout=self.send_timeout_s)
        else:
            for off in range(0, size, RECORD_SIZE):
                rec = self._tx_buf[off:off + RECORD_SIZE]
                self._bus.send(can.Message(arbitration_id=int.from_bytes(rec[4:8].tobytes(), "little"),
                                           is_extended_id=bool(rec[1] & 1),
                                           data=rec[20:20 + int(rec[16])].tobytes()), timeout=self.send_timeout_s)
        self._n["frames_sent"] += n

    def _safe_state(self, commands: Mapping[str, float]) -> None:
        self._hb_on = False
        if self._tx_fds:                                # the compiled write keeps the commands in its vector
            for name, i in self._tx_slots:
                self._cmd[name] = float(self._tx_vec[i])
        for name, default in self.profile.safe_can_defaults.items():
            self._cmd[name] = float(commands.get(name, default))
        for name, value in commands.items():
            if name in self._cmd:
                self._cmd[name] = float(value)
        for name, i in self._tx_slots:
            self._tx_vec[i] = self._cmd[name]
        errors = []
        if self._bus is not None:
            try:
                self._send(self.profile.command_frame, self._cmd)
            except Exception as exc:  # noqa: BLE001 - the Modbus part must still happen
                self._n["send_errors"] += 1
                errors.append(f"CAN: {exc}")
        io_error = self._io.error() if self._io is not None else "not configured"
        if io_error is not None:
            errors.append(f"Modbus: not delivered, the receive side failed ({io_error}); the heartbeat "
                          f"stopped, so the stand's watchdog makes it safe")
        elif self._io is not None:
            for name in self._mb_commands:
                if name in commands:
                    try:
                        self._io.mb_write(name, commands[name])
                        self._mb_last[name] = commands[name]
                    except (KeyError, ValueError) as exc:
                        errors.append(f"Modbus {name}: {exc}")
        if errors:
            log.error("safe state incomplete: %s", "; ".join(errors))

    def _trip(self, why: str, exc: BaseException | None = None) -> None:
        self.last_trip = why
        self._n["trips"] += 1
        log.error("stand trip: %s", why)
        try:
            self._safe_state(self.safe_commands)
        finally:
            if self.state is Lifecycle.ACTIVE:
                self.state = Lifecycle.INACTIVE
        raise DriverError(f"stand tripped (safe state applied): {why}") from exc

    # ------------------------------------------------------------------ inspection
    def readback(self, name: str) -> tuple[float, float]:
        """A Modbus command as the stand reports it: ``(value, age_s)``; ``(nan, inf)`` before the first poll."""
        if self._io is None:
            return math.nan, math.inf
        return self._io.mb_latest(name)

    def stale(self, m: Measurements | None = None) -> list[str]:
        """Signals whose age exceeds their limit (:attr:`age_limits`) in ``m`` (default: a fresh read)."""
        if m is None:
            m = self._read(0.0, 0.0)
        return [n for n, lim in self.age_limits.items() if not m.age(n) <= lim]

    def stats(self) -> dict[str, Any]:
        """Wire statistics since :meth:`configure` (JSON-friendly).

        ``bus`` holds the counters of the bus this process sends on (its
        ``dropped_full`` + ``dropped_peers_gone`` are ``can_frames_dropped``:
        copies of our frames a peer did not take); ``rx_bus`` those of the
        helper process's receive bus (``io="process"``).
        """
        io = self._io
        n = Counter(self._n)
        counts = io.counts() if io is not None else {}
        out: dict[str, Any] = {
            "io": self.io_mode,
            "can_frames_sent": n["frames_sent"], "can_frames_received": counts.get("frames_received", 0),
            "can_frames_ignored": counts.get("frames_ignored", 0),
            "can_decode_errors": counts.get("decode_errors", 0),
            "can_counter_repeated": counts.get("counter_repeated", 0),
            "can_counter_skipped": counts.get("counter_skipped", 0),
            "can_unknown_id": counts.get("unknown_id", 0), "can_wrong_length": counts.get("wrong_length", 0),
            "can_out_of_range": counts.get("out_of_range", 0),
            "can_send_errors": n["send_errors"], "heartbeats_sent": n["heartbeats_sent"], "trips": n["trips"],
            "can_frames_dropped": 0,
        }
        out["can_counter_errors"] = out["can_counter_repeated"] + out["can_counter_skipped"]
        bus_stats = getattr(self._bus, "stats", None)
        if callable(bus_stats):
            bs = dict(bus_stats())
            out["bus"] = bs
            out["can_frames_dropped"] = bs.get("dropped_full", 0) + bs.get("dropped_peers_gone", 0)
        ages: list[float] = []
        if io is not None:
            if self.io_mode == "process":
                rx = io.bus_stats()
                if rx is not None:
                    out["rx_bus"] = rx
            v, t = np.empty_like(self._rx_snap_v), np.empty_like(self._rx_snap_t)
            io.snapshot(v, t)
            ages = list(time.monotonic() - t)
            ps = io.mb_stats()
            out["modbus"] = ps
            out.update(modbus_round_trips=ps["round_trips"], modbus_timeouts=ps["timeouts"],
                       modbus_reconnects=ps["reconnects"], modbus_exceptions=ps["exceptions"],
                       modbus_out_of_range=ps.get("out_of_range", 0))
            ages += [io.mb_latest(name)[1] for name in self.modbus_measured]
        out["max_signal_age_s"] = max(ages) if ages else math.nan
        out["worst_signal_age_s"] = self._worst_age
        return out
