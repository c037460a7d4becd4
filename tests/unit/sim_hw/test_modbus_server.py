"""The emulator's Modbus server and the controller's poller, over a real TCP socket on 127.0.0.1.

No test asserts timing: this machine class stalls for up to 200 ms, so waits
are bounded generously and only their outcome is checked.
"""
from __future__ import annotations

import math
import re
import shutil
import socket
import struct
import subprocess
import time
from pathlib import Path
from typing import Callable

import pytest
from pymodbus.client import ModbusTcpClient

from drivers.modbus_map import load_register_map
from drivers.modbus_poller import ModbusPoller
from foundation.errors import ConfigError
from foundation.units import to_si
from sim_hw.modbus_server import ModbusServer

ROOT = Path(__file__).resolve().parents[3]
MAP_YAML = ROOT / "config" / "modbus" / "a7v_zm44_kes.yaml"
WAIT_S = 15.0  # generous bound for anything that should take milliseconds


def wait_until(predicate: Callable[[], bool], timeout: float = WAIT_S) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


def tolerance(s, value_si: float) -> float:
    """Half a count of the register's scale in SI (integers); float32 rounding (floats)."""
    if s.dtype == "bool":
        return 0.0
    if s.dtype == "float32":
        return abs(value_si) * 2.0 ** -23 + 1e-12
    step = to_si(s.scale, s.unit, s.si_unit) - to_si(0.0, s.unit, s.si_unit)
    return 0.5 * step * (1 + 1e-9)


def sample_value(s, k: float = 0.37) -> float:
    """A value inside the range, in SI (1 for bools)."""
    if s.dtype == "bool":
        return 1.0
    return to_si(s.lo + k * (s.hi - s.lo), s.unit, s.si_unit)



@pytest.fixture(scope="module")
def rmap():
    return load_register_map(MAP_YAML)


@pytest.fixture
def server(rmap):
    srv = ModbusServer(rmap, port=0)
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture
def pmap(rmap, server):
    """The map as the poller sees it: the server's port, short timeout and back-off."""
    return rmap.with_transport(port=server.address[1], timeout_s=0.3, reconnect_min_s=0.02,
                               reconnect_max_s=0.2)


@pytest.fixture
def poller(pmap):
    p = ModbusPoller(pmap)
    p.start()
    yield p
    p.stop()


@pytest.fixture
def client(server):
    c = ModbusTcpClient("127.0.0.1", port=server.address[1], timeout=2.0, retries=0)
    assert c.connect()
    yield c
    c.close()


# ---------------------------------------------------------------- server -> poller
def test_every_signal_round_trips_from_server_to_poller(rmap, server, poller):
    values = {name: sample_value(s) for name, s in rmap.signals.items()}
    server.set_measurements(values)

    def arrived() -> bool:
        return all(abs(poller.latest(n)[0] - v) <= tolerance(rmap.signal(n), v) for n, v in values.items())

    assert wait_until(arrived), {n: (poller.latest(n)[0], v) for n, v in values.items()}
    for name in values:
        assert poller.latest(name)[1] < WAIT_S


def test_the_pollers_table_holds_what_latest_gives(rmap, server, poller):
    values = {name: sample_value(s) for name, s in rmap.signals.items()}
    server.set_measurements(values)
    assert wait_until(lambda: all(abs(poller.latest(n)[0] - v) <= tolerance(rmap.signal(n), v)
                                  for n, v in values.items()))
    poller.stop()                                   # nothing moves now
    seq, tv, tt = poller.table()
    assert seq[0] % 2 == 0 and seq[0] > 0
    now = time.monotonic()
    for i, name in enumerate(poller.table_names):
        v, age = poller.latest(name)
        assert tv[i] == v and abs((now - tt[i]) - age) < 1.0


def test_negative_and_extreme_values_round_trip(rmap, server, poller):
    values = {"oil/tank_temperature": to_si(-12.3, "degC", "K"), "em/drive_speed": -1450.0 * 2 * math.pi / 60,
              "em/fault_code": 65535.0, "em/current": 100.0}
    server.set_measurements(values)
    assert wait_until(lambda: all(abs(poller.latest(n)[0] - v) <= tolerance(rmap.signal(n), v)
                                  for n, v in values.items()))


def test_measurements_saturate_at_the_range(server, poller):
    server.set_measurement("em/current", 250.0)
    assert server.value("em/current") == 100.0
    assert wait_until(lambda: poller.latest("em/current")[0] == 100.0)
    assert server.stats()["saturated"] == 1


def test_nothing_read_yet_is_nan_with_infinite_age(pmap):
    p = ModbusPoller(pmap)  # not started
    value, age = p.latest("oil/tank_temperature")
    assert math.isnan(value) and age == math.inf


# ---------------------------------------------------------------- poller -> server
def test_poller_writes_reach_the_server_for_rw_registers(rmap, server, poller):
    seen: list[tuple[str, float]] = []
    server.on_write(lambda name, value: seen.append((name, value)))
    writable = {n: sample_value(s, 0.61) for n, s in rmap.signals.items() if s.writable}
    # relief valve 13 is commanded on CAN: only its feedbacks (access r) are on Modbus
    assert set(writable) == {"em/enable", "em/speed_setpoint", "valve/px10_reverse", "valve/px06"}
    for name, value in writable.items():
        poller.write(name, value)
    assert wait_until(lambda: all(abs(server.get_command(n) - v) <= tolerance(rmap.signal(n), v)
                                  for n, v in writable.items()))
    seq, written = server.written_since(0)
    assert set(written) == set(writable) and seq >= len(writable)
    assert {n for n, _ in seen} == set(writable)
    # and the poller reads its commands back
    assert wait_until(lambda: all(abs(poller.latest(n)[0] - v) <= tolerance(rmap.signal(n), v)
                                  for n, v in writable.items()))
    assert poller.stats()["writes_sent"] >= len(writable)


def test_the_newest_queued_value_wins(server, poller):
    rpm = 2 * math.pi / 60
    for n in (1000, 1500, 2000, 2500):  # rpm, exact in float32
        poller.write("em/speed_setpoint", n * rpm)
    assert wait_until(lambda: server.get_command("em/speed_setpoint") == pytest.approx(2500 * rpm, rel=1e-7))
    assert wait_until(lambda: poller.pending_writes() == 0)
    assert server.get_command("em/speed_setpoint") == pytest.approx(2500 * rpm, rel=1e-7)


def test_poller_refuses_writes_to_read_only_signals_and_out_of_range_values(server, poller):
    with pytest.raises(ValueError, match="read only"):
        poller.write("em/fault_code", 3)
    with pytest.raises(ValueError, match="read only"):
        poller.write("io/estop", 1)
    with pytest.raises(ValueError, match="read only"):
        poller.write("valve/relief_setpoint_fb", 25e5)
    with pytest.raises(ValueError, match="outside the range"):
        poller.write("em/speed_setpoint", 4000 * 2 * math.pi / 60)  # range 0..3000 rpm
    assert poller.pending_writes() == 0 and server.write_seq == 0


def test_write_to_a_read_only_register_gets_an_exception_response(rmap, server, client):
    fault = rmap.signal("em/fault_code")
    server.set_measurement("em/fault_code", 7)
    server.flush()
    rsp = client.write_register(fault.address, 0, device_id=fault.unit_id)
    assert rsp.isError() and rsp.exception_code == 0x02  # ILLEGAL DATA ADDRESS
    half = rmap.signal("em/speed_setpoint")
    rsp = client.write_register(half.address, 0x4000, device_id=half.unit_id)  # half a float32
    assert rsp.isError() and rsp.exception_code == 0x02
    rsp = client.write_coil(7, True, device_id=2)  # a coil the map does not declare
    assert rsp.isError() and rsp.exception_code == 0x02
    rsp = client.write_registers(half.address, list(struct.unpack(">HH", struct.pack(">f", 9000.0))),
                                 device_id=half.unit_id)  # 9000 rpm, beyond the range
    assert rsp.isError() and rsp.exception_code == 0x03  # ILLEGAL DATA VALUE
    assert client.read_holding_registers(fault.address, count=1, device_id=1).registers == [7]
    assert server.write_seq == 0


def test_undeclared_addresses_unknown_units_and_functions(server, client):
    rsp = client.read_holding_registers(2, count=1, device_id=1)  # gap between 40002 and 40011
    assert rsp.isError() and rsp.exception_code == 0x02
    rsp = client.read_input_registers(0, count=1, device_id=42)
    assert rsp.isError() and rsp.exception_code == 0x0B  # gateway: target failed to respond
    rsp = client.mask_write_register(address=0, and_mask=0xFFFF, or_mask=0, device_id=1)   # FC22
    assert rsp.isError() and rsp.exception_code == 0x01  # ILLEGAL FUNCTION
    rsp = client.readwrite_registers(read_address=0, read_count=1, write_address=0, values=[1], device_id=2)
    assert rsp.isError() and rsp.exception_code == 0x02  # FC23 on a unit without holding registers


def _f32(rpm: float) -> list[int]:
    return list(struct.unpack(">HH", struct.pack(">f", rpm)))


def test_fc23_writes_then_reads_in_one_request_and_a_refused_part_writes_nothing(server, client):
    seen = []
    server.on_write(lambda name, value: seen.append((name, value)))
    rsp = client.readwrite_registers(read_address=0, read_count=2, write_address=0, values=_f32(1500.0), device_id=1)
    assert not rsp.isError() and list(rsp.registers) == _f32(1500.0)      # the write first, then the read
    assert server.get_command("em/speed_setpoint") == pytest.approx(to_si(1500.0, "rpm", "rad/s"))
    assert [n for n, _v in seen] == ["em/speed_setpoint"] and server.write_seq == 1
    for bad in (dict(read_address=0, read_count=3, write_address=0, values=_f32(100.0)),   # read: unmapped 2
                dict(read_address=0, read_count=2, write_address=0, values=_f32(100.0)[:1]),  # half a float
                dict(read_address=0, read_count=2, write_address=10, values=[1]),             # read-only
                dict(read_address=0, read_count=2, write_address=0, values=_f32(9000.0))):    # out of range
        rsp = client.readwrite_registers(device_id=1, **bad)
        assert rsp.isError() and rsp.exception_code in (0x02, 0x03), bad
    assert server.write_seq == 1 and len(seen) == 1
    assert client.read_holding_registers(0, count=2, device_id=1).registers == _f32(1500.0)


# ---------------------------------------------------------------- fault switches
def test_silence_counts_timeouts_and_the_poller_reconnects_when_it_ends(server, poller):
    server.set_measurement("oil/tank_temperature", to_si(30.0, "degC", "K"))
    assert wait_until(lambda: poller.latest("oil/tank_temperature")[0] == pytest.approx(303.15))
    server.silence(True)
    assert wait_until(lambda: poller.stats()["timeouts"] >= 2)
    assert server.stats()["dropped"] >= 2
    server.set_measurement("oil/tank_temperature", to_si(55.0, "degC", "K"))
    before = poller.stats()["reconnects"]
    server.silence(False)
    assert wait_until(lambda: poller.latest("oil/tank_temperature")[0] == pytest.approx(328.15))
    stats = poller.stats()
    assert stats["reconnects"] >= max(1, before) and stats["connected"]
    assert wait_until(lambda: poller.latest("em/enable")[1] < 1.0)  # fresh again


def test_exception_mode_is_counted_and_served_values_stay_stale(server, poller):
    assert wait_until(lambda: poller.stats()["round_trips"] > 0)
    server.exception(True, code=0x06)  # SERVER DEVICE BUSY
    assert wait_until(lambda: poller.stats()["exception_codes"].get(6, 0) >= 3)
    assert server.stats()["exception_06"] >= 3
    server.set_measurement("em/current", 12.34)
    time.sleep(0.2)
    assert poller.latest("em/current")[0] != pytest.approx(12.34)
    server.exception(False)
    assert wait_until(lambda: poller.latest("em/current")[0] == pytest.approx(12.34))
    assert poller.stats()["exceptions"] >= 3


def test_poller_survives_a_server_restart(rmap, pmap, server, poller):
    assert wait_until(lambda: poller.stats()["connected"])
    server.stop()
    assert wait_until(lambda: poller.stats()["connection_errors"] > 0)
    again = ModbusServer(pmap)  # same port
    again.start()
    try:
        again.set_measurement("em/current", 4.2)
        assert wait_until(lambda: poller.latest("em/current")[0] == pytest.approx(4.2))
        assert poller.stats()["reconnects"] >= 1
    finally:
        again.stop()


# ---------------------------------------------------------------- binding, lifecycle
def listening_addresses(port: int) -> list[str] | None:
    """Local addresses with a TCP listener on ``port`` (psutil, else ``ss -ltn``; None if neither)."""
    try:
        import psutil
    except ImportError:
        psutil = None
    if psutil is not None:
        return sorted(c.laddr.ip for c in psutil.Process().net_connections(kind="inet")
                      if c.status == psutil.CONN_LISTEN and c.laddr.port == port)
    if shutil.which("ss") is None:
        return None
    out = subprocess.run(["ss", "-Hltn"], capture_output=True, text=True, timeout=30).stdout
    return sorted(m.group(1).strip("[]") for m in re.finditer(r"\s(\S+):(\d+)\s", out)
                  if int(m.group(2)) == port)


def non_loopback_addresses() -> list[str]:
    """IPv4 addresses of this machine other than 127.x (psutil, else the default route's source)."""
    try:
        import psutil

        found = {a.address for addrs in psutil.net_if_addrs().values() for a in addrs
                 if a.family == socket.AF_INET}
    except ImportError:
        found = set()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.connect(("192.0.2.1", 9))  # no packet is sent; picks the outgoing address
                found.add(s.getsockname()[0])
            except OSError:
                pass
    return sorted(a for a in found if not a.startswith("127."))


def test_server_listens_on_loopback_only(server):
    port = server.address[1]
    assert server.address[0] == "127.0.0.1"
    listening = listening_addresses(port)
    if listening is not None:
        assert listening == ["127.0.0.1"]
    others = non_loopback_addresses()
    for ip in others:  # nobody answers on the machine's other addresses
        with pytest.raises(OSError):
            socket.create_connection((ip, port), timeout=2.0).close()
    if listening is None and not others:
        pytest.skip("neither psutil nor ss, and no non-loopback address to try")


def test_wildcard_host_is_refused(rmap):
    with pytest.raises(ConfigError, match="wildcard"):
        ModbusServer(rmap.with_transport(host="0.0.0.0"))


def test_start_and_stop_are_idempotent_and_free_the_port(rmap, server, poller):
    port = server.address[1]
    server.start()
    assert server.address[1] == port
    poller.start()
    server.stop()
    server.stop()
    poller.stop()
    poller.stop()
    with socket.socket() as s:  # the port can be bound again
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))


def test_stats_report_round_trips_and_percentiles(poller):
    assert wait_until(lambda: poller.stats()["round_trips"] >= 20)
    st = poller.stats()
    assert {"round_trips", "timeouts", "exceptions", "reconnects", "last_rtt_s", "rtt_p50_s",
            "rtt_p99_s"} <= set(st)
    assert 0 < st["rtt_p50_s"] <= st["rtt_p99_s"]


# ---------------------------------------------------------------- a third-party master
MBPOLL = shutil.which("mbpoll")


def mbpoll(port: int, *args: str) -> subprocess.CompletedProcess:
    assert MBPOLL is not None
    return subprocess.run([MBPOLL, "-m", "tcp", "-1", "-o", "5", "-p", str(port), *args],
                          capture_output=True, text=True, timeout=60)


def polled(out: str) -> dict[int, str]:
    return {int(ref): val for ref, val in re.findall(r"^\[(\d+)\]:\s+(\S+)", out, re.M)}


@pytest.mark.skipif(MBPOLL is None, reason="mbpoll (Debian package mbpoll) is not on PATH")
def test_mbpoll_reads_and_writes_the_emulator(rmap, server):
    port = server.address[1]
    server.set_measurements({"oil/tank_temperature": to_si(40.0, "degC", "K"),
                             "em/winding_temperature": to_si(-5.5, "degC", "K"),
                             "em/drive_speed": 1432.5 * 2 * math.pi / 60, "io/estop": 1.0,
                             "valve/relief_active_fb": 1.0, "valve/relief_setpoint_fb": 85e5})
    server.flush()
    r = mbpoll(port, "-a", "3", "-t", "3", "-r", "1", "-c", "2", "127.0.0.1")  # 30001, 30002
    assert r.returncode == 0, r.stdout + r.stderr
    assert polled(r.stdout) == {1: "400", 2: str(0x10000 - 55)}  # mbpoll prints registers unsigned
    r = mbpoll(port, "-a", "1", "-t", "3:float", "-B", "-r", "1", "127.0.0.1")
    assert r.returncode == 0 and float(polled(r.stdout)[1]) == pytest.approx(1432.5, abs=0.01)
    r = mbpoll(port, "-a", "2", "-t", "1", "-r", "1", "-c", "3", "127.0.0.1")  # 10001..10003
    assert polled(r.stdout) == {1: "1", 2: "0", 3: "1"}
    r = mbpoll(port, "-a", "2", "-t", "3", "-r", "1", "127.0.0.1")  # relief setpoint fb 30001, 0.01 bar
    assert r.returncode == 0, r.stdout + r.stderr
    assert polled(r.stdout) == {1: "8500"}
    # writes: PX10 coil 00002, PX06 coil 00003, speed setpoint float 40001/2
    r = mbpoll(port, "-a", "2", "-t", "0", "-r", "2", "127.0.0.1", "1")
    assert r.returncode == 0, r.stdout + r.stderr
    assert server.get_command("valve/px10_reverse") == 1.0
    r = mbpoll(port, "-a", "2", "-t", "0", "-r", "3", "127.0.0.1", "1")
    assert r.returncode == 0 and server.get_command("valve/px06") == 1.0
    r = mbpoll(port, "-a", "1", "-t", "4:float", "-B", "-r", "1", "127.0.0.1", "1450.5")
    assert r.returncode == 0
    assert server.get_command("em/speed_setpoint") == pytest.approx(1450.5 * 2 * math.pi / 60, rel=1e-6)
    # a read-only register: mbpoll reports the exception and fails
    r = mbpoll(port, "-a", "1", "-t", "4", "-r", "11", "127.0.0.1", "0")
    assert r.returncode != 0 and "Illegal data address" in r.stdout + r.stderr
    # relief valve 13's former commands (coil 00001, holding 40001 of unit 2) are no longer declared
    for table, value in (("0", "1"), ("4", "8500")):
        r = mbpoll(port, "-a", "2", "-t", table, "-r", "1", "127.0.0.1", value)
        assert r.returncode != 0 and "Illegal data address" in r.stdout + r.stderr
    assert server.write_seq == 3


def test_a_request_that_waits_is_finished_as_a_task_with_its_outcome():
    """The handler drives a request's coroutine by hand; one that waits (the datastore never does) goes on
    as a task, and sees what it waited for -- a result or an exception."""
    import asyncio

    from sim_hw.modbus_handler import _finish

    async def main(outcome):
        loop = asyncio.get_running_loop()
        fut, got = loop.create_future(), []

        async def request():
            await asyncio.sleep(0)
            got.append(await fut)

        coro = request()
        task = loop.create_task(_finish(coro, coro.send(None)))      # the first step, by hand
        loop.call_later(0.01, outcome, fut)
        await task
        return got

    assert asyncio.run(main(lambda f: f.set_result(42))) == [42]
    with pytest.raises(KeyError):
        asyncio.run(main(lambda f: f.set_exception(KeyError("x"))))
