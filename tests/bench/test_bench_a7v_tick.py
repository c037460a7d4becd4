"""Benchmark of the A7V/ZM44 + KES stand emulator's iteration (``make bench``; not part of ``make test``).

Per 1 ms tick, the compiled iteration (one numba call: the model's tick, the
sensor faults, the overpressure / overspeed checks, the STAND frames' values,
their schedule and packing; sim_hw/a7v_tick.py) against the Python reference
it replaced (sim_hw/a7v_reference.py), measured in the same run with the same
seeds and commands: the emulator's ``_step`` (one model tick, the STAND
frames due packed and handed to a bus stand-in that keeps nothing, the
Modbus registers pushed at their poll periods to a server that is not
serving), started offline (no wire, no wall clock), healthy and with three
sensor faults on (latency, freeze, bias).  The model's tick alone
(``StandModel.advance(1)``) is timed too: what neither path can save.

Figures are printed and written to ``out/bench/a7v_tick.json``.  Timing is
reported, never asserted (this machine class stalls for up to 200 ms); the
test asserts only that the two paths end in the same state.

The loop itself is timed too: each path's ``run`` for ``LOOP_S`` of wall time
on a ``rig_unix`` channel of its own (1 kHz, no controller: no frames in, no
Modbus client), the main thread's CPU from ``getrusage(RUSAGE_THREAD)``.  The
emulator process's CPU under a real ``rig run`` (main thread and Modbus
thread) is measured by ``tests/bench/emulator_cpu.py`` (its docstring has the
command).
"""
from __future__ import annotations

import json
import os
import resource
import statistics
import time
from pathlib import Path

import numpy as np
import pytest

from drivers.can_codec import CanCodec
from drivers.modbus_map import load_register_map
from rig.simulate import load_stand
from sim_hw.a7v_reference import EmulatorReference
from sim_hw.emulator import Emulator
from sim_hw.emulator_offline import start_offline
from sim_hw.faults import FaultSwitches

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "out" / "bench"
RESULTS: dict = {}
BAR = 1e5
DRIVE = {"em/enable": 1.0, "a7v/displacement_setpoint": 1.0, "valve/relief_active": 1.0,
         "valve/relief_setpoint": 30.0 * BAR}
SENSOR_FAULTS = (("latency", "em/speed", 0.02), ("freeze", "oil/temperature", 1.0),
                 ("bias", "hst/pressure", 2.0 * BAR))
TICKS = 10000          # per timed run (10 s of stand time)
RUNS = 5               # the median of these
LOOP_S = 8.0           # wall time of each loop run [s]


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


@pytest.fixture(scope="module")
def stand():
    return (load_stand(ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"),
            CanCodec(ROOT / "config" / "can" / "a7v_zm44_kes.dbc"),
            load_register_map(ROOT / "config" / "modbus" / "a7v_zm44_kes.yaml"))


def _emulator(cls, stand, faulted):
    cfg, codec, rmap = stand
    e = cls(cfg, codec, rmap, can_channel="unused", modbus_port=0, faults=FaultSwitches(seed=1))
    start_offline(e)
    e.bus = _NullBus()
    now = 0
    for _ in range(2000):                                       # spin up; numba's cache loaded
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


@pytest.mark.parametrize("faulted", [False, True], ids=["healthy", "sensor_faults"])
def test_bench_a7v_emulator_tick_compiled_vs_reference(stand, faulted):
    (a, run_a), (b, run_b) = _emulator(Emulator, stand, faulted), _emulator(EmulatorReference, stand, faulted)
    t_a, t_b = _median_per_tick(run_a), _median_per_tick(run_b)
    assert a.model.y.tobytes() == b.model.y.tobytes() and a._row.tobytes() == b._row.tobytes()
    assert dict(a._n) == dict(b._n) and a.bus.sent == b.bus.sent
    out = np.zeros((1, a._out.shape[1]))
    model = a.model
    t_m = _median_per_tick(lambda n: [model.advance(1, out) for _ in range(n)])
    key = "emulator_" + ("sensor_faults" if faulted else "healthy")
    RESULTS[key] = {"compiled_us": t_a * 1e6, "reference_us": t_b * 1e6, "speedup": t_b / t_a,
                    "model_advance_1_us": t_m * 1e6}
    print(f"\nA7V emulator, one 1 ms iteration ({'latency, freeze, bias on' if faulted else 'healthy'}): "
          f"compiled {t_a * 1e6:.2f} us, Python reference {t_b * 1e6:.1f} us -> {t_b / t_a:.1f}x "
          f"(the model's tick alone through StandModel.advance: {t_m * 1e6:.2f} us)")


def test_bench_a7v_emulator_loop_cpu_compiled_vs_reference(stand):
    cfg, codec, rmap = stand
    cores = {}
    for cls in (Emulator, EmulatorReference):
        e = cls(cfg, codec, rmap, can_channel=f"bench_a7v_{os.getpid()}_{cls.__name__}", modbus_port=0,
                out=lambda line: None)
        e.start()
        try:
            r0, t0 = resource.getrusage(resource.RUSAGE_THREAD), time.perf_counter()
            e.run(LOOP_S)
            r1, t1 = resource.getrusage(resource.RUSAGE_THREAD), time.perf_counter()
        finally:
            counters = e.close()
        wall = t1 - t0
        cores[cls.__name__] = {"user": (r1.ru_utime - r0.ru_utime) / wall, "system": (r1.ru_stime - r0.ru_stime) / wall,
                               "iterations": counters["iterations"]}
        assert counters["iterations"] > 0.5 * LOOP_S * 1000
    RESULTS["loop_main_thread_core"] = cores
    a, b = cores["Emulator"], cores["EmulatorReference"]
    print(f"\nA7V emulator loop at 1 kHz, no controller, main thread: compiled {a['user'] + a['system']:.3f} core "
          f"(user {a['user']:.3f}, system {a['system']:.3f}), Python reference {b['user'] + b['system']:.3f} core "
          f"(user {b['user']:.3f}, system {b['system']:.3f})")


@pytest.fixture(scope="module", autouse=True)
def _write_results():
    yield
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "a7v_tick.json").write_text(json.dumps(RESULTS, indent=1))
