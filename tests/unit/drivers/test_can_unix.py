"""Behaviour of the rig_unix python-can interface (drivers/can_unix.py).

Child processes are started by PID with subprocess and always killed in the
fixture's teardown.  No test asserts timing: waits are bounded generously
(this VM stalls up to 200 ms), and the only time check is that a send to a
stalled peer returns within its bound plus a second.
"""
from __future__ import annotations

import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import pytest

from drivers.can_unix import FRAME, UnixDatagramBus

ROOT = Path(__file__).resolve().parents[3]
WAIT_S = 60.0  # generous bound for a child to start (import can ≈ 0.6 s) or answer

ECHO = r"""
import sys, can
bus = can.Bus(interface="rig_unix", channel=sys.argv[1], full_wait_s=5.0)
print("ready", flush=True)
while True:
    msg = bus.recv(60)
    if msg is None or msg.arbitration_id == 0x7FF:
        break
    bus.send(msg)
bus.shutdown()
"""

SILENT = r"""
import sys, time, can
bus = can.Bus(interface="rig_unix", channel=sys.argv[1])
print("ready", flush=True)
time.sleep(600)
"""


def queue_capacity() -> int:
    """Frames a UNIX datagram queue holds (Linux: max_dgram_qlen + 1)."""
    try:
        return int(Path("/proc/sys/net/unix/max_dgram_qlen").read_text()) + 1
    except OSError:
        return 11


@pytest.fixture()
def channel():
    """A short private channel directory (socket paths are limited to 107 bytes)."""
    path = Path(tempfile.mkdtemp(prefix="rc-", dir="/tmp"))
    yield path
    shutil.rmtree(path, ignore_errors=True)


def _default_sigint() -> None:
    """In the child before exec: SIGINT at its default, so that Python turns it into KeyboardInterrupt
    even when this process ignores it (an ignored SIGINT is inherited, and Python keeps it ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.fixture()
def spawn():
    """Start Python children by PID; every one is killed at teardown."""
    procs: list[subprocess.Popen] = []

    def start(args: list[str], ready: bool = True) -> subprocess.Popen:
        env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
        proc = subprocess.Popen(
            [sys.executable, *args], cwd=ROOT, env=env, text=True,
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            preexec_fn=_default_sigint,
        )
        procs.append(proc)
        if ready:
            wait_for_line(proc, "ready")
        return proc

    yield start
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=30)
        for stream in (proc.stdout, proc.stderr):
            if stream:
                stream.close()


def wait_for_line(proc: subprocess.Popen, text: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stdout], [], [], 0.5)
        if ready:
            line = proc.stdout.readline()
            if text in line:
                return
            if not line and proc.poll() is not None:
                break
    raise AssertionError(f"child {proc.pid} did not say {text!r}: {proc.stderr.read() if proc.poll() is not None else ''}")


def sockets_in(path: Path) -> set[str]:
    return {p.name for p in path.iterdir() if p.name.endswith(".sock")}


def frames() -> list[can.Message]:
    out = [
        can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes([1, 2, 3, 4, 5, 6, 7, 8])),
        can.Message(arbitration_id=0x000, is_extended_id=False, data=b""),
        can.Message(arbitration_id=0x1ABCDEF0 & 0x1FFFFFFF, is_extended_id=True, data=b"\xff"),
        can.Message(arbitration_id=0x7FE, is_extended_id=False, is_remote_frame=True, dlc=4),
    ]
    out += [can.Message(arbitration_id=0x200 + i, is_extended_id=False, data=i.to_bytes(2, "little")) for i in range(40)]
    return out


def same_frame(a: can.Message, b: can.Message) -> bool:
    return (a.arbitration_id, a.is_extended_id, a.is_remote_frame, a.dlc, bytes(a.data)) == (
        b.arbitration_id, b.is_extended_id, b.is_remote_frame, b.dlc, bytes(b.data))


def test_frames_cross_between_two_processes(channel, spawn):
    with UnixDatagramBus(channel, full_wait_s=5.0) as bus:
        echo = spawn(["-c", ECHO, str(channel)])
        sent = frames()
        got = []
        for msg in sent:
            bus.send(msg)
            reply = bus.recv(WAIT_S)
            assert reply is not None, "no echo from the child"
            got.append(reply)
        bus.send(can.Message(arbitration_id=0x7FF, is_extended_id=False))
        assert echo.wait(timeout=WAIT_S) == 0
        stats = bus.stats()
    assert all(same_frame(a, b) for a, b in zip(sent, got))
    assert all(m.is_rx and m.channel == str(channel) for m in got)
    assert stats["sent"] == len(sent) + 1 and stats["received"] == len(sent)
    assert stats["dropped_full"] == 0 and stats["dropped_peers_gone"] == 0


def test_broadcast_reaches_every_other_peer_but_not_the_sender(channel):
    listeners = [UnixDatagramBus(channel) for _ in range(3)]
    own = UnixDatagramBus(channel, receive_own_messages=True)
    try:
        msg = can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02")
        own.send(msg)
        for bus in [*listeners, own]:
            got = bus.recv(WAIT_S)
            assert got is not None and same_frame(got, msg)
        listeners[0].send(msg)
        assert listeners[0].recv(0.05) is None  # not looped back by default
        assert all(same_frame(b.recv(WAIT_S), msg) for b in [*listeners[1:], own])
        assert own.stats()["peers"] == 4 and listeners[0].stats()["peers"] == 3
    finally:
        for bus in [*listeners, own]:
            bus.shutdown()


def test_a_send_only_bus_is_no_peer_and_costs_the_senders_nothing(channel):
    with UnixDatagramBus(channel) as rx, UnixDatagramBus(channel, receive=False) as tx, \
            UnixDatagramBus(channel, full_wait_s=0.0) as other:
        assert tx.socket_path.name.endswith(".tx") and tx.socket_path.name not in sockets_in(channel)
        msg = can.Message(arbitration_id=0x321, is_extended_id=False, data=b"\x05")
        tx.send(msg)
        assert same_frame(rx.recv(WAIT_S), msg) and same_frame(other.recv(WAIT_S), msg)
        assert tx.stats()["peers"] == 2
        rx.shutdown()
        for _ in range(50):                     # more than a datagram queue holds (10)
            other.send(msg)
        assert tx.recv(0.02) is None            # nothing was queued for the send-only bus ...
        assert other.stats()["peers"] == 0 and other.stats()["dropped_full"] == 0   # ... nor dropped for it


def test_software_filters_apply(channel):
    with UnixDatagramBus(channel) as tx, UnixDatagramBus(
        channel, can_filters=[{"can_id": 0x100, "can_mask": 0x7F0, "extended": False}]
    ) as rx:
        for arb in (0x300, 0x105, 0x400):
            tx.send(can.Message(arbitration_id=arb, is_extended_id=False))
        got = rx.recv(WAIT_S)
        assert got is not None and got.arbitration_id == 0x105
        assert rx.recv(0.05) is None


def test_peer_that_stops_reading_gets_counted_drops_and_sender_stays_bounded(channel, spawn):
    bound_s, frames_n = 0.02, 100
    silent = spawn(["-c", SILENT, str(channel)])
    with UnixDatagramBus(channel, full_wait_s=bound_s) as bus:
        longest = 0.0
        for i in range(frames_n):
            t0 = time.monotonic()
            bus.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes([i])))
            longest = max(longest, time.monotonic() - t0)
        stats, by_peer = bus.stats(), bus.drops_by_peer()
    assert stats["sent"] == frames_n
    assert stats["delivered"] + stats["dropped_full"] == frames_n  # nothing lost silently
    assert stats["delivered"] <= queue_capacity()
    assert stats["dropped_full"] >= frames_n - queue_capacity()
    assert sum(by_peer.values()) == stats["dropped_full"] and all(n.startswith(f"{silent.pid}-") for n in by_peer)
    assert longest < bound_s + 1.0  # bounded, not blocked (1 s covers host stalls)


def test_full_queue_that_drains_within_the_bound_loses_nothing(channel):
    extra = 20
    with UnixDatagramBus(channel, full_wait_s=30.0) as tx, UnixDatagramBus(channel) as rx:
        for i in range(queue_capacity()):  # fill the reader's queue
            tx.send(can.Message(arbitration_id=0x10, is_extended_id=False, data=bytes([i])))
        received: list[can.Message] = []

        def drain() -> None:
            time.sleep(0.05)
            deadline = time.monotonic() + WAIT_S
            while len(received) < queue_capacity() + extra and time.monotonic() < deadline:
                msg = rx.recv(0.5)
                if msg is not None:
                    received.append(msg)

        reader = threading.Thread(target=drain)
        reader.start()
        for i in range(extra):
            tx.send(can.Message(arbitration_id=0x11, is_extended_id=False, data=bytes([i])))
        reader.join(WAIT_S)
        stats = tx.stats()
    assert stats["dropped_full"] == 0 and stats["waits"] >= 1
    assert [m.data[0] for m in received if m.arbitration_id == 0x11] == list(range(extra))


def test_dead_peers_have_their_stale_socket_files_removed(channel, spawn):
    early = spawn(["-c", SILENT, str(channel)])
    late = spawn(["-c", SILENT, str(channel)])
    early.kill(), early.wait(timeout=WAIT_S)  # dies before the sender ever saw it
    names = sockets_in(channel)
    assert any(n.startswith(f"{early.pid}-") for n in names)
    with UnixDatagramBus(channel) as bus:
        bus.send(can.Message(arbitration_id=1, is_extended_id=False))  # connects to `late`
        late.kill(), late.wait(timeout=WAIT_S)  # dies while connected
        bus.send(can.Message(arbitration_id=2, is_extended_id=False))
        stats = bus.stats()
        left = sockets_in(channel)
    assert left == {bus.socket_path.name}
    assert stats["stale_removed"] == 2 and stats["dropped_peers_gone"] == 2 and stats["peers"] == 0


def test_shutdown_removes_the_own_socket_file_and_closes_the_bus(channel):
    bus = UnixDatagramBus(channel)
    path = bus.socket_path
    assert path.exists() and path.parent == channel
    bus.shutdown()
    bus.shutdown()  # idempotent
    assert not path.exists()
    with pytest.raises(can.CanOperationError):
        bus.send(can.Message(arbitration_id=1, is_extended_id=False))
    with pytest.raises(can.CanOperationError):
        bus.recv(0)


def test_named_channels_live_under_the_base_directory(channel):
    with UnixDatagramBus("bench0", base_dir=channel) as a, can.Bus(
        interface="rig_unix", channel="bench0", base_dir=str(channel)
    ) as b:
        assert a.socket_path.parent == channel / "bench0" and oct((channel / "bench0").stat().st_mode & 0o777) == "0o700"
        a.send(can.Message(arbitration_id=0x42, is_extended_id=False, data=b"\x42"))
        assert b.recv(WAIT_S).data == bytearray(b"\x42")
    with pytest.raises(can.CanInitializationError):
        UnixDatagramBus("a/b", base_dir=channel)


def test_malformed_frames_are_refused(channel):
    with UnixDatagramBus(channel) as bus:
        with pytest.raises(ValueError):
            bus.send(can.Message(arbitration_id=0x800, is_extended_id=False))
        with pytest.raises(ValueError):
            bus.send(can.Message(arbitration_id=1, is_extended_id=False, is_fd=True, data=bytes(12)))
        raw = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        raw.sendto(b"not a frame", os.fspath(bus.socket_path))
        raw.close()
        assert bus.recv(0.5) is None
        assert bus.stats()["bad_frames"] == 1


def test_can_logger_records_the_frames_sent(channel, spawn, tmp_path):
    log_file = tmp_path / "traffic.asc"
    before = sockets_in(channel)
    logger = spawn(["-m", "can.logger", "-i", "rig_unix", "-c", str(channel), "-f", str(log_file)], ready=False)
    deadline = time.monotonic() + WAIT_S
    while sockets_in(channel) == before:
        assert logger.poll() is None and time.monotonic() < deadline, "can.logger did not join the channel"
        time.sleep(0.05)
    sent = [can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=bytes([i, 0xA5])) for i in range(5)]
    with UnixDatagramBus(channel, full_wait_s=WAIT_S) as bus:
        for msg in sent:
            bus.send(msg)
        # Fillers with a long bound: when the last one is delivered, the logger
        # has dequeued (and so written) every frame before the first filler.
        for _ in range(queue_capacity() + 1):
            bus.send(can.Message(arbitration_id=0x7F0, is_extended_id=False))
        assert bus.stats()["dropped_full"] == 0
    os.kill(logger.pid, signal.SIGINT)
    assert logger.wait(timeout=WAIT_S) == 0, logger.stderr.read()
    logged = [m for m in can.LogReader(log_file) if m.arbitration_id != 0x7F0]
    assert [(m.arbitration_id, bytes(m.data)) for m in logged] == [(m.arbitration_id, bytes(m.data)) for m in sent]
    assert "100" in log_file.read_text()


def _records(msgs: list[can.Message]) -> bytes:
    """The wire records of ``msgs``, packed as one batch (the struct layout of FRAME, by hand)."""
    return b"".join(FRAME.pack(1, 0, 0, m.arbitration_id, 0.0, len(m.data), bytes(m.data)) for m in msgs)


def test_a_batch_of_records_takes_one_queue_place_and_arrives_frame_by_frame(channel):
    batch = [can.Message(arbitration_id=0x100 + i, is_extended_id=False, data=bytes([i] * 8)) for i in range(6)]
    with UnixDatagramBus(channel) as tx, UnixDatagramBus(channel) as rx:
        for _ in range(9):                         # 9 datagrams of 6 frames: within the 10-datagram queue
            tx.send_records(_records(batch))
        got = [rx.recv(1.0) for _ in range(54)]
        assert rx.recv(0.05) is None
        assert tx.stats()["sent"] == 54 and tx.stats()["dropped_full"] == 0
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(b.arbitration_id, bytes(b.data)) for b in batch] * 9


def test_drain_records_hands_every_queued_record_to_a_decoder_without_waiting(channel):
    batch = [can.Message(arbitration_id=0x200 + i, is_extended_id=False, data=bytes([i])) for i in range(3)]
    with UnixDatagramBus(channel) as tx, UnixDatagramBus(channel) as rx:
        buf = bytearray(FRAME.size * 16 * 8)
        assert rx.drain_records(buf) == (0, 0)     # nothing queued: returns at once
        tx.send_records(_records(batch))
        tx.send(batch[0])
        time.sleep(0.05)
        n, datagrams = rx.drain_records(buf)
        assert (n, datagrams) == (4 * FRAME.size, 2)
        ids = [FRAME.unpack_from(buf, k * FRAME.size)[3] for k in range(4)]
        assert ids == [0x200, 0x201, 0x202, 0x200]
        assert rx.stats()["received"] == 4


def test_a_datagram_that_is_not_whole_records_is_refused(channel):
    with UnixDatagramBus(channel) as tx:
        with pytest.raises(ValueError):
            tx.send_records(b"\x01" * (FRAME.size + 3))
        with pytest.raises(ValueError):
            tx.send_records(b"\x01" * (FRAME.size * 17))
