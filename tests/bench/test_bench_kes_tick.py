"""Benchmark of the KES stand's tick (``make bench``; not part of ``make test``).

Per 1 ms tick, the compiled path (one numba call: model, sensor noise and
quantisation, fault switches, the frames' values; stands/kes/tick.py)
against the Python reference it replaced (stands/kes/reference.py),
measured in the same run, the same seeds and commands:

* the KES emulator's iteration (``_step``: one model tick, the measurement,
  the STAND frames due packed and handed to a bus stand-in that keeps
  nothing, the Modbus registers pushed at their poll periods to a server
  that is not serving), started offline (no wire, no wall clock);
* the stepped KES stand's ``read`` of one 1 ms period (``rig run --fast``);

each healthy and with three sensor faults on (latency, freeze, bias).
Figures are printed and written to ``out/bench/kes_tick.json``.  Timing is
reported, never asserted (this machine class stalls for up to 200 ms); the
tests assert only that the two paths end in the same state.
"""
from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

import numpy as np
import pytest

from stands.kes.profile import kes_codec, load_kes_register_map
from stands.kes.params import load_kes_stand_config
from stands.kes.emulator import KesEmulator
from stands.kes.faults import KesFaultSwitches
from stands.kes.reference import KesEmulatorReference, KesSteppedStandReference, start_offline
from stands.kes.stepped_stand import KesSteppedStand

ROOT = Path(__file__).resolve().parents[2]
STAND = ROOT / "config" / "stands" / "kes.yaml"
OUT = ROOT / "out" / "bench"
RESULTS: dict = {}
DRIVE = {"drive/enable": 1.0, "drive/torque_setpoint": 80.0}
SENSOR_FAULTS = (("latency", "kes/speed", 0.02), ("freeze", "kes/bearing_temp_de", 1.0),
                 ("bias", "kes/housing_pressure", 50.0))
TICKS = 20000          # per timed run (20 s of stand time)
RUNS = 5               # the median of these


class _NullBus:
    """A bus stand-in that only counts the datagrams."""

    def __init__(self) -> None:
        self.sent = 0

    def send_records(self, records) -> None:
        self.sent += 1


def _median_per_tick(run) -> float:
    times = []
    for _ in range(RUNS):
        t0 = time.perf_counter()
        run(TICKS)
        times.append((time.perf_counter() - t0) / TICKS)
    return statistics.median(times)


def _emulator(cls, cfg, faulted):
    e = cls(cfg, kes_codec(), load_kes_register_map(), can_channel="unused", modbus_port=0,
            faults=KesFaultSwitches(seed=1), seed=1)
    start_offline(e)
    e.bus = _NullBus()
    now = 0
    for i in range(2000):                                       # spin up; numba's cache loaded
        now += 1_000_000
        e._queue(dict(DRIVE), "can")
        e._apply_commands()
        e._step(1, now)
    if faulted:
        for kind, target, value in SENSOR_FAULTS:
            e.faults.set(kind, True, target, value)
    clock = [now]

    def run(n):
        t = clock[0]
        for _ in range(n):
            t += 1_000_000
            e._step(1, t)
        clock[0] = t
    return e, run


def _stepped(cls, cfg, faulted):
    s = cls(cfg, seed=1)
    s.configure()
    s.activate()
    for kind, target, value in SENSOR_FAULTS if faulted else ():
        s.inject(2.0, kind, target, value)
    clock = [0.0]
    for _ in range(2000):
        clock[0] += 1e-3
        s.read(clock[0], 1e-3)
        s.write(clock[0], 1e-3, DRIVE)

    def run(n):
        t = clock[0]
        for _ in range(n):
            t += 1e-3
            s.read(t, 1e-3)
        clock[0] = t
    return s, run


@pytest.fixture(scope="module")
def cfg():
    return load_kes_stand_config(STAND)


@pytest.mark.parametrize("faulted", [False, True], ids=["healthy", "sensor_faults"])
def test_bench_emulator_tick_compiled_vs_reference(cfg, faulted):
    (a, run_a), (b, run_b) = _emulator(KesEmulator, cfg, faulted), _emulator(KesEmulatorReference, cfg, faulted)
    t_a, t_b = _median_per_tick(run_a), _median_per_tick(run_b)
    assert a.model.y.tobytes() == b.model.y.tobytes() and a._row.tobytes() == b._row.tobytes()
    assert dict(a._n) == dict(b._n) and a.bus.sent == b.bus.sent
    key = "emulator_" + ("sensor_faults" if faulted else "healthy")
    RESULTS[key] = {"compiled_us": t_a * 1e6, "reference_us": t_b * 1e6, "speedup": t_b / t_a,
                    "goal": "<= 10 us per 1 ms tick"}
    print(f"\nKES emulator, one 1 ms iteration ({'latency, freeze, bias on' if faulted else 'healthy'}): "
          f"compiled {t_a * 1e6:.2f} us, Python reference {t_b * 1e6:.1f} us -> {t_b / t_a:.1f}x")


@pytest.mark.parametrize("faulted", [False, True], ids=["healthy", "sensor_faults"])
def test_bench_stepped_tick_compiled_vs_reference(cfg, faulted):
    (a, run_a), (b, run_b) = _stepped(KesSteppedStand, cfg, faulted), _stepped(KesSteppedStandReference, cfg, faulted)
    t_a, t_b = _median_per_tick(run_a), _median_per_tick(run_b)
    assert np.array_equal(a._table.values, b._table.values, equal_nan=True)
    assert a.model.y.tobytes() == b.model.y.tobytes() and a._bits == b._bits
    key = "stepped_" + ("sensor_faults" if faulted else "healthy")
    RESULTS[key] = {"compiled_us": t_a * 1e6, "reference_us": t_b * 1e6, "speedup": t_b / t_a,
                    "goal": "<= 10 us per 1 ms read"}
    print(f"\nstepped KES stand, one 1 ms read ({'latency, freeze, bias on' if faulted else 'healthy'}): "
          f"compiled {t_a * 1e6:.2f} us, Python reference {t_b * 1e6:.1f} us -> {t_b / t_a:.1f}x")


@pytest.fixture(scope="module", autouse=True)
def _write_results():
    yield
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "kes_tick.json").write_text(json.dumps(RESULTS, indent=1))
