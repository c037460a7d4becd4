"""``rig scale``: the bus ↔ stand dynamic equivalence, and stand cyclograms generated from bus scenarios.

::

    rig scale                                   # the table (config/vehicles/city_bus.yaml, the A7V stand)
    rig scale --json                            # one JSON object
    rig scale --bus-scenario config/cyclograms/bus_fig4_single_cycle.yaml \\
              --out out/stand_from_bus.yaml     # a stand cyclogram for that scenario

The relations are in :mod:`models.dynamic_equivalence`.  The generated
cyclogram follows Section 5.1: the stand has two regimes, A (≈ mode I) and
B (≈ mode III).  The bus scenario is run on the model first (stepped, a
temporary log) to learn how long each mode lasted; each run of mode I
becomes a regime A hold of ``lambda_A ×`` its duration, each run of mode III
becomes the spin-down of KES2 with the EM off, PX10/PX06 reversed and a
regime B hold of ``lambda_B ×`` its duration (or until p_A has fallen to
zero, whichever is first).  Modes the stand has no regime for (II, IV, V,
conventional, ICE start) are listed in the file's header as skipped.  The
file is checked with the stand's cyclogram loader before it is written.
"""
from __future__ import annotations

import argparse
import copy
import json
import tempfile
from pathlib import Path

import yaml

from models.dynamic_equivalence import BAR, Equivalence, equivalence, report
from foundation.errors import ConfigError

__all__ = ["add_scale_parser", "run_scale_command", "stand_cyclogram_from_bus"]

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_VEHICLE = ROOT / "config" / "vehicles" / "city_bus.yaml"
DEFAULT_STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"

_INITIAL = {"em/enable": 0, "valve/relief_active": 0, "valve/relief_setpoint": "50 bar",
            "valve/px10_reverse": 0, "valve/px06": 0, "a7v/displacement_setpoint": 1.0}
_SPIN_UP = {"name": "spin_up_kes2", "action": "set", "targets": {"em/enable": 1},
            "until": "em/speed > 150 rad/s and abs(rate(em/speed)) < 0.05 rad/s^2 for 2 s", "timeout": "30 s",
            "description": "EM accelerates KES2 with relief valve 13 fully open"}


def _regime_a(i: int, seconds: float, bus_s: float, lam: float) -> list[dict]:
    return [{"name": f"regime_a_{i}", "action": "set", "targets": {"em/enable": 1, "valve/relief_active": 1},
             "duration": f"{seconds:.3f} s",
             "description": f"bus mode I for {bus_s:.2f} s x lambda_A {lam:.3f}: A7V -> ZM44 charges KES1"}]


def _regime_b(i: int, seconds: float, bus_s: float, lam: float) -> list[dict]:
    return [
        {"name": f"kes2_spin_down_{i}", "action": "set", "targets": {"em/enable": 0, "valve/relief_active": 0},
         "until": "em/speed < 0.5 rad/s", "timeout": "120 s",
         "description": "EM off, relief valve fully open: KES2 and the EM shaft coast to rest"},
        {"name": f"reverse_px10_{i}", "text": "Set valve/px10_reverse to 1, valve/px06 to 1 for 0.5 s"},
        {"name": f"regime_b_{i}", "action": "set", "targets": {"valve/relief_active": 1},
         "until": "hst/pressure < 0.3 bar for 1 s", "min_duration": f"{min(3.0, seconds / 2):.3f} s",
         "timeout": f"{seconds:.3f} s", "on_timeout": "next",
         "description": f"bus mode III for {bus_s:.2f} s x lambda_B {lam:.3f}: KES1 -> ZM44 -> A7V -> KES2"},
        {"name": f"unload_{i}", "text": "Set valve/relief_active to 0, valve/px10_reverse to 0, valve/px06 to 0 for 2 s"},
    ]


def stand_cyclogram_from_bus(bus_scenario: str | Path, eq: Equivalence) -> tuple[dict, list[str]]:
    """The stand cyclogram (as a mapping) for a bus scenario, and the header comment lines.

    Raises:
        ConfigError: A bad scenario file, or a scenario with neither mode I nor mode III.
    """
    from rig.bus_simulate import simulate_bus

    with tempfile.TemporaryDirectory(prefix="rig-scale-") as tmp:
        res = simulate_bus(bus_scenario, Path(tmp) / "bus.mcap", progress=False)
    steps: list[dict] = [copy.deepcopy(_SPIN_UP)]
    skipped: list[str] = []
    n_a = n_b = 0
    for run in res.modes:
        mode, bus_s = run["mode"], float(run["t_end"]) - float(run["t_start"])
        if bus_s <= 0:
            continue
        if mode == "I":
            n_a += 1
            if steps[-1]["name"].startswith("unload"):
                steps.append({**copy.deepcopy(_SPIN_UP), "name": f"spin_up_kes2_{n_a}"})
            steps += _regime_a(n_a, eq.lambda_A * bus_s, bus_s, eq.lambda_A)
        elif mode == "III":
            n_b += 1
            steps += _regime_b(n_b, eq.lambda_B * bus_s, bus_s, eq.lambda_B)
        else:
            skipped.append(f"{mode} ({run['t_start']:.2f}..{run['t_end']:.2f} s)")
    if not (n_a or n_b):
        raise ConfigError(str(bus_scenario), None, "steps",
                          "the scenario has neither mode I nor mode III: the stand has nothing to run",
                          "the stand runs regime A (bus mode I) and regime B (bus mode III) only")
    if not steps[-1]["name"].startswith("unload"):
        steps.append({"name": "vent", "text": "Set valve/relief_active to 0, em/enable to 0 for 1 s"})
    name = Path(bus_scenario).stem
    doc = {"cyclogram": f"stand_from_{name}", "stand": "a7v_zm44_kes",
           "description": f"generated by rig scale from {name} (lambda_A {eq.lambda_A:.3f}, "
                          f"lambda_B {eq.lambda_B:.3f}, p {eq.stand_pressure_Pa / BAR:.1f} bar)",
           "initial": copy.deepcopy(_INITIAL), "steps": steps}
    header = [f"Generated by `rig scale --bus-scenario {bus_scenario}`: do not edit, generate again.",
              f"Bus run: modes {' '.join(res.mode_sequence)} over {res.sim_time_s:.2f} s.",
              f"Time-scale factors at {eq.stand_pressure_Pa / BAR:.2f} bar: regime A (mode I) {eq.lambda_A:.4f}, "
              f"regime B (mode III) {eq.lambda_B:.4f} (models/dynamic_equivalence.py).",
              "Skipped (no stand regime): " + (", ".join(skipped) if skipped else "none") + "."]
    return doc, header


def _write_checked(doc: dict, header: list[str], out: Path) -> None:
    from drivers.signals import A7V_ZM44_KES_SIGNALS
    from rig.cyclogram import load_cyclogram

    text = "".join(f"# {h}\n" for h in header) + yaml.safe_dump(doc, sort_keys=False, allow_unicode=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    try:
        load_cyclogram(tmp, A7V_ZM44_KES_SIGNALS)   # the stand's own loader: units, ranges, signals
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    tmp.replace(out)


def add_scale_parser(sub) -> None:
    """Add ``rig scale`` to the CLI's subparsers."""
    p = sub.add_parser("scale", help="bus <-> stand dynamic equivalence; stand cyclograms from bus scenarios",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicle-config", type=Path, default=DEFAULT_VEHICLE, help="vehicle YAML")
    p.add_argument("--stand-config", type=Path, default=DEFAULT_STAND, help="stand YAML")
    p.add_argument("--v-ref", type=float, default=40.0, metavar="KMH", help="speed of the reference stop [km/h]")
    p.add_argument("--a-ref", type=float, default=1.0, metavar="MPS2", help="its deceleration [m/s^2]")
    p.add_argument("--pressure", type=float, default=None, metavar="BAR",
                   help="stand working pressure [bar] (default: the A7V compensator's setting)")
    p.add_argument("--json", action="store_true", help="print one JSON object (SI)")
    p.add_argument("--bus-scenario", type=Path, help="generate a stand cyclogram for this bus scenario")
    p.add_argument("--out", type=Path, help="where to write the generated cyclogram (with --bus-scenario)")
    p.set_defaults(func=run_scale_command)


def run_scale_command(args: argparse.Namespace) -> int:
    """Print the equivalence; with ``--bus-scenario`` write the stand cyclogram. Exit 0, or 2 on bad input."""
    from models.bus_params import load_bus_config
    from rig.simulate import load_stand

    if args.bus_scenario is not None and args.out is None:
        raise ConfigError("<args>", None, "--out", "--bus-scenario needs --out FILE.yaml")
    bus, stand = load_bus_config(args.vehicle_config), load_stand(args.stand_config)
    try:
        eq = equivalence(bus, stand, v_ref_kmh=args.v_ref, a_ref_m_s2=args.a_ref,
                         stand_pressure_Pa=None if args.pressure is None else args.pressure * BAR)
    except ValueError as exc:
        raise ConfigError("<args>", None, "--v-ref/--a-ref/--pressure", str(exc)) from exc
    if args.json:
        print(json.dumps(eq.as_dict(), indent=1))
    else:
        print(report(eq))
    if args.bus_scenario is not None:
        doc, header = stand_cyclogram_from_bus(args.bus_scenario, eq)
        _write_checked(doc, header, args.out)
        if not args.json:
            print(f"wrote {args.out} ({len(doc['steps'])} steps; {header[-1]})\n"
                  f"run it: rig simulate {args.out} --stand-config {args.stand_config} --out LOG.mcap")
    return 0
