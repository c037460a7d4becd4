"""Security of what the project starts: loopback-only servers, map-enforced Modbus writes, no usage analytics.

* Every TCP listener of every process the project starts is on 127.0.0.1:
  the emulator (``rig emulate`` through sim_hw.launcher), everything
  ``rig run`` starts (the emulator, the logger that feeds rerun, on
  socketcan the ``rig-wire-io`` helper), and the Dask LocalCluster of rig.sweep_runner
  (scheduler, dashboard, nanny, worker).  Listeners are read from
  ``/proc/<pid>/net/tcp{,6}`` and matched to the process by the socket
  inodes in ``/proc/<pid>/fd`` (no psutil needed).
* The emulator's Modbus server takes writes only where the register map
  says ``rw``; everything else gets an exception response and changes
  nothing (a real pymodbus client against the real server on loopback).
* Usage analytics are off in every child: ``RERUN_DISABLE_ANALYTICS=1`` and
  ``CI=1`` (the switch rerun-sdk 0.46 actually reads) are in the environment
  each child was started with (``/proc/<pid>/environ``), also when the
  parent's environment had neither.

Nothing here asserts timing: every wait is a generous bound on a condition.
"""
from __future__ import annotations

import functools
import ipaddress
import math
import os
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from pymodbus.client import ModbusTcpClient

from drivers.modbus_map import load_register_map
from foundation.units import to_si
from sim_hw.launcher import EmulatorProcess
from sim_hw.modbus_server import ModbusServer

ROOT = Path(__file__).resolve().parents[2]
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"
RMAP = ROOT / "config" / "modbus" / "a7v_zm44_kes.yaml"
SMOKE = ROOT / "config" / "cyclograms" / "stand_smoke.yaml"
READY_TIMEOUT_S = 120.0     # the first start may compile the numba kernels
ANALYTICS_OFF = {"RERUN_DISABLE_ANALYTICS": "1", "CI": "1"}
ANALYTICS_VARS = ("RERUN_DISABLE_ANALYTICS", "CI", "FORCE_RERUN_ANALYTICS")


# ---------------------------------------------------------------- /proc helpers
def _hex_ip(text: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    """The address of a /proc/net/tcp{,6} ``local_address`` field (host byte order per 32-bit word)."""
    raw = bytes.fromhex(text)
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
    return ipaddress.ip_address(words)


def listeners(pid: int) -> list[tuple[str, int]]:
    """TCP sockets in LISTEN state owned by ``pid``: ``[(address, port), ...]``; [] if it is gone."""
    inodes = set()
    try:
        for fd in os.listdir(f"/proc/{pid}/fd"):
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:["):
                inodes.add(link[8:-1])
    except OSError:
        return []
    out = []
    for table in ("tcp", "tcp6"):
        try:
            lines = Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if f[3] != "0A" or f[9] not in inodes:           # 0A = LISTEN; field 9 = inode
                continue
            addr, port = f[1].rsplit(":", 1)
            out.append((str(_hex_ip(addr)), int(port, 16)))
    return out


def is_loopback(address: str) -> bool:
    ip = ipaddress.ip_address(address)
    mapped = getattr(ip, "ipv4_mapped", None)
    return (mapped or ip).is_loopback


def environ(pid: int) -> dict[str, str] | None:
    """The environment ``pid`` was started with (None if it is gone)."""
    try:
        raw = Path(f"/proc/{pid}/environ").read_bytes()
    except OSError:
        return None
    return dict(item.split("=", 1) for item in raw.decode("utf-8", "replace").split("\0") if "=" in item)


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode("utf-8", "replace")
    except OSError:
        return ""


def descendants(pid: int) -> list[int]:
    """Every living descendant of ``pid`` (children, grandchildren ...)."""
    parent: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        parent[int(entry)] = int(stat.rsplit(")", 1)[1].split()[1])    # field 4 (ppid), after "(comm)"
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parent.items() if pp == p]
        out += kids
        todo += kids
    return out


def wait_for(cond, timeout: float, what: str, poll: float = 0.05):
    end = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > end:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(poll)


def _clean_env(**extra: str) -> dict[str, str]:
    """This process's environment without any analytics switch (the project must set them itself)."""
    env = {k: v for k, v in os.environ.items() if k not in ANALYTICS_VARS}
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
    env.update(extra)
    return env


@pytest.fixture
def no_analytics_env(monkeypatch):
    """Remove the analytics switches from this process's environment for the test (restored after)."""
    for k in ANALYTICS_VARS:
        monkeypatch.setenv(k, "placeholder")    # records the original value (or its absence) ...
        monkeypatch.delenv(k)                   # ... which teardown restores


# ---------------------------------------------------------------- (a) binding, (c) analytics: the emulator
def test_the_emulator_listens_on_loopback_only_and_runs_without_analytics(no_analytics_env):
    d = tempfile.mkdtemp(prefix="rigsec", dir="/tmp")          # UNIX socket paths are limited to 107 bytes
    emu = EmulatorProcess(STAND, os.path.join(d, "can"))
    try:
        ready = emu.wait_ready(READY_TIMEOUT_S)
        port = int(ready["modbus_port"])
        pids = [emu.pid] + descendants(emu.pid)
        found = wait_for(lambda: [(p, a) for p in pids for a in listeners(p)], 10.0, "the emulator's listener")
        assert ("127.0.0.1", port) in [a for _p, a in found]
        assert all(is_loopback(addr) for _p, (addr, _port) in found), found
        env = environ(emu.pid)
        assert env is not None and {k: env.get(k) for k in ANALYTICS_OFF} == ANALYTICS_OFF
        assert "FORCE_RERUN_ANALYTICS" not in env
        for ip in _non_loopback_addresses():                    # nobody answers on the other addresses
            with pytest.raises(OSError):
                socket.create_connection((ip, port), timeout=2.0).close()
    finally:
        emu.stop()
        shutil.rmtree(d, ignore_errors=True)


def _non_loopback_addresses() -> list[str]:
    found = set()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))                         # no packet is sent: picks the outgoing address
            found.add(s.getsockname()[0])
        except OSError:
            pass
    return sorted(a for a in found if not a.startswith("127."))


# ---------------------------------------------------------------- (a), (c): everything `rig run` starts
def test_rig_run_starts_nothing_that_listens_beyond_loopback_or_sends_analytics(tmp_path):
    """``rig run`` over the wire with live traces: the controller and all its descendants, sampled while it runs."""
    home = tmp_path / "home"
    home.mkdir()
    out = tmp_path / "smoke.mcap"
    env = _clean_env(HOME=str(home), XDG_CONFIG_HOME=str(home / ".config"),
                     XDG_DATA_HOME=str(home / ".local" / "share"), XDG_CACHE_HOME=str(home / ".cache"))
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "run", str(SMOKE), "--stand", "emulated",
                             "--out", str(out), "--live"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen: dict[int, dict] = {}
    try:
        end = time.monotonic() + 300.0
        while proc.poll() is None and time.monotonic() < end:
            for pid in [proc.pid] + descendants(proc.pid):
                info = seen.setdefault(pid, {"listen": set(), "env": None, "cmd": ""})
                info["listen"] |= set(listeners(pid))
                if info["env"] is None:
                    info["env"] = environ(pid)
                    info["cmd"] = cmdline(pid)
            time.sleep(0.1)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    # 0, or 1 when a loaded host made a step or a limit fail: either way the run went through and
    # everything it starts was seen (2 = bad input and 3 = no communication would be failures here)
    assert proc.returncode in (0, 1), stdout[-2000:] + stderr[-3000:]
    children = {pid: info for pid, info in seen.items() if pid != proc.pid and info["env"] is not None}
    emulators = [p for p, i in children.items() if " emulate " in i["cmd"]]
    spawned = [p for p, i in children.items() if "spawn_main" in i["cmd"]]        # the logger
    assert emulators, {p: i["cmd"] for p, i in children.items()}
    assert len(spawned) >= 1, {p: i["cmd"] for p, i in children.items()}
    sockets = {p: sorted(i["listen"]) for p, i in seen.items() if i["listen"]}
    assert any(seen[p]["listen"] for p in emulators), sockets          # the emulator's Modbus server was seen
    assert all(is_loopback(addr) for s in sockets.values() for addr, _port in s), sockets
    for pid, info in children.items():
        got = {k: info["env"].get(k) for k in ANALYTICS_OFF}
        assert got == ANALYTICS_OFF, (info["cmd"], got)
    assert out.with_suffix(".rrd").exists()                           # the logger did use rerun
    assert not (home / ".config" / "rerun" / "analytics.json").exists()


# ---------------------------------------------------------------- (a), (c): the Dask LocalCluster of the sweep
def probe_cell(row, col, *, main_pid):
    """Runs in a Dask worker: the listeners of the worker, its parent (the nanny's process) and of the
    process that runs the scheduler; the worker's environment."""
    me, parent = os.getpid(), os.getppid()
    return {"listen": {"worker": listeners(me), "parent": listeners(parent), "scheduler": listeners(main_pid)},
            "env": environ(me), "pid": me}


def test_the_sweeps_local_dask_cluster_binds_loopback_and_its_workers_run_without_analytics(no_analytics_env):
    pytest.importorskip("distributed")
    from rig.sweep_runner import LOCAL_DASK, run_grid

    if str(ROOT) not in sys.path:       # the worker imports this module by name (importlib mode)
        sys.path.insert(0, str(ROOT))
    [[res]] = run_grid(functools.partial(probe_cell, main_pid=os.getpid()), [0], [0],
                       scheduler=LOCAL_DASK, workers=1, progress=False)
    assert res["pid"] != os.getpid()                                 # it ran in a worker process
    # scheduler, dashboard and nanny live in this process (LocalCluster), the worker has its own listener
    assert len(res["listen"]["scheduler"]) >= 2 and res["listen"]["worker"], res["listen"]
    every = [a for socks in res["listen"].values() for a in socks]
    assert all(is_loopback(addr) for addr, _port in every), res["listen"]
    env = res["env"] or {}
    assert {k: env.get(k) for k in ANALYTICS_OFF} == ANALYTICS_OFF, {k: env.get(k) for k in ANALYTICS_VARS}


# ---------------------------------------------------------------- (b) Modbus writes only where the map says rw
@pytest.fixture(scope="module")
def rmap():
    return load_register_map(RMAP)


@pytest.fixture
def server(rmap):
    srv = ModbusServer(rmap, port=0)
    srv.start()
    yield srv
    srv.stop()


@pytest.fixture
def client(server):
    c = ModbusTcpClient("127.0.0.1", port=server.address[1], timeout=3.0, retries=0)
    assert c.connect()
    yield c
    c.close()


def _served(rmap, client) -> dict[str, list]:
    """Every signal's registers/bits as a client reads them (the served datastore)."""
    out = {}
    for s in rmap.signals.values():
        fn = {"coil": client.read_coils, "discrete_input": client.read_discrete_inputs,
              "holding": client.read_holding_registers, "input": client.read_input_registers}[s.table]
        rsp = fn(s.address, count=s.count, device_id=s.unit_id)
        assert not rsp.isError(), (s.name, rsp)
        out[s.name] = list(rsp.bits[:s.count] if s.is_bit else rsp.registers)
    return out


def _writable(rmap) -> dict[tuple[int, str, int], str]:
    """(unit, table, address) of every register/coil the map declares rw -> signal."""
    return {(s.unit_id, s.table, a): s.name for s in rmap.signals.values() if s.writable
            for a in range(s.address, s.end)}


def test_every_write_the_map_does_not_declare_rw_is_refused_and_changes_nothing(rmap, server, client):
    calls: list[tuple[str, float]] = []
    server.on_write(lambda name, value: calls.append((name, value)))
    # distinctive served values, so a change shows
    server.set_measurements({"em/fault_code": 7, "em/current": 12.34, "em/drive_speed": 100.0,
                             "valve/relief_setpoint_fb": 25e5, "oil/tank_temperature": to_si(40, "degC", "K"),
                             "em/winding_temperature": to_si(55, "degC", "K"), "io/estop": 0.0,
                             "io/guard_closed": 1.0, "valve/relief_active_fb": 1.0})
    server.flush()
    before = _served(rmap, client)
    seq0, stats0 = server.write_seq, server.stats()
    rw = _writable(rmap)
    refused = 0
    for unit in sorted(rmap.unit_ids()):
        for address in range(0, 16):
            if (unit, "holding", address) not in rw:           # read-only holding, input-register, unmapped
                rsp = client.write_register(address, 0x1234, device_id=unit)
                assert rsp.isError() and rsp.exception_code == 0x02, (unit, address, rsp)
                rsp = client.write_registers(address, [0x4000, 0x0000], device_id=unit)
                assert rsp.isError() and rsp.exception_code == 0x02, (unit, address, rsp)
                refused += 2
            if (unit, "coil", address) not in rw:               # undeclared coils, discrete-input addresses
                rsp = client.write_coil(address, True, device_id=unit)
                assert rsp.isError() and rsp.exception_code == 0x02, (unit, address, rsp)
                rsp = client.write_coils(address, [True], device_id=unit)
                assert rsp.isError() and rsp.exception_code == 0x02, (unit, address, rsp)
                refused += 2
    sp, en = rmap.signal("em/speed_setpoint"), rmap.signal("em/enable")
    px10 = rmap.signal("valve/px10_reverse")
    nine_k_rpm = list(struct.unpack(">HH", struct.pack(">f", 9000.0)))
    nan = list(struct.unpack(">HH", struct.pack(">f", math.nan)))
    cases = [
        # a write covering a writable value and something else is refused as a whole
        ("setpoint + the gap after it", client.write_registers(sp.address, [0x4000, 0, 0], device_id=sp.unit_id), 0x02),
        ("half the float32 setpoint", client.write_register(sp.address + 1, 0, device_id=sp.unit_id), 0x02),
        ("px10, px06 and an undeclared coil", client.write_coils(px10.address, [True, True, True],
                                                                  device_id=px10.unit_id), 0x02),
        ("an undeclared coil before px10", client.write_coils(px10.address - 1, [True, True],
                                                              device_id=px10.unit_id), 0x02),
        # values
        ("9000 rpm, beyond the range", client.write_registers(sp.address, nine_k_rpm, device_id=sp.unit_id), 0x03),
        ("NaN setpoint", client.write_registers(sp.address, nan, device_id=sp.unit_id), 0x03),
        # functions and units
        ("mask write on the setpoint (fc 22)", client.mask_write_register(address=sp.address, and_mask=0,
                                                                         or_mask=0xFFFF, device_id=sp.unit_id), 0x01),
        ("read/write registers (fc 23) writing half the setpoint",
         client.readwrite_registers(read_address=0, read_count=1, write_address=sp.address, values=[1],
                                    device_id=sp.unit_id), 0x02),
        ("read/write registers (fc 23) reading an unmapped register",
         client.readwrite_registers(read_address=2, read_count=1, write_address=sp.address,
                                    values=[0x4000, 0], device_id=sp.unit_id), 0x02),
        ("enable on an unknown unit", client.write_coil(en.address, True, device_id=42), 0x0B),
        ("enable as a broadcast (unit 0)", client.write_coil(en.address, True, device_id=0), 0x0B),
    ]
    for what, rsp, code in cases:
        assert rsp.isError() and rsp.exception_code == code, (what, rsp)
    refused += len(cases)
    # a write single coil must carry 0xFF00 or 0x0000 (pymodbus alone would take 0x1234 as ON)
    assert _raw_request(server, en.unit_id, struct.pack(">BHH", 5, en.address, 0x1234)) == \
        struct.pack(">BB", 0x85, 0x03)
    refused += 1
    # nothing changed: not the served registers, not the commands, no callback, no write sequence
    assert _served(rmap, client) == before
    assert server.write_seq == seq0 and calls == []
    assert server.get_command("em/enable") == 0.0 and server.get_command("em/speed_setpoint") == 0.0
    stats = server.stats()
    assert stats.get("writes", 0) == stats0.get("writes", 0)
    # fc 22, fc 23 refused for its read part (nothing written: not a refused write), units: not writes
    assert stats["writes_refused"] - stats0.get("writes_refused", 0) == refused - 4
    # and the declared commands are still writable
    assert not client.write_coil(en.address, True, device_id=en.unit_id).isError()
    assert not client.write_registers(sp.address, list(struct.unpack(">HH", struct.pack(">f", 1450.0))),
                                      device_id=sp.unit_id).isError()
    assert server.get_command("em/enable") == 1.0
    assert server.get_command("em/speed_setpoint") == pytest.approx(to_si(1450.0, "rpm", "rad/s"), rel=1e-6)
    assert [n for n, _v in calls] == ["em/enable", "em/speed_setpoint"]


def _raw_request(server, unit: int, pdu: bytes, tid: int = 0x4242) -> bytes:
    """Send one Modbus TCP request by hand; the PDU of the answer."""
    with socket.create_connection(server.address, timeout=3.0) as s:
        s.sendall(struct.pack(">HHHB", tid, 0, len(pdu) + 1, unit) + pdu)
        head = b""
        while len(head) < 7:
            chunk = s.recv(7 - len(head))
            assert chunk, "connection closed"
            head += chunk
        rtid, _proto, length, runit = struct.unpack(">HHHB", head)
        assert (rtid, runit) == (tid, unit)
        body = b""
        while len(body) < length - 1:
            chunk = s.recv(length - 1 - len(body))
            assert chunk, "connection closed"
            body += chunk
        return body


def test_valid_single_coil_values_on_the_wire_are_taken(rmap, server):
    en = rmap.signal("em/enable")
    assert _raw_request(server, en.unit_id, struct.pack(">BHH", 5, en.address, 0xFF00)) == \
        struct.pack(">BHH", 5, en.address, 0xFF00)
    assert server.get_command("em/enable") == 1.0
    assert _raw_request(server, en.unit_id, struct.pack(">BHH", 5, en.address, 0x0000), tid=7) == \
        struct.pack(">BHH", 5, en.address, 0x0000)
    assert server.get_command("em/enable") == 0.0


def test_the_emulators_own_modbus_server_refuses_read_only_writes(no_analytics_env):
    """The same rules on the server ``rig emulate`` runs (child process, map from config)."""
    rm = load_register_map(RMAP)
    d = tempfile.mkdtemp(prefix="rigsec", dir="/tmp")
    emu = EmulatorProcess(STAND, os.path.join(d, "can"))
    try:
        port = int(emu.wait_ready(READY_TIMEOUT_S)["modbus_port"])
        c = ModbusTcpClient("127.0.0.1", port=port, timeout=3.0, retries=0)
        assert c.connect()
        try:
            fault = rm.signal("em/fault_code")
            rsp = c.write_register(fault.address, 99, device_id=fault.unit_id)
            assert rsp.isError() and rsp.exception_code == 0x02
            estop = rm.signal("io/estop")                       # a discrete input: no write reaches it
            rsp = c.write_coil(estop.address, True, device_id=estop.unit_id)
            assert rsp.isError() and rsp.exception_code == 0x02
            rsp = c.read_holding_registers(fault.address, count=1, device_id=fault.unit_id)
            assert not rsp.isError() and rsp.registers == [0]
            rsp = c.read_discrete_inputs(estop.address, count=1, device_id=estop.unit_id)
            assert not rsp.isError() and rsp.bits[0] is False
        finally:
            c.close()
        stopped = emu.stop()
        assert stopped is not None
        mb = stopped["counters"]["modbus"]
        assert mb["writes_refused"] >= 2 and mb.get("writes", 0) == 0
        assert stopped["counters"].get("commands_modbus", 0) == 0
    finally:
        emu.stop()
        shutil.rmtree(d, ignore_errors=True)
