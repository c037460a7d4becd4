"""Benchmarks of the city bus driveline (``make bench``; not part of ``make test``).

* one bus tick (``models/bus_driveline.bus_tick``, RK2, two control-law
  evaluations) compiled by numba, called from Python, against the very same
  kernel run as plain Python in the same process (every ``@njit`` function it
  calls swapped for its ``py_func``);
* the bus-in-the-loop coupling tick (rig/bus_hil.py) against one bare bus tick;
* the offline speed of the UDDS cycle (``config/drive_cycles/udds.csv`` if
  present, else a synthetic 1369 s trace) at dt = 10 ms in the compiled loop
  ``run_cycle_kernel``, as simulated seconds per wall second.

Figures are printed; timing is reported, never asserted (this machine class
stalls for up to 200 ms).  The tests assert only that compiled and plain
Python agree and that the cycle's energy account closes.
"""
from __future__ import annotations

import contextlib
import math
import statistics
import time
from pathlib import Path

import numpy as np

import models.bus_control_law as cl
import models.bus_driveline as d
import models.hydraulic_losses as hl
import models.kes_efficiency as ke
from models.bus_model import BusModel

ROOT = Path(__file__).resolve().parents[2]
BUS = ROOT / "config" / "vehicles" / "city_bus.yaml"
UDDS = ROOT / "config" / "drive_cycles" / "udds.csv"


@contextlib.contextmanager
def plain_python_kernel():
    """Swap every compiled function bus_tick calls for its Python original."""
    saved = []
    tick_py = d.bus_tick.py_func
    for mod in (d, cl, hl, ke):
        for n in dir(mod):
            f = getattr(mod, n)
            if hasattr(f, "py_func"):
                saved.append((mod, n, f))
    try:
        for mod, n, f in saved:
            setattr(mod, n, f.py_func)
        yield tick_py
    finally:
        for mod, n, f in saved:
            setattr(mod, n, f)


def _time_per_call(fn, n, repeat=5):
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _i in range(n):
            fn()
        runs.append((time.perf_counter() - t0) / n)
    return statistics.median(runs)


def _launch_state():
    bus = BusModel.from_config(BUS, dt=0.01)
    bus.reset(v_kmh=20.0, n_kes_rpm=6000, ice_on=True)
    u = np.array([float(d.MODE_V), 1.0, 1.0])
    return bus, u


def test_bench_one_bus_tick_numba_vs_plain_python():
    bus, u = _launch_state()
    p, out = bus.params, np.zeros(d.N_OUT)
    s_nb = bus.state.copy()
    d.bus_tick(s_nb, u, p, 0.01, out)                       # compile / load from cache
    s_nb = bus.state.copy()
    t_nb = _time_per_call(lambda: d.bus_tick(s_nb.copy(), u, p, 0.01, out), 50000)
    with plain_python_kernel() as tick_py:
        t_py = _time_per_call(lambda: tick_py(bus.state.copy(), u, p, 0.01, out), 500, repeat=3)
        sa = bus.state.copy()
        for _ in range(50):
            tick_py(sa, u, p, 0.01, out)
    sb = bus.state.copy()
    for _ in range(50):
        d.bus_tick(sb, u, p, 0.01, out)
    np.testing.assert_allclose(sa, sb, rtol=1e-9, atol=1e-9)
    print(f"\none bus tick (mode V, RK2): numba {t_nb * 1e6:.2f} us per call from Python; "
          f"plain Python {t_py * 1e6:.0f} us -> {t_py / t_nb:.0f}x  (goal <= 5 us)")


def _trace():
    if UDDS.exists():
        lines = [ln for ln in UDDS.read_text().splitlines() if ln and not ln.startswith("#")]
        rows = np.array([ln.split(",") for ln in lines[1:]], dtype=float)
        return rows[:, 0], rows[:, 1], "UDDS (config/drive_cycles/udds.csv)"
    t = np.arange(0.0, 1370.0)
    v = np.clip(45 * np.sin(2 * np.pi * t / 137.0), 0, None)
    return t, v, "synthetic 1369 s trace"


def test_bench_udds_cycle_offline_speed():
    t, v, name = _trace()
    bus = BusModel.from_config(BUS, dt=0.01)
    bus.reset(n_kes_rpm=6000, ice_on=True)
    bus.run(t[:20], v[:20], mode="auto", every=100)          # compile / load from cache
    bus.reset(n_kes_rpm=6000, ice_on=True)
    s0 = bus.state.copy()
    t0 = time.perf_counter()
    res = bus.run(t, v, mode="auto", every=10)
    wall = time.perf_counter() - t0
    sim = t[-1] - t[0]
    _res, frac = bus.energy_residual(s0)
    err = np.abs(res.column("v") * 3.6 - np.interp(res.t, t, v))
    st = bus.state_dict()
    modes = np.bincount(res.column("mode").astype(int), minlength=8) / len(res.t)
    print(f"\n{name}: {sim:.0f} s at dt = 10 ms ({int(sim / 0.01)} ticks) in {wall * 1e3:.0f} ms "
          f"-> {sim / wall:.0f}x real time ({wall / (sim / 0.01) * 1e6:.2f} us/tick in the compiled loop)")
    print(f"  speed error max {err.max():.2f} km/h, energy residual fraction {frac:.2e}, "
          f"distance {st['x'] / 1e3:.3f} km")
    print("  E [MJ]: " + ", ".join(f"{k[2:]} {st[k] / 1e6:.2f}" for k in st if k.startswith("E_")))
    print("  mode share: " + ", ".join(f"{cl.MODE_NAMES[i]} {modes[i]:.2f}" for i in range(8)))
    assert frac < 1e-3


def test_bench_bus_in_the_loop_coupling_tick():
    """The per-tick cost of the bus in the loop (rig/bus_hil.BusCoupling.tick: scaling, two bus ticks,
    the EM command) against one bare compiled bus tick in the same process and the 1 ms tick."""
    from drivers.signals import A7V_ZM44_KES_SIGNALS
    from rig.bus_hil import BusCoupling, load_bus_hil
    from rig.cyclogram import load_cyclogram
    from rig.simulate import load_stand

    cyc = load_cyclogram(ROOT / "config" / "cyclograms" / "bus_hil_charge_and_brake.yaml", A7V_ZM44_KES_SIGNALS)
    coupling = BusCoupling(load_bus_hil(cyc, load_stand(ROOT / "config" / "stands" / "a7v_zm44_kes.yaml")), 1e-3)
    step = next(s for s in cyc.steps if s.name == "regime_a")
    m = {"kes1/speed": 80.0, "em/speed": 163.0, "hst/pressure": 25e5, "a7v/displacement": 0.4}
    commands = {"em/enable": 1.0, "em/speed_setpoint": 0.0}
    coupling.step_start(step, 0.0, commands)
    out = np.zeros(sum(len(s) for _t, s in coupling.channels))
    coupling.tick(0.0, m, commands, out)
    t_c = _time_per_call(lambda: coupling.tick(0.0, m, commands, out), 20000)
    bus, u = _launch_state()
    p, o = bus.params, np.zeros(d.N_OUT)
    s = bus.state.copy()
    t_k = _time_per_call(lambda: d.bus_tick(s, u, p, 1e-3, o), 20000)
    print(f"\nbus in the loop, one coupling tick: {t_c * 1e6:.1f} us ({t_c / t_k:.1f}x one bare bus tick of "
          f"{t_k * 1e6:.2f} us; {t_c / 1e-3:.1%} of the 1 ms tick)")
    assert np.isfinite(out).all()
