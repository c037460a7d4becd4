"""One frame through the emulator and back (``make bench``; not part of ``make test``).

Against ``rig emulate`` of the A7V stand (the real process, ``rig_unix`` CAN, pymodbus on 127.0.0.1),
each with a reference measured in the same run (tests/bench/echo_refs.py):

* **CAN echo**: ``TEST_Echo`` with a token until ``STAND_Echo`` with that token arrives; the emulator
  answers on reception, between ticks.  Reference: an 84-byte datagram through a bare child process.
* **CAN command -> measurement**: ``RIG_Command`` with the stroke limiter 0.01 lower until the first
  ``STAND_A7V`` frame whose displacement has dropped.  At rest (EM off, no pressure) the piston lies
  on the limiter, which moves at 2 /s: the first model tick after the command moves k_hat by 0.002
  (20 bits), so the first frame published after the command was applied shows it.  The command is
  applied when it arrives, the model advances at the next tick: the bound is one tick plus the path.
  Sent at a random phase of the tick; also right after a frame arrived (the phase the round-trip
  bench of test_bench_realtime.py sends at: a whole tick to wait).
* **Modbus write + read back**: a coil write and a coil read (two requests, the README's figure);
  the float32 speed setpoint written and read back by two requests and by one FC23 (read/write
  multiple registers); with the client's TCP_NODELAY on.  Reference: a bare TCP ping-pong.

Every request is sent at a random phase of the emulator's 1 ms tick.  Figures [µs] are printed and
written to ``out/bench/echo.json``; nothing is asserted about time.
"""
from __future__ import annotations

import json
import os
import random
import select
import socket
import struct
import sys
import time
from pathlib import Path


sys.path.insert(0, str(Path(__file__).parent))
from echo_refs import random_phase, stats_us, tcp_pingpong, unix_pingpong  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "out" / "bench"
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"
N = int(os.environ.get("RIG_BENCH_ECHO_N", "1000"))
RECORD = 84


class _Harness:
    """A ``rig_unix`` node on the emulator's channel that reads raw records (no python-can decode)."""

    def __init__(self, channel: str):
        import can

        from drivers.can_codec import CanCodec
        from rig.a7v_run import DEFAULT_DBC

        self.codec = CanCodec(DEFAULT_DBC)
        self.bus = can.Bus(interface="rig_unix", channel=channel, rescan_s=0.05)
        self.fd = self.bus.fileno()
        self.buf = bytearray(RECORD * 16 * 64)
        self.counter = {"TEST_Echo": 0, "RIG_Command": 0}

    def close(self) -> None:
        self.bus.shutdown()

    def flush(self) -> None:
        while self.bus.drain_records(self.buf)[1]:
            pass

    def wait_record(self, frame_id: int, accept, timeout_s: float = 1.0) -> bool:
        """Until a record of ``frame_id`` whose 8 data bytes satisfy ``accept`` arrives."""
        end = time.perf_counter() + timeout_s
        while True:
            left = end - time.perf_counter()
            if left <= 0 or not select.select((self.fd,), (), (), left)[0]:
                return False
            size, _ = self.bus.drain_records(self.buf)
            for off in range(0, size, RECORD):
                if struct.unpack_from("<I", self.buf, off + 4)[0] == frame_id and accept(self.buf[off + 20:off + 28]):
                    return True

    def message(self, frame: str, values: dict):
        c = self.counter[frame]
        self.counter[frame] = c + 1
        return self.codec.encode(frame, values, counter=c)


def can_echo(h: _Harness, n: int, seed: int = 3) -> list[float]:
    """``n`` echo round trips [s] (tokens 1..n modulo 2**16, random phase)."""
    answer = h.codec.frame_id("STAND_Echo")
    msgs = [h.message("TEST_Echo", {"test/echo_token": float(i % 65536)}) for i in range(1, n + 1)]
    rng, out = random.Random(seed), []
    for i, msg in enumerate(msgs, start=1):
        h.flush()
        random_phase(rng)
        t0 = time.perf_counter()
        h.bus.send(msg)
        token = struct.pack("<H", i % 65536)
        if h.wait_record(answer, lambda data: bytes(data[:2]) == token):
            out.append(time.perf_counter() - t0)
    return out


def _displacement(data) -> float:
    return (data[0] | data[1] << 8) * 1e-4         # STAND_A7V_Displacement: bits 0-15, 0.0001 per bit


def _command(h: _Harness, k: float):
    return h.message("RIG_Command", {"a7v/displacement_setpoint": k, "valve/relief_setpoint": 0.0,
                                     "valve/relief_active": 0.0})


def command_to_measurement(h: _Harness, n: int, locked: bool = False, seed: int = 4) -> list[float]:
    """``n`` stroke-limiter steps of -0.01 until STAND_A7V shows the drop [s] (see the module docstring).

    ``locked``: send right after a STAND_A7V frame arrived instead of at a random phase.
    """
    a7v = h.codec.frame_id("STAND_A7V")
    rng, out, k = random.Random(seed), [], 1.0
    h.bus.send(_command(h, k))
    time.sleep(0.6)                               # the limiter back at k_max: 0.8 at 2 /s
    for _attempt in range(3 * n):
        if len(out) >= n:
            break
        if k < 0.35:
            k = 1.0
            h.bus.send(_command(h, k))
            time.sleep(0.4)
        k = round(k - 0.01, 4)
        msg = _command(h, k)
        time.sleep(0.008)                         # the last step settled (0.01 at 2 /s: 5 ms)
        h.flush()
        now: list[float] = []
        if not h.wait_record(a7v, lambda d: now.append(_displacement(d)) is None):
            continue
        if not locked:
            random_phase(rng)
        t0 = time.perf_counter()
        h.bus.send(msg)
        if h.wait_record(a7v, lambda d: _displacement(d) < now[-1] - 5e-4):
            out.append(time.perf_counter() - t0)
    return out


def tick_intervals(h: _Harness, seconds: float = 3.0) -> list[float]:
    """Arrival intervals of STAND_Speeds (1 ms, one per tick) over ``seconds`` [s]: the tick schedule as a
    receiver sees it, while the loop waits on its socket."""
    ident, stamps = h.codec.frame_id("STAND_Speeds"), []
    end = time.perf_counter() + seconds
    h.flush()
    while time.perf_counter() < end:
        if h.wait_record(ident, lambda _d: True, 0.1):
            stamps.append(time.perf_counter())
    return [b - a for a, b in zip(stamps, stamps[1:])]


def _regs(rpm: float) -> list[int]:
    hi, lo = struct.unpack(">HH", struct.pack(">f", rpm))     # the map's float32, high word first
    return [hi, lo]


def modbus_round_trips(port: int, n: int, how: str, nodelay: bool, seed: int = 5) -> list[float]:
    """``n`` write + read-back pairs [s]: ``coil`` (valve/px10_reverse, FC05 + FC01), ``regs``
    (em/speed_setpoint, FC16 + FC03) or ``fc23`` (the same in one FC23 request)."""
    from pymodbus.client import ModbusTcpClient

    client = ModbusTcpClient("127.0.0.1", port=port, timeout=1.0)
    client.connect()
    if nodelay:
        client.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    rng, out = random.Random(seed), []
    try:
        for i in range(n):
            on = bool(i % 2)
            regs = _regs(100.0 if on else 200.0)
            random_phase(rng)
            t0 = time.perf_counter()
            if how == "coil":
                client.write_coil(1, on, device_id=2)
                r = client.read_coils(1, count=1, device_id=2)
                ok = not r.isError() and bool(r.bits[0]) == on
            elif how == "regs":
                client.write_registers(0, regs, device_id=1)
                r = client.read_holding_registers(0, count=2, device_id=1)
                ok = not r.isError() and list(r.registers) == regs
            else:
                r = client.readwrite_registers(read_address=0, read_count=2, write_address=0, values=regs,
                                               device_id=1)
                ok = not r.isError() and list(r.registers) == regs
            if ok:
                out.append(time.perf_counter() - t0)
    finally:
        client.close()
    return out


def test_bench_echo_through_the_emulator():
    from rig.run_setup import emulator_process

    res: dict = {"n": N}
    res["ref_unix_dgram_pingpong_us"] = stats_us(unix_pingpong(N))
    res["ref_tcp_pingpong_us"] = stats_us(tcp_pingpong(N))
    with emulator_process(STAND, []) as emu:
        h = _Harness(emu["can_channel"])
        try:
            res["stand_speeds_interval_us"] = stats_us(tick_intervals(h))
            res["can_echo_us"] = stats_us(can_echo(h, N))
            res["can_command_to_measurement_us"] = stats_us(command_to_measurement(h, max(100, N // 4)))
            res["can_command_to_measurement_after_a_frame_us"] = stats_us(
                command_to_measurement(h, max(100, N // 4), locked=True))
        finally:
            h.close()
        port = int(emu["modbus_port"])
        for how in ("coil", "regs", "fc23"):
            for nodelay in (False, True):
                key = f"modbus_{how}_write_read{'_nodelay' if nodelay else ''}_us"
                res[key] = stats_us(modbus_round_trips(port, N, how, nodelay))
    res["goal"] = "CAN echo p50 <= 150 us; Modbus write + read p50 <= 400 us; command -> measurement <= 1 tick + 150 us"
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "echo.json").write_text(json.dumps(res, indent=1))
    print()
    for key, v in res.items():
        if isinstance(v, dict):
            print(f"{key:50s} p1 {_f(v['p1'])} p50 {_f(v['p50'])} p99 {_f(v['p99'])} us  n={v['n']}")


def _f(x: float | None) -> str:
    return f"{x:8.1f}" if x is not None else "     nan"
