"""A python-can interface joining processes on one machine through UNIX datagram sockets.

This machine class has no SocketCAN (FIELD_NOTES.md, "python-can 4.6 without
SocketCAN"), and python-can's ``virtual`` bus joins threads of one process
only.  :class:`UnixDatagramBus` is a small backend, registered as the
python-can interface ``rig_unix`` through the ``can.interface`` entry point in
pyproject.toml, so any python-can tool can join a channel::

    python -m can.logger -i rig_unix -c rig0 -f traffic.asc
    can.Bus(interface="rig_unix", channel="rig0")

How it works:

* A *channel* is a directory: ``$XDG_RUNTIME_DIR/rig-can/<name>`` (or
  ``/tmp/rig-can-<uid>/<name>`` without ``XDG_RUNTIME_DIR``), or any absolute
  path.  It is created with mode 0700 on first use.
* Every bus instance binds its own datagram socket file in that directory,
  named ``<pid>-<counter>.sock``; :meth:`UnixDatagramBus.shutdown` removes it.
* :meth:`UnixDatagramBus.send` delivers the frame to every other socket file in
  the directory, as CAN is a broadcast medium: a logger that joins the
  channel sees all traffic.  The peer list is re-read only when the
  directory changes (its mtime, with a guard for coarse timestamps).
* A frame is one fixed-size record (:data:`FRAME`, 84 bytes): format version,
  flags (extended, remote, error, FD, BRS, ESI), arbitration id, send
  timestamp (``time.time()``, the same clock in every process), data length
  and 64 data bytes.  A datagram carries one record (:meth:`UnixDatagramBus.send`)
  or several (:meth:`UnixDatagramBus.send_records`: the frames a node sends in one
  tick, packed by the caller, e.g. by the compiled codec of
  :mod:`drivers.can_plan`); :meth:`recv` returns them one by one, and
  :meth:`UnixDatagramBus.drain_records` hands the raw records of every queued
  datagram to a compiled decoder.  A batch takes one place in the receiver's
  queue instead of one per frame.

Full queues and dead peers.  A UNIX datagram queue holds only
``net.unix.max_dgram_qlen`` frames (10 here).  Sends never block for long and
never drop silently: when a peer's queue is full, the sender waits for it
(``poll`` on a connected socket, woken when the peer reads) up to
``full_wait_s`` per :meth:`send` call in total, then counts the frame as
dropped for that peer (``dropped_full``).  A peer that dropped a frame is
tried once, without waiting, until it accepts a frame again, so one stalled
reader costs each later send one system call, not ``full_wait_s``.  A dead
peer (socket file left by a killed process: ``ECONNREFUSED``) has its stale
file removed and is counted in ``dropped_peers_gone``.  :meth:`stats` returns
the counters.

What it does not model: ID arbitration and priorities (frames from different
senders interleave in the kernel's order, not by identifier), bit timing and
bit rate (``bitrate`` is accepted and ignored), bus load, acknowledgement,
error frames and error states (the error flag is carried but nothing
generates it), bus-off.  Delivery is reliable and ordered per sender/receiver
pair except for the counted drops.  Sockets live only under the runtime
directory; there is no network access.
"""
from __future__ import annotations

import collections
import errno
import itertools
import logging
import os
import select
import socket
import stat
import struct
import threading
import time
from pathlib import Path
from typing import Any

from can import BusABC, CanInitializationError, CanOperationError, Message
from can.bus import CanProtocol
from can.typechecking import AutoDetectedConfig, CanFilters
import numpy as np

__all__ = ["UnixDatagramBus", "FRAME", "MAX_BATCH", "WARN_INTERVAL_S", "default_base_dir", "channel_dir"]

LOG = logging.getLogger(__name__)

#: version, flags, reserved, arbitration id, timestamp [s], data length, pad, data
FRAME = struct.Struct("<BBHIdB3x64s")
_VERSION = 1
#: most records one datagram carries (:meth:`UnixDatagramBus.send_records`)
MAX_BATCH = 16
#: a sender warns about peers that stopped reading at most once in this interval [s]
WARN_INTERVAL_S = 10.0
_F_EXT, _F_RTR, _F_ERR, _F_FD, _F_BRS, _F_ESI = 0x01, 0x02, 0x04, 0x08, 0x10, 0x20
_SUFFIX = ".sock"
_TX_SUFFIX = ".tx"
#: directory timestamps are coarse (one kernel tick): re-read the peer list
#: while the last change is younger than this
_RACY_NS = 50_000_000
_SUN_PATH_MAX = 107
_instance_counter = itertools.count(1)
_GONE = (errno.ECONNREFUSED, errno.ENOTCONN, errno.ENOENT)


def default_base_dir() -> Path:
    """Directory holding the channels: ``$XDG_RUNTIME_DIR/rig-can`` or ``/tmp/rig-can-<uid>``."""
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    if runtime and os.path.isdir(runtime):
        return Path(runtime) / "rig-can"
    return Path("/tmp") / f"rig-can-{os.getuid()}"


def channel_dir(channel: str | os.PathLike[str] | None, base_dir: str | os.PathLike[str] | None = None) -> Path:
    """The directory of a channel.

    Args:
        channel: A channel name (one path component, e.g. ``"rig0"``) or an
            absolute path; ``None`` means ``"rig0"``.
        base_dir: Where named channels live; default :func:`default_base_dir`.

    Returns:
        The channel directory (not created).

    Raises:
        ValueError: A relative channel name with ``/`` or that is ``.``/``..``.
    """
    text = "rig0" if channel is None else os.fspath(channel)
    if os.path.isabs(text):
        return Path(text)
    if not text or "/" in text or text in (".", ".."):
        raise ValueError(f"channel {text!r}: expected a name without '/' or an absolute path")
    return Path(base_dir if base_dir is not None else default_base_dir()) / text


def _make_private_dir(path: Path) -> None:
    """Create ``path`` (mode 0700) and check it is a directory we own."""
    path.mkdir(mode=0o700, parents=True, exist_ok=True)
    st = os.lstat(path)
    if not stat.S_ISDIR(st.st_mode):
        raise CanInitializationError(f"rig_unix channel {path} is not a directory")
    if st.st_uid != os.getuid():
        raise CanInitializationError(f"rig_unix channel {path} belongs to uid {st.st_uid}, not to us")


class UnixDatagramBus(BusABC):
    """A CAN bus between processes of one machine over UNIX datagram sockets.

    See the module docstring for the design and for what it does not model
    (arbitration, bit timing, bus load, error frames).

    Args:
        channel: Channel name (a subdirectory of the base directory) or an
            absolute directory path; default ``"rig0"``.
        can_filters: python-can filters, applied in software by
            :meth:`can.BusABC.recv`.
        receive_own_messages: Also deliver sent frames to this bus.
        receive: ``False`` makes a send-only bus: its socket is not a peer
            of the channel (its file ends in ``.tx``), so nobody queues
            frames for it and nothing is dropped on its account; ``recv``
            then waits out its timeout and returns ``None``.  For a process
            that sends while another one receives (``drivers.wire_io_process``).
        full_wait_s: Longest time one :meth:`send` waits in total for peers
            whose queue is full before counting the frame as dropped for them
            [s]; default 2 ms.  ``send(msg, timeout=...)`` overrides it.
        preserve_timestamps: Keep ``msg.timestamp`` instead of stamping the
            send time.
        fd: Accept CAN FD frames (up to 64 bytes).
        base_dir: Base directory for named channels (tests, special setups).
        rescan_s: Look at the channel directory (``os.stat``) at most this often when sending [s];
            default 0, every send.  A peer that joins is seen within this time, one that leaves
            at its first refused send; the rig's 1 kHz nodes use 0.05.
        **kwargs: Other python-can options (``bitrate``, ``single_handle``...):
            accepted and ignored.

    Raises:
        CanInitializationError: The channel directory or socket cannot be made.
    """

    def __init__(
        self,
        channel: str | os.PathLike[str] | None = None,
        can_filters: CanFilters | None = None,
        receive_own_messages: bool = False,
        receive: bool = True,
        full_wait_s: float = 0.002,
        preserve_timestamps: bool = False,
        fd: bool = False,
        base_dir: str | os.PathLike[str] | None = None,
        rescan_s: float = 0.0,
        **kwargs: Any,
    ) -> None:
        try:
            self._dir = channel_dir(channel, base_dir)
            _make_private_dir(self._dir)
        except (ValueError, OSError) as exc:
            raise CanInitializationError(f"rig_unix channel {channel!r}: {exc}") from exc
        self.channel_name = "rig0" if channel is None else os.fspath(channel)
        self.receive = bool(receive)
        self._name = f"{os.getpid()}-{next(_instance_counter)}{_SUFFIX if self.receive else _TX_SUFFIX}"
        self._path = self._dir / self._name
        if len(os.fsencode(self._path)) > _SUN_PATH_MAX:
            raise CanInitializationError(
                f"rig_unix socket path {self._path} is longer than {_SUN_PATH_MAX} bytes; use a shorter channel path"
            )
        self._rx = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            self._rx.bind(os.fspath(self._path))
        except OSError as exc:
            self._rx.close()
            raise CanInitializationError(f"rig_unix cannot bind {self._path}: {exc}") from exc
        self._rx.setblocking(False)
        self._rx_poll = select.poll()
        self._rx_poll.register(self._rx, select.POLLIN)
        self.receive_own_messages = bool(receive_own_messages)
        self.preserve_timestamps = bool(preserve_timestamps)
        self.full_wait_s = float(full_wait_s)
        self._fd = bool(fd)
        self._can_protocol = CanProtocol.CAN_FD if self._fd else CanProtocol.CAN_20
        self.channel_info = f"rig_unix channel {self._dir} (socket {self._name})"
        self._lock = threading.Lock()
        self._peers: dict[str, socket.socket] = {}
        self._fd_names: tuple[str, ...] = ()         # peer_fds: the names of self._fds, in order
        self._fds = np.zeros(0, dtype=np.int64)
        self._congested: set[str] = set()
        self._dir_mtime = -1
        self._scan_racy = True
        self._next_scan_ns = 0
        self._rescan_ns = int(max(0.0, float(rescan_s)) * 1e9)
        self._rx_pending: collections.deque[Message] = collections.deque()
        self._warn_next_ns = 0
        self._warn_quiet: dict[str, int] = {}
        self._counts = dict.fromkeys(
            ("sent", "delivered", "dropped_full", "dropped_peers_gone", "waits", "stale_removed"), 0
        )
        self._received = 0
        self._bad_frames = 0
        self._drops_by_peer: dict[str, int] = {}
        self._open = True
        try:
            super().__init__(channel=self.channel_name, can_filters=can_filters, **kwargs)
        except Exception:
            self.shutdown()
            raise

    # ------------------------------------------------------------------ peers
    def _refresh_peers(self) -> None:
        """Re-read the channel directory if it may have changed (called with the lock)."""
        now = time.time_ns()
        if now < self._next_scan_ns:
            return
        self._next_scan_ns = now + self._rescan_ns
        mtime = os.stat(self._dir).st_mtime_ns
        if mtime == self._dir_mtime and not self._scan_racy:
            return
        names = {n for n in os.listdir(self._dir) if n.endswith(_SUFFIX)}
        if not self.receive_own_messages:
            names.discard(self._name)
        for gone in set(self._peers) - names:
            self._forget(gone)
        for name in names - set(self._peers):
            sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
            sock.setblocking(False)
            try:
                sock.connect(os.fspath(self._dir / name))
            except OSError as exc:
                sock.close()
                if exc.errno == errno.ECONNREFUSED:
                    self._remove_stale(name)
                elif exc.errno != errno.ENOENT:
                    LOG.warning("rig_unix: cannot connect to peer %s: %s", name, exc)
                continue
            self._peers[name] = sock
        self._dir_mtime = mtime
        self._scan_racy = abs(now - mtime) < _RACY_NS

    def _forget(self, name: str) -> None:
        sock = self._peers.pop(name, None)
        if sock is not None:
            sock.close()
            self._fd_names, self._fds = (), np.zeros(0, dtype=np.int64)    # peer_fds: a new array ...
            self._next_scan_ns = 0                                          # ... at its next call
        self._congested.discard(name)

    def _remove_stale(self, name: str) -> None:
        """A socket file nobody reads (its process died): remove it."""
        self._forget(name)
        try:
            os.unlink(self._dir / name)
        except FileNotFoundError:
            return
        self._counts["stale_removed"] += 1
        self._counts["dropped_peers_gone"] += 1
        LOG.info("rig_unix: removed stale socket %s", self._dir / name)

    # ------------------------------------------------------------------- send
    def send(self, msg: Message, timeout: float | None = None) -> None:
        """Deliver ``msg`` to every other bus on the channel.

        Never blocks longer than ``timeout`` (default ``full_wait_s``) plus
        the system calls; frames a full peer did not take in that time are
        counted in ``dropped_full``, not raised.

        Args:
            msg: The frame.
            timeout: Total wait for full peer queues [s]; ``None``: ``full_wait_s``.

        Raises:
            CanOperationError: The bus is shut down.
            ValueError: The frame is malformed (id range, length, FD on a
                classic bus).
        """
        if not self._open:
            raise CanOperationError("rig_unix: cannot send on a closed bus")
        self._deliver(self._encode(msg), 1, self.full_wait_s if timeout is None else max(0.0, float(timeout)))

    def send_records(self, records: bytes | bytearray | memoryview, timeout: float | None = None) -> None:
        """Deliver one datagram of whole :data:`FRAME` records (packed by the caller) to every other bus.

        The same bounds and counters as :meth:`send` (``sent`` counts frames); the records are not
        checked here -- the packer is (see :mod:`drivers.can_plan`).

        Raises:
            CanOperationError: The bus is shut down.
            ValueError: ``records`` is not a whole number of records (1 to :data:`MAX_BATCH`).
        """
        if not self._open:
            raise CanOperationError("rig_unix: cannot send on a closed bus")
        n, rest = divmod(len(records), FRAME.size)
        if rest or not 1 <= n <= MAX_BATCH:
            raise ValueError(f"rig_unix: {len(records)} bytes are not 1..{MAX_BATCH} whole {FRAME.size}-byte records")
        self._deliver(records, n, self.full_wait_s if timeout is None else max(0.0, float(timeout)))

    def _deliver(self, datagram, frames: int, bound: float) -> None:
        with self._lock:
            try:
                self._refresh_peers()
            except OSError as exc:
                raise CanOperationError(f"rig_unix: channel {self._dir} unreadable: {exc}") from exc
            self._counts["sent"] += frames
            deadline: list[float] = []
            for name, sock in list(self._peers.items()):
                self._deliver_one(name, sock, datagram, frames, bound, deadline)

    def _deliver_one(self, name: str, sock: socket.socket, datagram, frames: int, bound: float,
                     deadline: list[float]) -> None:
        """One peer's copy: a full queue is waited for up to ``bound`` [s] (one deadline shared by the
        peers of one send, kept in ``deadline``), a congested peer's frames are dropped at once."""
        while True:
            try:
                sock.send(datagram)
            except BlockingIOError:
                if name in self._congested:
                    self._drop_full(name, frames)
                    return
                if not deadline:
                    deadline.append(time.monotonic() + bound)
                left = deadline[0] - time.monotonic()
                if left <= 0.0:
                    self._drop_full(name, frames)
                    return
                self._counts["waits"] += 1
                waiter = select.poll()  # woken when the peer reads (unix_dgram_poll)
                waiter.register(sock, select.POLLOUT)
                waiter.poll(left * 1000.0)
                continue
            except OSError as exc:
                if exc.errno in _GONE:
                    self._remove_stale(name)
                    return
                raise CanOperationError(f"rig_unix: send to {name} failed: {exc}") from exc
            self._counts["delivered"] += frames
            self._congested.discard(name)
            return

    # ------------------------------------------------------- compiled send
    def peer_fds(self) -> np.ndarray:
        """The peers' socket descriptors (int64), for a kernel that sends without waiting
        (:func:`drivers.can_records.pack_send`); the peer list is refreshed as :meth:`send` does.
        The same array object until the peers change; pass it back to :meth:`settle_sent`.

        Raises:
            CanOperationError: The bus is shut down or its channel directory unreadable.
        """
        if not self._open:
            raise CanOperationError("rig_unix: cannot send on a closed bus")
        if time.time_ns() < self._next_scan_ns:     # no rescan due: the peers change only in one, or when
            return self._fds                         # a send removes one (which makes a new array)
        with self._lock:
            try:
                self._refresh_peers()
            except OSError as exc:
                raise CanOperationError(f"rig_unix: channel {self._dir} unreadable: {exc}") from exc
            names = tuple(self._peers)
            if names != self._fd_names:
                self._fd_names = names
                self._fds = np.array([self._peers[n].fileno() for n in names], dtype=np.int64)
            return self._fds

    def count_sent(self, frames: int, peers: int) -> None:
        """Count a compiled send of ``frames`` records that went to all ``peers`` of :meth:`peer_fds`
        (what :meth:`settle_sent` does when nothing is left to settle)."""
        c = self._counts
        c["sent"] += frames
        c["delivered"] += frames * peers
        if self._congested:
            self._congested.clear()

    def settle_sent(self, records, frames: int, fds: np.ndarray, errors: np.ndarray,
                    timeout: float | None = None) -> None:
        """Count a compiled send of ``records`` (``frames`` records) to the peers ``fds`` of
        :meth:`peer_fds`, and finish the peers it could not serve: ``errors[i]`` is 0 where the
        datagram went, else the error number; a full queue (``EAGAIN``) is then waited for and
        counted as :meth:`send_records` does, a peer that is gone is removed.

        Raises:
            CanOperationError: A send failed otherwise.
        """
        bound = self.full_wait_s if timeout is None else max(0.0, float(timeout))
        with self._lock:
            self._counts["sent"] += frames
            if fds is not self._fds:            # the peers changed since: send the slow way
                for name, sock in list(self._peers.items()):
                    self._deliver_one(name, sock, records, frames, bound, [])
                return
            deadline: list[float] = []
            for i, name in enumerate(self._fd_names):
                if errors[i] == 0:
                    self._counts["delivered"] += frames
                    if self._congested:
                        self._congested.discard(name)
                elif name in self._peers:
                    self._deliver_one(name, self._peers[name], records, frames, bound, deadline)

    def _drop_full(self, name: str, frames: int = 1) -> None:
        if name not in self._congested:
            self._warn_congested(name)
        self._congested.add(name)
        self._counts["dropped_full"] += frames
        self._drops_by_peer[name] = self._drops_by_peer.get(name, 0) + frames

    def _warn_congested(self, name: str) -> None:
        """One WARNING per :data:`WARN_INTERVAL_S` at most, naming how often peers stopped reading since."""
        now = time.monotonic_ns()
        self._warn_quiet[name] = self._warn_quiet.get(name, 0) + 1
        if now < self._warn_next_ns:
            return
        self._warn_next_ns = now + int(WARN_INTERVAL_S * 1e9)
        text = ", ".join(f"{n} {k}x" for n, k in sorted(self._warn_quiet.items()))
        self._warn_quiet.clear()
        LOG.warning("rig_unix: peers stopped reading (their queue was full; frames dropped and counted): %s; "
                    "at most one such line every %g s", text, WARN_INTERVAL_S)

    def _encode(self, msg: Message) -> bytes:
        data = bytes(msg.data or b"")
        ext = bool(msg.is_extended_id)
        limit = 0x1FFFFFFF if ext else 0x7FF
        if not 0 <= msg.arbitration_id <= limit:
            raise ValueError(f"arbitration id 0x{msg.arbitration_id:X} out of range for a {'29' if ext else '11'}-bit id")
        if msg.is_fd and not self._fd:
            raise ValueError("CAN FD frame on a bus opened without fd=True")
        if len(data) > (64 if msg.is_fd else 8):
            raise ValueError(f"{len(data)} data bytes do not fit a {'CAN FD' if msg.is_fd else 'classic CAN'} frame")
        length = msg.dlc if msg.is_remote_frame else len(data)
        flags = (
            (_F_EXT if ext else 0) | (_F_RTR if msg.is_remote_frame else 0)
            | (_F_ERR if msg.is_error_frame else 0) | (_F_FD if msg.is_fd else 0)
            | (_F_BRS if msg.bitrate_switch else 0) | (_F_ESI if msg.error_state_indicator else 0)
        )
        stamp = msg.timestamp if self.preserve_timestamps else time.time()
        return FRAME.pack(_VERSION, flags, 0, msg.arbitration_id, stamp, length, data)

    # ---------------------------------------------------------------- receive
    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        """Read one frame, waiting up to ``timeout`` seconds (``None``: forever).

        Returns:
            ``(message or None on timeout, False)``: filtering is left to
            :meth:`can.BusABC.recv`.

        Raises:
            CanOperationError: The bus is shut down or the socket failed.
        """
        if self._rx_pending:
            return self._rx_pending.popleft(), False
        if not self._open:
            raise CanOperationError("rig_unix: cannot receive on a closed bus")
        try:
            try:
                datagram = self._rx.recv(FRAME.size * MAX_BATCH + 1)
            except BlockingIOError:
                if not self._rx_poll.poll(None if timeout is None else max(0.0, timeout) * 1000.0):
                    return None, False
                datagram = self._rx.recv(FRAME.size * MAX_BATCH + 1)
        except BlockingIOError:
            return None, False
        except (OSError, ValueError) as exc:
            if not self._open:
                raise CanOperationError("rig_unix: bus shut down while receiving") from exc
            raise CanOperationError(f"rig_unix: receive failed: {exc}") from exc
        if not self._open:
            raise CanOperationError("rig_unix: bus shut down while receiving")
        n, rest = divmod(len(datagram), FRAME.size)
        if rest or not 1 <= n <= MAX_BATCH:
            return self._decode(datagram), False        # counted and refused there
        for k in range(1, n):
            msg = self._decode(datagram[k * FRAME.size:(k + 1) * FRAME.size])
            if msg is not None:
                self._rx_pending.append(msg)
        return self._decode(datagram[:FRAME.size]), False

    def drain_records(self, buf: bytearray | memoryview, max_datagrams: int = 64) -> tuple[int, int]:
        """Copy every queued datagram's records into ``buf`` without waiting; for a compiled decoder.

        Reads at most ``max_datagrams`` datagrams and stops early when ``buf`` has no room for a full
        batch.  A datagram that is not a whole number of records is counted (``bad_frames``) and left
        out.  Frames already taken by :meth:`recv` are not returned again.

        Returns:
            ``(bytes written, datagrams read)``; the records lie back to back from offset 0.

        Raises:
            CanOperationError: The bus is shut down or the socket failed.
        """
        if not self._open:
            raise CanOperationError("rig_unix: cannot receive on a closed bus")
        view = memoryview(buf)
        off = read = 0
        room = FRAME.size * MAX_BATCH
        while read < max_datagrams and len(view) - off >= room:
            try:
                k = self._rx.recv_into(view[off:], room)
            except BlockingIOError:
                break
            except (OSError, ValueError) as exc:
                raise CanOperationError(f"rig_unix: receive failed: {exc}") from exc
            read += 1
            n, rest = divmod(k, FRAME.size)
            if rest or n == 0 or view[off] != _VERSION:
                self._bad_frames += 1
                continue
            self._received += n
            off += k
        return off, read

    def count_drained(self, frames: int, bad_datagrams: int) -> None:
        """Count what a compiled drain of :meth:`fileno` read (:func:`drivers.can_records.recv_datagrams`),
        as :meth:`drain_records` counts its own reads."""
        self._received += frames
        self._bad_frames += bad_datagrams

    def _decode(self, datagram: bytes) -> Message | None:
        if len(datagram) != FRAME.size or datagram[0] != _VERSION:
            self._bad_frames += 1
            LOG.warning("rig_unix: ignored a datagram of %d bytes that is not a frame", len(datagram))
            return None
        _, flags, _, arb_id, stamp, length, data = FRAME.unpack(datagram)
        self._received += 1
        remote = bool(flags & _F_RTR)
        return Message(
            timestamp=stamp,
            arbitration_id=arb_id,
            is_extended_id=bool(flags & _F_EXT),
            is_remote_frame=remote,
            is_error_frame=bool(flags & _F_ERR),
            is_fd=bool(flags & _F_FD),
            bitrate_switch=bool(flags & _F_BRS),
            error_state_indicator=bool(flags & _F_ESI),
            dlc=length,
            data=None if remote else data[:length],
            channel=self.channel_name,
            is_rx=True,
        )

    # ------------------------------------------------------------- lifecycle
    def stats(self) -> dict[str, int]:
        """Counters since the bus was opened.

        Returns:
            ``sent`` (frames passed to :meth:`send`), ``received``,
            ``delivered`` (frame copies taken by peers), ``dropped_full``
            (copies a full peer did not take within the bound),
            ``dropped_peers_gone`` (copies not delivered because the peer had
            died), ``peers`` (peers known at the last send), ``waits`` (polls
            on full queues), ``stale_removed``, ``bad_frames``.
        """
        with self._lock:
            out = dict(self._counts)
            out["peers"] = len(self._peers)
        out["received"] = self._received
        out["bad_frames"] = self._bad_frames
        return out

    def drops_by_peer(self) -> dict[str, int]:
        """Frames dropped because of a full queue, per peer socket name."""
        with self._lock:
            return dict(self._drops_by_peer)

    @property
    def socket_path(self) -> Path:
        """This bus's own socket file."""
        return self._path

    def fileno(self) -> int:
        """The receive socket, for ``select`` and python-can's asyncio Notifier."""
        return self._rx.fileno()

    def shutdown(self) -> None:
        """Close the sockets and remove this bus's socket file (idempotent)."""
        if not self._open:
            return
        self._open = False
        super().shutdown()
        try:
            os.unlink(self._path)  # first, so peers stop sending to us
        except FileNotFoundError:
            pass
        with self._lock:
            for name in list(self._peers):
                self._forget(name)
        try:
            self._rx.shutdown(socket.SHUT_RDWR)  # wakes a thread waiting in recv()
        except OSError:
            pass
        self._rx.close()

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        """The named channels under the default base directory."""
        base = default_base_dir()
        try:
            names = sorted(p.name for p in base.iterdir() if p.is_dir())
        except OSError:
            names = []
        return [{"interface": "rig_unix", "channel": name} for name in names]
