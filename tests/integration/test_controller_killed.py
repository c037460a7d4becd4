"""The controller killed (``kill -9``) in the middle of a real-time run (issue 5).

``rig run config/cyclograms/stand_regimes_ab.yaml`` runs on the emulator (its
child process) with the logger process writing the MCAP file; a few seconds
into regime A the test sends SIGKILL to the controller's PID only, or to the
logger's and then the controller's.  Then:

* the orphaned emulator sees the heartbeat stop and goes to SafeStop by itself
  (STAND_Status ``stand/state`` 3 with the heartbeat-lost flag on CAN,
  ``em/enable`` 0 on Modbus) within its stated time -- the DBC's heartbeat
  timeout (50 ms) plus one STAND_Status period (100 ms) until a frame says so
  -- and then, its parent gone, exits by itself (code 0) after
  ``ORPHAN_LINGER_S`` in the safe state;
* ``rig review LOG --json`` reads the log: ``completed`` false (no
  ``run_end``), ``truncated`` only when the logger was killed too, and the
  last logged row is at most 0.25 s of run time before the kill.

The test watches the run from outside.  It follows the growing MCAP file
(each chunk as it lands; the ``step_start`` event of regime A), joins the
run's CAN channel (the ``rig_unix`` directory, from the emulator's command
line) and reads the emulator's Modbus port (its listening socket) -- the
last two only from about a second before the kill: a Python reader on the
channel that falls behind makes every sender wait for it (up to 2 ms per
frame), and during the start-up that once made the controller's heartbeat
late enough for the stand to trip.  It makes itself a child subreaper
(``PR_SET_CHILD_SUBREAPER``) for the test, so the orphaned emulator and logger
become its children: it can wait for them and see their exit codes (and the
emulator's ``getppid()`` still changes when the controller dies).

Kill time in run time.  The run uses ``--overrun catch_up`` so its clock
keeps to the wall clock (``skip``, the default, lets run time fall behind by
the skipped ticks).  A chunk whose last row has run time ``t_end`` that is
seen in the file at wall time ``w`` gives ``run start <= w - t_end``; the
smallest of these over the run's chunks (60 or so) is the run start, late by
the shortest delay from a tick to its chunk on disk (the logger polls the
ring every 10 ms: ~1-2 ms).  The kill's run time ``kill wall time - run
start`` is early by as much, so the loss is reported short by that.

Margins (this VM stalls for up to 200 ms): the SafeStop frame may come up to
``STALL_S`` after 50 ms + 100 ms; the lost run time may exceed 0.25 s by
``STALL_S`` (a stall of the controller or the logger right at the kill
moment: rows not produced or not yet taken from the ring).  The measured
figures are printed (``pytest -s``); they are far below the limits.
"""
from __future__ import annotations

import ctypes
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import struct
import threading
import time
from pathlib import Path

import can
import numpy as np
import psutil
import pytest
import zstandard
from mcap.records import Chunk
from mcap.stream_reader import StreamReader

from drivers.can_codec import CanCodec
from drivers.modbus_map import load_register_map
from drivers.modbus_poller import ModbusPoller
from rig.log_process import CHUNK_S
from rig.mcap_log import read_log
from sim_hw.emulator import ORPHAN_LINGER_S, STATE, heartbeat_timeout_s

ROOT = Path(__file__).resolve().parents[2]
CYC = ROOT / "config" / "cyclograms" / "stand_regimes_ab.yaml"
DBC = ROOT / "config" / "can" / "a7v_zm44_kes.dbc"
RMAP = ROOT / "config" / "modbus" / "a7v_zm44_kes.yaml"
START_TIMEOUT_S = 240.0     # imports, numba cache loads (or a first compile), the EM spin-up (~3.4 s run time)
IN_REGIME_A_S = 2.5         # kill this long after regime A started (its min_duration is 5 s)
JOIN_BEFORE_S = 1.0         # join CAN and Modbus this long before the kill
STATUS_PERIOD_S = 0.1       # STAND_Status cycle (DBC)
STALL_S = 0.2               # the longest host stall seen on this machine class (FIELD_NOTES)
MAX_LOST_S = 0.25           # the requirement: the log is readable up to <= 0.25 s before the kill
RUN_ATTEMPTS = 3            # a run the host starves until it trips before the kill is started again
PR_SET_CHILD_SUBREAPER = 36


def _env(state_dir: Path | None = None) -> dict[str, str]:
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1", PYTHONUNBUFFERED="1")
    env.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".numba_cache"))
    env.pop("RIG_EMULATE_PARENT_PID", None)
    if state_dir is not None:           # safe-stop latches (rig/safe_stop.py): a tripped attempt must not
        env["RIG_STATE_DIR"] = str(state_dir)   # latch the stand for the next one
    return env


class TrippedBeforeKill(Exception):
    """The run ended on its own before the kill: a safety trip (on this busy 2-core host: a heartbeat
    late enough for the stand's watchdog, or measurements stale at the first tick)."""


def wait_for(cond, timeout: float, what: str, poll: float = 0.01, alive: subprocess.Popen | None = None,
             output=None):
    """Wait until ``cond()`` is truthy; fail naming ``what`` (or if ``alive`` exited meanwhile)."""
    end = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        if alive is not None and alive.poll() is not None:
            text = output() if output else ""
            if alive.returncode == 1 and "safety trip" in text:
                raise TrippedBeforeKill(text)
            pytest.fail(f"the controller exited ({alive.returncode}) while waiting for {what}\n"
                        f"{output() if output else ''}")
        if time.monotonic() > end:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(poll)


def _children(pid: int) -> dict[int, str]:
    """Child PIDs of ``pid`` with their command lines (from /proc)."""
    out = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            if ppid == pid:
                with open(f"/proc/{d}/cmdline", "rb") as fh:
                    out[int(d)] = fh.read().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, ValueError, IndexError):
            continue
    return out


def _has_open(pid: int, path: Path) -> bool:
    try:
        fds = os.listdir(f"/proc/{pid}/fd")
    except OSError:
        return False
    for fd in fds:
        try:
            if os.readlink(f"/proc/{pid}/fd/{fd}") == str(path):
                return True
        except OSError:
            pass
    return False


REAPED: set[int] = set()


def _reap(pid: int, timeout: float) -> tuple[int | None, float]:
    """Wait for our (adopted) child ``pid``: ``(wait status, time.time() when seen)``, status None on timeout."""
    end = time.monotonic() + timeout
    while True:
        got, status = os.waitpid(pid, os.WNOHANG)     # ChildProcessError: not adopted by us
        if got == pid:
            REAPED.add(pid)
            return status, time.time()
        if time.monotonic() > end:
            return None, time.time()
        time.sleep(0.01)


class LogWatch:
    """Follows the growing MCAP file: the run start (see the module docstring) and regime A's start."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.run_start = math.inf          # time.time() of run time 0 (an upper bound, see above)
        self.t_end = -math.inf             # newest row on disk [s of run time]
        self.t_regime_a: float | None = None
        self.chunks = 0
        self._pos = 0
        self._buf = b""
        self._magic = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                size = os.stat(self.path).st_size
            except FileNotFoundError:
                size = 0
            if size > self._pos:
                seen = time.time()
                with open(self.path, "rb") as fh:
                    fh.seek(self._pos)
                    self._buf += fh.read(size - self._pos)
                self._pos = size
                self._parse(seen)
            time.sleep(0.002)

    def _parse(self, seen: float) -> None:
        buf, i = self._buf, 0
        if not self._magic:                                 # the file starts with the 8-byte magic
            if len(buf) < 8:
                return
            self._magic, i = True, 8
        while len(buf) - i >= 9:
            op, n = buf[i], int.from_bytes(buf[i + 1:i + 9], "little")
            if len(buf) - i - 9 < n:
                break                                       # the rest of the record is not on disk yet
            if op == 0x06:                                  # Chunk
                body = buf[i + 9:i + 9 + n]
                _start, end, usize = struct.unpack_from("<QQQ", body, 0)
                clen = int.from_bytes(body[28:32], "little")
                comp = body[32:32 + clen]
                rlen = int.from_bytes(body[32 + clen:40 + clen], "little")
                data = body[40 + clen:40 + clen + rlen]
                self.chunks += 1
                self.t_end = max(self.t_end, end / 1e9)
                self.run_start = min(self.run_start, seen - end / 1e9)
                if self.t_regime_a is None:
                    raw = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize) \
                        if comp == b"zstd" else data
                    m = re.search(rb'\{"t": ([-+.e0-9]+), "kind": "step_start", "message": "regime_a"', raw)
                    if m:
                        self.t_regime_a = float(m.group(1))
            i += 9 + n
        self._buf = buf[i:]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)


class BusWatch:
    """Joins the run's CAN channel and keeps the STAND_Status frames (sender's time.time(), values)."""

    def __init__(self, channel: str, codec: CanCodec) -> None:
        self.codec = codec
        self.bus = can.Bus(interface="rig_unix", channel=channel)
        self.status_id = codec.db.get_message_by_name("STAND_Status").frame_id
        self.lock = threading.Lock()
        self.status: list[tuple[float, dict[str, float]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._rx, daemon=True)
        self._thread.start()

    def _rx(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.05)
            except can.CanError:
                return
            if msg is None or msg.arbitration_id != self.status_id:
                continue
            try:
                _name, values, _ctr = self.codec.decode(msg)
            except Exception:  # noqa: BLE001
                continue
            with self.lock:
                self.status.append((msg.timestamp, values))

    def first_status(self, after: float, state: int) -> tuple[float, dict[str, float]] | None:
        with self.lock:
            return next(((ts, v) for ts, v in self.status if ts >= after and v["stand/state"] == state), None)

    def state(self) -> float | None:
        with self.lock:
            return self.status[-1][1]["stand/state"] if self.status else None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.bus.shutdown()


@pytest.fixture
def subreaper():
    """Make this process adopt orphaned descendants for the test (then undo it)."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0) != 0:
        pytest.skip(f"prctl(PR_SET_CHILD_SUBREAPER) failed: errno {ctypes.get_errno()}")
    yield
    libc.prctl(PR_SET_CHILD_SUBREAPER, 0, 0, 0, 0)


def _chunk_spans(path: Path) -> list[float]:
    spans = []
    with open(path, "rb") as fh:
        try:
            for rec in StreamReader(fh, emit_chunks=True).records:
                if isinstance(rec, Chunk):
                    spans.append((rec.message_end_time - rec.message_start_time) / 1e9)
        except Exception:  # noqa: BLE001 - a truncated file ends mid-record
            pass
    return spans


@pytest.mark.parametrize("kill_logger", [False, True], ids=["controller", "controller+logger"])
def test_controller_killed_mid_run(tmp_path, subreaper, kill_logger, host_stall_retry):
    for attempt in range(1, RUN_ATTEMPTS + 1):
        try:
            _run_and_kill(tmp_path / f"attempt{attempt}", kill_logger)
            return
        except TrippedBeforeKill as exc:
            print(f"\nattempt {attempt}: the run tripped before the kill (host overloaded?):\n{exc}")
            host_stall_retry(f"attempt {attempt}: the run tripped before the kill")
    pytest.fail(f"{RUN_ATTEMPTS} runs tripped before the kill: the host is too busy")


def _run_and_kill(tmp_path: Path, kill_logger: bool) -> None:
    tmp_path.mkdir()
    codec = CanCodec(DBC)
    log_path = tmp_path / "killed.mcap"
    out, err = tmp_path / "stdout.txt", tmp_path / "stderr.txt"
    with open(out, "w") as fo, open(err, "w") as fe:
        ctrl = subprocess.Popen([sys.executable, "-m", "rig.cli", "run", str(CYC), "--out", str(log_path),
                                 "--overrun", "catch_up", "--safe-wait", "5"], cwd=ROOT, env=_env(tmp_path / "rig-state"), stdout=fo,
                                stderr=fe)
    output = lambda: out.read_text() + err.read_text()          # noqa: E731
    watch: BusWatch | None = None
    poller: ModbusPoller | None = None
    follow = LogWatch(log_path)
    adopted: dict[int, str] = {}
    channel: str | None = None
    try:
        def emulator():
            return next(((p, c) for p, c in _children(ctrl.pid).items() if "rig.cli emulate" in c), None)

        emu_pid, cmd = wait_for(emulator, START_TIMEOUT_S, "the emulator child", 0.05, ctrl, output)
        args = cmd.split()
        channel = args[args.index("--can-channel") + 1]
        t_a = wait_for(lambda: follow.t_regime_a, START_TIMEOUT_S, "regime A's step_start in the log", 0.05,
                       ctrl, output)
        kill_at = t_a + IN_REGIME_A_S
        wait_for(lambda: follow.t_end >= kill_at - JOIN_BEFORE_S, 30.0, "the log a second before the kill",
                 0.01, ctrl, output)
        watch = BusWatch(channel, codec)

        def modbus_port():
            try:
                conns = psutil.Process(emu_pid).net_connections(kind="tcp")
            except psutil.Error:
                return None
            return next((c.laddr.port for c in conns if c.status == psutil.CONN_LISTEN), None)

        port = wait_for(modbus_port, 5.0, "the emulator's Modbus port", 0.05, ctrl, output)
        poller = ModbusPoller(load_register_map(RMAP).with_transport(port=port))
        poller.start()
        state = wait_for(lambda: watch.state() if watch.state() in (STATE["Active"], STATE["SafeStop"]) else None,
                         30.0, "STAND_Status Active", alive=ctrl, output=output)
        if state == STATE["SafeStop"]:                # the stand went safe on its own before the kill
            raise TrippedBeforeKill("the stand reported SafeStop before the kill")
        wait_for(lambda: poller.latest("em/enable")[0] == 1.0, 5.0, "em/enable 1 on Modbus", alive=ctrl,
                 output=output)
        time.sleep(max(0.0, follow.run_start + kill_at - time.time()))
        adopted = _children(ctrl.pid)
        logger = [p for p in adopted if _has_open(p, log_path)]
        assert len(logger) == 1, adopted
        assert ctrl.poll() is None, output()

        # ---- the kill
        t_kill = time.time()
        if kill_logger:
            os.kill(logger[0], signal.SIGKILL)
        os.kill(ctrl.pid, signal.SIGKILL)
        assert ctrl.wait(10) == -signal.SIGKILL

        # ---- the emulator goes safe on its own, within its stated time
        hb_timeout = heartbeat_timeout_s(codec)
        budget = hb_timeout + STATUS_PERIOD_S + STALL_S
        ts_safe, status = wait_for(lambda: watch.first_status(t_kill, STATE["SafeStop"]), 10.0,
                                   "STAND_Status SafeStop after the kill")
        assert status["stand/fault_heartbeat_lost"] == 1.0 and status["stand/fault_estop"] == 0.0
        kill_to_safe = ts_safe - t_kill
        assert 0.0 < kill_to_safe <= budget, f"kill -> SafeStop frame {kill_to_safe:.3f} s (budget {budget:.3f} s)"
        t_mb = time.time()
        wait_for(lambda: poller.latest("em/enable")[0] == 0.0 and time.time() - poller.latest("em/enable")[1] > t_mb,
                 5.0, "em/enable read back as 0 (a poll after the kill)")
        poller.stop()
        poller = None

        # ---- ... and then exits by itself (code 0), having been safe first
        status_emu, t_exit = _reap(emu_pid, ORPHAN_LINGER_S + 15.0)
        assert status_emu is not None, "the orphaned emulator did not exit by itself"
        assert os.waitstatus_to_exitcode(status_emu) == 0
        assert t_exit - t_kill >= ORPHAN_LINGER_S and ts_safe < t_exit
        with watch.lock:
            after = [v["stand/state"] for ts, v in watch.status if ts > ts_safe]
        assert after and set(after) == {STATE["SafeStop"]}        # latched until it went away

        # ---- the logger: closed the file itself (controller killed) or was killed with it
        status_log, _ = _reap(logger[0], 30.0)
        assert status_log is not None, "the logger did not finish"
        assert os.waitstatus_to_exitcode(status_log) == (-signal.SIGKILL if kill_logger else 0)
        for pid in adopted:                  # the wire I/O helper and the resource tracker end too
            if pid not in (emu_pid, logger[0]):
                assert _reap(pid, 20.0)[0] is not None, f"child {pid} ({adopted[pid]}) still running"
    finally:
        follow.close()
        if poller is not None:
            poller.stop()
        if watch is not None:
            watch.close()
        if ctrl.poll() is None:
            os.kill(ctrl.pid, signal.SIGKILL)
            ctrl.wait(10)
        for pid in set(adopted) - REAPED:    # only what this test started, by PID
            try:
                if _reap(pid, 0.0)[0] is None:
                    os.kill(pid, signal.SIGKILL)
                    _reap(pid, 10.0)
            except ChildProcessError:
                pass
        if channel:
            shutil.rmtree(channel, ignore_errors=True)

    # ---- the log: readable, not completed, truncated only if the logger died too
    res = subprocess.run([sys.executable, "-m", "rig.cli", "review", str(log_path), "--json"], cwd=ROOT,
                         env=_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    s = json.loads(res.stdout)
    assert s["completed"] is False
    assert s["truncated"] is kill_logger
    kinds = [e["kind"] for e in s["events"]]
    assert "run_end" not in kinds and ("controller_lost" in kinds) is not kill_logger
    assert [p["name"] for p in s["phases"]][-1] == "regime_a"

    log = read_log(log_path)
    t_kill_run = t_kill - follow.run_start
    assert t_a < t_kill_run < t_a + 5.0, "not killed in regime A"
    t_last = max(float(ch.t[-1]) for ch in log.channels.values() if len(ch))
    lost = t_kill_run - t_last
    spans = _chunk_spans(log_path)
    print(f"\n[{'controller+logger' if kill_logger else 'controller'} killed] kill at run time {t_kill_run:.3f} s "
          f"(run start from {follow.chunks} chunks), "
          f"last row {t_last:.3f} s: lost {lost * 1e3:.1f} ms ({round(lost * 1e3)} rows); kill -> SafeStop "
          f"frame {kill_to_safe * 1e3:.0f} ms; emulator exit after {t_exit - t_kill:.2f} s; chunks: {len(spans)}, "
          f"span median {np.median(spans) * 1e3:.0f} ms, max {max(spans) * 1e3:.0f} ms")
    assert lost >= -0.005, "rows after the kill: the run-time conversion is off"
    assert lost <= MAX_LOST_S + STALL_S, f"lost {lost:.3f} s of run time before the kill"
    # the mechanism, independent of timing: every chunk closes within ~CHUNK_S of run time
    assert spans and np.median(spans) <= CHUNK_S + 0.02
    if not kill_logger:                      # the logger took every row the controller pushed
        assert s["events"][-1]["kind"] == "controller_lost"
        assert log.metadata["log_stats"]["orphaned"] == "True"
