"""``rig compare LOG1 LOG2 ... [--signals a,b] [--plot FILE.png] [--baseline LOG] [--tolerances FILE.yaml] [--json]``.

Tabulates the KPIs of several runs (:func:`rig.kpis.kpis`, one column per run),
overlays chosen signals in a PNG (one axis per signal, one line per run, time
in s), and with ``--baseline LOG`` compares every run with the baseline: a KPI
outside its tolerance is marked ``!`` with its deviation in percent (or the
difference, if the baseline value is 0) and the command exits 1, for CI
regression checks.  A KPI of the baseline that a run lacks (a regime that did
not happen, a step that was renamed) is a deviation too; a KPI only the run has
is shown but not judged.  Exit codes: 0 no deviation, 1 a deviation, 2 bad
input (a missing or unreadable log, a bad tolerance file, an unknown signal).

A KPI deviates when ``|value - baseline| > max(rel * |baseline|, abs)``.
Built-in tolerances (:data:`DEFAULT_TOLERANCES`; the first pattern that
matches the KPI name wins, ``fnmatch`` style)::

    timing/*                  not compared: late ticks and lateness depend on the machine and its load
    events/*_count            abs 0       any change in the supervisor events, trips or step timeouts
    *duration_s               2 %, 2 ms   a condition ends a step on a tick: 2 ticks of 1 ms of slack
    *_J                       1 %, 1 J    energies (1 J: near-zero energies are not judged on noise)
    *_ratio                   abs 0.01    one percentage point of a recovery, share or return ratio
    *pressure_max_Pa          2 %, 0.1 bar  a peak rides on the relief valve's transient
    *_Pa                      1 %, 0.1 bar
    *_rad_s                   1 %, 0.1 rad/s
    *_m / *_m_s               1 %, 1 m / 0.01 m/s
    *                         1 %

A tolerance file (YAML, validated; errors name file, line and field) adds
rules before the built-in ones, or replaces them::

    replace_defaults: false          # default false: the built-in rules still apply after these
    tolerances:
      regime_a/kes1_energy_gained_J: {rel: 0.005}      # exact names or fnmatch patterns
      "phase/*/duration_s": {rel: 0.05, abs: 0.01}
      timing/late_ticks_count: {abs: 0}                 # a wall-clock run on a quiet machine
      "hil/*": {compare: false}                         # not judged

``rel`` (fraction, default 0) and ``abs`` (in the KPI's unit, default 0) are
>= 0; in the file, exact names win over patterns, patterns go in file order.
"""
from __future__ import annotations

import argparse
import json
import sys
from fnmatch import fnmatchcase
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, StrictBool

from foundation.config_loader import load_model
from foundation.errors import ConfigError
from foundation.stand_registry import stand_of_log
from rig.kpis import is_bus_log, kpis
from rig.mcap_log import LogData, read_log

_DESCRIPTION = ("Tabulate the KPIs of runs, overlay chosen signals; with --baseline, mark KPIs beyond their "
                "tolerance and exit 1 (tolerances: the docstring of rig/compare.py)")

__all__ = ["Tolerance", "ToleranceFile", "DEFAULT_TOLERANCES", "load_tolerances", "tolerance_for",
           "find_deviations", "compare_logs", "format_table", "plot_overlay", "add_compare_parser",
           "run_compare_command", "main"]


def _number(value: Any) -> Any:
    if isinstance(value, bool):       # pydantic reads `true` as 1.0: in a tolerance file that is a typo
        raise ValueError(f"expected a number, got {str(value).lower()}")
    return value


Num = Annotated[float, BeforeValidator(_number), Field(ge=0, allow_inf_nan=False)]


class Tolerance(BaseModel):
    """How far a KPI may move from the baseline: ``max(rel * |baseline|, abs)``."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    rel: Num = Field(0.0, le=10, description="relative tolerance, a fraction of |baseline| (0.01 = 1 %)")
    abs: Num = Field(0.0, description="absolute tolerance in the KPI's unit")
    compare: StrictBool = Field(True, description="false: shown, not judged")


class ToleranceFile(BaseModel):
    """A ``--tolerances`` file."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    replace_defaults: StrictBool = Field(False, description="true: only this file's rules apply")
    tolerances: dict[Annotated[str, Field(min_length=1, max_length=200)], Tolerance] = Field(
        description="KPI name or fnmatch pattern -> {rel, abs, compare}")


_OFF = Tolerance(compare=False)
DEFAULT_TOLERANCES: tuple[tuple[str, Tolerance], ...] = (
    ("timing/*", _OFF),
    ("events/*_count", Tolerance()),
    ("*duration_s", Tolerance(rel=0.02, abs=0.002)),
    ("*_J", Tolerance(rel=0.01, abs=1.0)),
    ("*_ratio", Tolerance(abs=0.01)),
    ("*pressure_max_Pa", Tolerance(rel=0.02, abs=1e4)),
    ("*_Pa", Tolerance(rel=0.01, abs=1e4)),
    ("*_rad_s", Tolerance(rel=0.01, abs=0.1)),
    ("*_m", Tolerance(rel=0.01, abs=1.0)),
    ("*_m_s", Tolerance(rel=0.01, abs=0.01)),
    ("*", Tolerance(rel=0.01)),
)
Rules = list[tuple[str, Tolerance]]


def load_tolerances(path: str | None) -> tuple[Rules, list[str]]:
    """The rules in the order they are tried, and the patterns that came from the file."""
    if path is None:
        return list(DEFAULT_TOLERANCES), []
    tf = load_model(path, ToleranceFile)
    own = sorted(tf.tolerances.items(), key=lambda kv: any(ch in kv[0] for ch in "*?["))   # exact names first
    return own + ([] if tf.replace_defaults else list(DEFAULT_TOLERANCES)), list(tf.tolerances)


def tolerance_for(name: str, rules: Rules) -> Tolerance | None:
    """The first rule matching ``name``; None if none does (only with ``replace_defaults``)."""
    return next((tol for pattern, tol in rules if pattern == name or fnmatchcase(name, pattern)), None)


def _tol_text(tol: Tolerance | None) -> str:
    if tol is None or not tol.compare:
        return "not compared"
    if not tol.rel and not tol.abs:
        return "exact"
    return " | ".join(([f"{tol.rel * 100:g} %"] if tol.rel else []) + ([f"{tol.abs:g}"] if tol.abs else []))


def find_deviations(base: dict[str, float], run: dict[str, float], rules: Rules) -> list[dict[str, Any]]:
    """The KPIs of ``run`` outside their tolerance of ``base`` (KPIs missing from ``run`` included)."""
    out = []
    for name, b in base.items():
        tol = tolerance_for(name, rules)
        if tol is None or not tol.compare:
            continue
        v = run.get(name)
        limit = max(tol.rel * abs(b), tol.abs)
        item = {"kpi": name, "value": v, "baseline": b, "difference": None, "relative": None,
                "limit": limit, "tolerance": {"rel": tol.rel, "abs": tol.abs}, "missing": v is None}
        if v is None:
            out.append(item)
            continue
        if abs(v - b) > limit:
            item.update(difference=v - b, relative=(v - b) / abs(b) if b else None)
            out.append(item)
    return out


def _read(path: str) -> LogData:
    if not Path(path).is_file():
        raise ConfigError(path, None, "LOG", "no such log file")
    try:
        return read_log(path)
    except ValueError as exc:
        raise ConfigError(path, None, "LOG", str(exc)) from None


def _labels(paths: list[str]) -> list[str]:
    labels: list[str] = []
    for p in paths:
        stem, label, n = Path(p).stem, Path(p).stem, 1
        while label in labels:
            n += 1
            label = f"{stem}~{n}"
        labels.append(label)
    return labels


def _kind(log: LogData) -> str:
    if is_bus_log(log):
        return "bus"
    return "bus_in_the_loop" if "/bus/measured" in log.channels else "stand"


def compare_logs(paths: list[str], baseline: str | None = None, rules: Rules | None = None,
                 ) -> tuple[dict[str, Any], list[LogData]]:
    """The result of ``rig compare --json`` for these logs, and the logs read.

    The baseline (if any) is the first run; every other run is judged against it with ``rules``
    (default :data:`DEFAULT_TOLERANCES`).
    """
    rules = list(DEFAULT_TOLERANCES) if rules is None else rules
    all_paths = ([baseline] if baseline else []) + list(paths)
    logs = [_read(p) for p in all_paths]
    labels = _labels(all_paths)
    values = [kpis(log) for log in logs]
    runs = []
    for i, (path, log) in enumerate(zip(all_paths, logs)):
        info: dict[str, Any] = {"label": labels[i], "log": str(path), "kind": _kind(log),
                                "baseline": bool(baseline) and i == 0, "truncated": bool(log.truncated),
                                "completed": any(e["kind"] == "run_end" for e in log.events), "inertia": None}
        kind = None if is_bus_log(log) else stand_of_log(log.metadata)
        if kind is not None and kind.has("inertias"):
            info["inertia"] = kind.part("inertias")(log)     # the inertias behind its energies
        runs.append(info)
    names: list[str] = []
    for v in values:
        names += [n for n in v if n not in names]
    table = {n: [v.get(n) for v in values] for n in names}
    deviations = []
    if baseline:
        for i in range(1, len(logs)):
            for d in find_deviations(values[0], values[i], rules):
                deviations.append({"run": labels[i], "log": str(all_paths[i]), **d})
    result = {"runs": runs, "kpis": table, "deviations": deviations}
    json.dumps(result, allow_nan=False)
    return result, logs


def _cell(v: float | None) -> str:
    return "-" if v is None else f"{v:.6g}"


def _mark(d: dict[str, Any]) -> str:
    if d["missing"]:
        return " !missing"
    return f" !{d['relative'] * 100:+.2f} %" if d["relative"] is not None else f" !{d['difference']:+.3g}"


def format_table(result: dict[str, Any], rules: Rules | None = None) -> str:
    """Plain aligned text: the runs, one row per KPI, one column per run, and the tolerance."""
    rules = list(DEFAULT_TOLERANCES) if rules is None else rules
    runs, table = result["runs"], result["kpis"]
    marks = {(d["run"], d["kpi"]): _mark(d) for d in result["deviations"]}
    lines = ["Runs:"]
    for r in runs:
        notes = [x for x, on in (("baseline", r["baseline"]), ("truncated", r["truncated"]),
                                 ("not completed", not r["completed"])) if on]
        lines.append(f"  {r['label']:<16} {r['log']}  [{r['kind']}{'' if not notes else ', ' + ', '.join(notes)}]")
        if r["inertia"]:
            j = r["inertia"]
            js = ", ".join(f"{k.removesuffix('_kgm2')} {v:g} kg·m²" for k, v in j.items() if k.endswith("_kgm2"))
            lines.append(f"  {'':<16} {js} from the {j['source']}")
    heads = [r["label"] + (" (base)" if r["baseline"] else "") for r in runs]
    cells = {n: [_cell(v) + marks.get((runs[i]["label"], n), "") for i, v in enumerate(vals)]
             for n, vals in table.items()}
    wn = max([3] + [len(n) for n in table])
    widths = [max([len(h)] + [len(c[i]) for c in cells.values()]) for i, h in enumerate(heads)]
    lines += ["", "  ".join([f"{'KPI':<{wn}}"] + [h.rjust(w) for h, w in zip(heads, widths)] + ["tolerance"])]
    for n, row in cells.items():
        lines.append("  ".join([f"{n:<{wn}}"] + [c.rjust(w) for c, w in zip(row, widths)]
                               + [_tol_text(tolerance_for(n, rules))]))
    if any(r["baseline"] for r in runs):
        devs = result["deviations"]
        lines += ["", f"{len(devs)} deviation(s) beyond tolerance against the baseline"
                  + (": " + ", ".join(sorted({f"{d['run']}: {d['kpi']}" for d in devs})) if devs else "")]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- the overlay
#: SI unit -> the unit the plot shows it in (foundation.units converts)
_SHOWN = {"rad/s": "rpm", "Pa": "bar", "m/s": "km/h", "K": "degC", "m^3/s": "L/min"}
_DEFAULT_SIGNALS = {"bus": ("vehicle/speed", "kes/speed", "kes/energy"),
                    "stand": ("kes1/speed", "em/speed", "hst/pressure")}


def _display(values: np.ndarray, unit: str) -> tuple[np.ndarray, str]:
    from foundation.units import from_si

    shown = _SHOWN.get(unit)
    if shown is None:
        return values, unit
    a = from_si(0.0, shown, unit)
    return a + (from_si(1.0, shown, unit) - a) * values, shown


def _signals(arg: str | None, logs: list[LogData]) -> list[str]:
    have = {n for log in logs for n in log.signal_names()}
    if arg is None:
        kind = "bus" if any(is_bus_log(log) for log in logs) else "stand"
        return [n for n in _DEFAULT_SIGNALS[kind] if n in have] or sorted(have)[:3]
    names = [s.strip() for s in arg.split(",") if s.strip()]
    if not names or len(names) > 16:
        raise ConfigError("<args>", None, "--signals", f"expected 1..16 signal names separated by commas, got {arg!r}")
    for n in names:
        if n not in have:
            from difflib import get_close_matches

            close = get_close_matches(n, sorted(have), n=3)
            raise ConfigError("<args>", None, "--signals", f"signal {n!r} is in none of the logs",
                              ("did you mean: " + ", ".join(close) + "?\n" if close else "")
                              + "available: " + ", ".join(sorted(have)))
    return names


def plot_overlay(logs: list[LogData], labels: list[str], signals: list[str], path: str | Path) -> Path:
    """One axis per signal (time in s, engineering units), each run a line; PNG/SVG/PDF by suffix."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(len(signals), 1, sharex=True, squeeze=False, figsize=(10, 2.4 * len(signals) + 0.8))
    for ax, name in zip(axes[:, 0], signals):
        shown = ""
        for log, label in zip(logs, labels):
            if log.has(name):
                t, v, unit = log.signal(name)
                y, shown = _display(v, unit)
                ax.plot(t, y, lw=1.0, label=label)
        ax.set_ylabel(f"{name}\n[{shown or '-'}]", fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="best")
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- the command
def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", nargs="+", metavar="LOG", help="run logs (MCAP)")
    p.add_argument("--signals", metavar="A,B", help="signals to overlay (default: the main speeds and pressure)")
    p.add_argument("--plot", metavar="FILE.png", help="write the overlay of the signals here")
    p.add_argument("--baseline", metavar="LOG", help="judge every run against this log; exit 1 on a deviation")
    p.add_argument("--tolerances", metavar="FILE.yaml", help="per-KPI tolerances (see rig/compare.py)")
    p.add_argument("--json", action="store_true", help="one JSON object {runs, kpis, deviations} on stdout")


def add_compare_parser(sub) -> argparse.ArgumentParser:
    """Add ``compare`` to the ``rig`` subparsers object (``func`` = :func:`run_compare_command`)."""
    p = sub.add_parser("compare", help="tabulate the KPIs of runs, overlay signals, check against a baseline",
                       description=_DESCRIPTION)
    _add_arguments(p)
    p.set_defaults(func=run_compare_command)
    return p


def run_compare_command(args: argparse.Namespace) -> int:
    """``rig compare``: 0 no deviation, 1 a deviation from the baseline.

    Raises:
        ConfigError: a missing or unreadable log, a bad tolerance file, a bad ``--signals`` or ``--plot``
            (exit code 2).
    """
    if args.signals is not None and not args.plot:
        raise ConfigError("<args>", None, "--signals", "the signals are overlaid in a plot: give --plot FILE.png")
    if args.plot and Path(args.plot).suffix.lower() not in (".png", ".svg", ".pdf"):
        raise ConfigError("<args>", None, "--plot", f"expected a .png (or .svg, .pdf) file, got {args.plot!r}")
    rules, own = load_tolerances(args.tolerances)
    result, logs = compare_logs(list(args.logs), args.baseline, rules)
    for pattern in own:
        if not any(pattern == n or fnmatchcase(n, pattern) for n in result["kpis"]):
            print(f"rig compare: warning: {args.tolerances}: tolerance {pattern!r} matches no KPI of these logs",
                  file=sys.stderr)
    if args.plot:
        signals = _signals(args.signals, logs)
        path = plot_overlay(logs, [r["label"] for r in result["runs"]], signals, args.plot)
        print(f"wrote {path}", file=sys.stderr if args.json else sys.stdout)
    if args.json:
        print(json.dumps(result, indent=1, allow_nan=False))
    else:
        print(format_table(result, rules), end="")
    return 1 if result["deviations"] else 0


def main(argv: list[str] | None = None) -> int:
    """``python -m rig.compare ...`` (the same as ``rig compare ...``): the exit code."""
    p = argparse.ArgumentParser(prog="rig compare", description=_DESCRIPTION)
    _add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run_compare_command(args)
    except ConfigError as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return exc.exit_code


if __name__ == "__main__":
    sys.exit(main())
