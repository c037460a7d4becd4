"""``rig replay LOG``: run a log's cyclogram again on the current models and compare with the log.

The run comes from the log's metadata (``run``: clock, dt, cyclogram, command; ``provenance``:
files and their sha256, git revision, packages); ``run.kind: bus`` ->
:func:`rig.bus_simulate.simulate_bus`, a stand's log -> that stand's ``replay_stepped`` part (e.g.
``stands/a7v_zm44_kes/replay.py``: ``rig simulate`` again, or ``rig run --fast`` with the logged command
line read back by the current parser).  A wall-clock log (emulated or lab stand) cannot be
bit-exact: the stand's ``replay_wall`` part drives its model from its initial state by the log's own
``/commands`` row by row, advanced by the plant time from the log's ``t`` (the tick's deadline:
skipped deadlines are gaps in it) and its ``/timing`` lateness (:func:`plant_periods`), and it is
compared within tolerance; in a log written before ``t`` was the deadline (no ``run.t_axis``, ``t``
counts the ticks run) the skipped deadlines are inferred from ``/timing``.

Bit-exact (every signal and ``t`` ``np.array_equal``, same rows): the same.  Else, with the log's
own inputs (sha256 of every file, git revision of a clean tree, packages, Python): diverged; with
changed inputs, within tolerance: ``|a - b| <= atol + atol_fs * max|b| + rtol * |b|`` (``a``
anywhere in its range over ``k +- lag_ticks``).  ``/timing`` (the host's) is never compared.
Exit codes: 0 the same, 1 diverged, 2 bad input (the log, a logged file missing, the tolerance file).
"""
from __future__ import annotations

import argparse
import contextlib
import fnmatch
import io
import json
import math
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from foundation.errors import ConfigError
from rig.mcap_reader import ChannelData, LogData, read_log

ROOT = Path(__file__).resolve().parent.parent
IGNORED_TOPICS = ("/timing",)
#: stepped clock, inputs changed: the model moved a little; a step may end up to 10 ticks apart
STEPPED_TOL = {"rtol": 1e-3, "atol": 0.0, "atol_fs": 1e-3, "lag_ticks": 0, "length_ticks": 10}
#: wall clock: 20 ticks of lag (Modbus-written commands such as em/enable reach the stand ~10 ms late,
#: CAN and the emulator's own tick phase), 2 % of the value and 1 % of full scale (asynchronous
#: sampling, stalls of the stand side); per signal 1 DBC bit and its frame's cycle time are added
WALL_TOL = {"rtol": 2e-2, "atol": 0.0, "atol_fs": 1e-2, "lag_ticks": 20, "length_ticks": 0}
_KEYS = ("rtol", "atol", "atol_fs", "lag_ticks", "length_ticks")


class Tolerance:
    """Defaults overridden by a tolerance file; per-signal settings by exact name, else the first glob."""

    def __init__(self, base: dict, source: str = "default"):
        self.base, self.source, self.signals, self.ignore = dict(base), source, [], []   # signals: (glob, dict)

    def of(self, name: str) -> dict:
        hits = [o for p, o in self.signals if p == name] or [o for p, o in self.signals if fnmatch.fnmatchcase(name, p)]
        return {**self.base, **(hits[0] if hits else {})}

    def ignored(self, name: str) -> bool:
        return any(fnmatch.fnmatchcase(name, p) for p in self.ignore) or bool(self.of(name).get("ignore"))


def _settings(d, keys, path, lines, loc: tuple) -> dict:
    out = {}
    for k, v in d.items():
        fld, ln = ".".join(map(str, loc + (k,))), lines.get(loc + (k,))
        if k == "ignore" and loc and isinstance(v, bool):
            out[k] = v
        elif k not in keys:
            raise ConfigError(path, ln, fld, "unknown key; expected " + ", ".join(keys + (("ignore",) if loc else
                                                                                            ("signals", "ignore"))))
        elif (not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0
                or k.endswith("_ticks") and (not float(v).is_integer() or v > 100_000)):
            raise ConfigError(path, ln, fld, f"expected a {'whole ' * k.endswith('_ticks')}number >= 0, got {v!r}")
        else:
            out[k] = int(v) if k.endswith("_ticks") else float(v)
    return out


def load_tolerance(path: str | None, defaults: dict) -> Tolerance:
    """YAML: the keys of :data:`_KEYS`; ``signals: {NAME|GLOB: {rtol, atol, atol_fs, lag_ticks, ignore}}``;
    ``ignore: [GLOB, ...]``.  Bad content: ConfigError naming the file, line and field."""
    tol = Tolerance(defaults, str(path or "default"))
    if path is None:
        return tol
    from foundation.config_loader import load_yaml
    data, lines = load_yaml(path)
    sigs, ign = data.pop("signals", {}), data.pop("ignore", [])
    tol.base.update(_settings(data, _KEYS, path, lines, ()))
    if not isinstance(ign, list) or not all(isinstance(p, str) for p in ign):
        raise ConfigError(path, lines.get(("ignore",)), "ignore", "expected a list of signal names or globs")
    if not isinstance(sigs, dict):
        raise ConfigError(path, lines.get(("signals",)), "signals", "expected a mapping: signal or glob -> tolerances")
    for name, o in sigs.items():
        if not isinstance(o, dict):
            raise ConfigError(path, lines.get(("signals", name)), f"signals.{name}", "expected a mapping of "
                              + ", ".join(_KEYS[:4] + ("ignore",)))
        tol.signals.append((str(name), _settings(o, _KEYS[:4], path, lines, ("signals", name))))
    tol.ignore = list(ign)
    return tol


# ----------------------------------------------------------------------------- which run, which files
def log_kind(log: LogData) -> tuple[str, str]:
    """``("bus", ...)``, ``("wall", ...)`` or the stand's name for its stepped run (its ``replay_kind`` part,
    e.g. ``"simulate"``, ``"run_fast"``), with how a report says it, from the log's run record."""
    run = log.metadata.get("run", {})
    if run.get("kind") == "bus":
        return "bus", "bus scenario"
    if run.get("clock") not in ("wall", "stepped"):
        raise ConfigError(str(log.path), None, "metadata.run.clock", f"unknown clock {run.get('clock')!r}")
    if run.get("clock") == "wall":
        return "wall", "wall-clock run"
    return log_stand(log).part("replay_kind")(run)


def log_stand(log: LogData):
    """The registered stand that wrote the log (foundation/stand_registry.py); ConfigError if none."""
    from foundation.stand_registry import stand_of_log

    kind = stand_of_log(log.metadata)
    if kind is None:
        raise ConfigError(str(log.path), None, "metadata.run", "no registered stand wrote this log")
    return kind


#: files a replay cannot do without (a wall-clock replay needs only the stand; others it checks if present)
REQUIRED = {"bus": ("scenario", "vehicle_config"), "wall": ("stand_config",)}
#: a stand's stepped run
REQUIRED_STEPPED = ("stand_config", "cyclogram")


def resolve_inputs(log: LogData, kind: str) -> list[dict]:
    """Every logged input file: where it is now (a relative path: from the current directory, the
    checkout, the log's directory) and its sha256 then and now.  ConfigError: a file missing."""
    from foundation.config_loader import sha256_file
    prov = log.metadata.get("provenance", {})
    keys = [k[:-5] for k in prov if k.endswith("_path") and k[:-5] + "_sha256" in prov]
    for key in REQUIRED.get(kind, REQUIRED_STEPPED):
        if key not in keys:
            raise ConfigError(str(log.path), None, f"metadata.provenance.{key}_path",
                              f"the log does not record its {key.replace('_', ' ')} file")
    out = []
    for key in keys:
        logged = Path(prov[key + "_path"])
        tried = [logged] if logged.is_absolute() else [Path.cwd() / logged, ROOT / logged, log.path.parent / logged]
        found = next((p for p in tried if p.is_file()), None)
        if found is None and (kind != "wall" or key in REQUIRED.get(kind, REQUIRED_STEPPED)):
            raise ConfigError(str(logged), None, f"provenance.{key}_path", f"the {key.replace('_', ' ')} of "
                              f"{log.path} is missing (looked at {', '.join(map(str, tried))})")
        now = sha256_file(found) if found else None
        out.append({"key": key, "logged_path": str(logged), "path": str(found) if found else None,
                    "logged_sha256": prov[key + "_sha256"], "sha256": now, "changed": now != prov[key + "_sha256"]})
    return out


def environment(log: LogData) -> dict:
    """Git revision (a dirty tree counts as changed), package versions and Python: then and now."""
    from rig.simulate import provenance
    prov, cur = log.metadata.get("provenance", {}), provenance({})
    env = {k: {"logged": prov.get(k, "unknown"), "now": cur[k]} for k in ("git_revision", "packages", "python")}
    for k, v in env.items():
        v["changed"] = v["logged"] != v["now"] or "unknown" in v["logged"] or v["now"].endswith("-dirty")
    return env


def logged_run_args(command: str, overrides: dict) -> tuple[argparse.Namespace, bool]:
    """The logged ``rig run`` command line read back by the current parser (its defaults if it cannot
    be, e.g. a run started in-process), with ``overrides``; and whether it was read."""
    from rig.run_args import run_parser
    tok, parser, parsed = command.split(), run_parser(), None
    if "run" in tok:
        with contextlib.redirect_stderr(io.StringIO()):
            try:
                parsed = parser.parse_known_args(tok[tok.index("run"):])[0]
            except SystemExit:
                parsed = None
    ok, parsed = parsed is not None, parsed or parser.parse_args(["run", "-", "--out", "-"])
    for k, v in overrides.items():
        setattr(parsed, k, v)
    return parsed, ok


def replay_stepped(kind: str, log: LogData, files: dict[str, str], out: Path) -> list[str]:
    """Run it again into ``out`` (the bus model, or the stand's ``replay_stepped`` part); notes on what may
    differ."""
    run = log.metadata.get("run", {})
    precision = run.get("log_precision") if run.get("log_precision") in ("float32", "float64") else None
    if kind != "bus":
        return log_stand(log).part("replay_stepped")(kind, log, files, out, precision)
    from rig.bus_scenario import load_bus_scenario
    from rig.bus_simulate import simulate_bus
    notes = []
    veh = load_bus_scenario(files["scenario"]).vehicle_path
    if Path(veh).resolve() != Path(files["vehicle_config"]).resolve():
        notes.append(f"the scenario now names the vehicle {veh}, the log {files['vehicle_config']}")
    simulate_bus(files["scenario"], out, progress=False, log_precision=precision)
    return notes


def plant_periods(log: LogData, n: int, dt: float) -> np.ndarray:
    """How many plant ticks a wall-clock stand ran before each of the log's first ``n`` reads: up to the
    read's deadline (its ``t``, skipped deadlines included) plus the tick's lateness (from ``/timing``)."""
    run, timing = log.metadata["run"], log.channels.get("/timing")
    late, missed = np.zeros(n), np.zeros(n)
    if timing is not None and len(timing) >= n and "timing/lateness_us" in timing.signals:
        late = np.nan_to_num(timing["timing/lateness_us"][:n]) * 1e-6
        work = np.nan_to_num(timing["timing/work_us"][:n]) * 1e-6 if "timing/work_us" in timing.signals else 0.0
        if run.get("overrun_policy", "skip").startswith("skip"):    # WallClock.done() skips these deadlines
            missed = np.floor((late + work) / dt)
    # plant ticks at the k-th read: its deadline k dt (skipped ones included) and the tick's lateness
    if str(run.get("t_axis", "")).startswith("deadlines"):          # t = k dt: the gaps are the skipped deadlines
        plant = np.round(np.round(log.channels["/measurements"].t[:n] / dt) + late / dt)
    else:                   # older logs: t counted the ticks run (k + 1), the skipped deadlines are inferred
        plant = np.round(np.arange(1, n + 1) + late / dt + np.concatenate([[0.0], np.cumsum(missed)[:-1]]))
    return np.maximum(np.diff(np.concatenate([[0], plant.astype(np.int64)])), 0)


def replay_wall(log: LogData, files: dict) -> tuple[dict[str, ChannelData], dict[str, dict], list[str]]:
    """The stand's model driven by the log's own /commands (its ``replay_wall`` part): its /measurements,
    per-signal tolerances, notes."""
    meas, cmds = (log.channels.get(t) for t in ("/measurements", "/commands"))
    if meas is None or cmds is None or len(cmds) == 0:
        raise ConfigError(str(log.path), None, "/commands", "a wall-clock log needs /measurements and /commands")
    run = log.metadata["run"]
    dt, n = float(run.get("dt_s", 1e-3)), min(len(meas), len(cmds))
    return log_stand(log).part("replay_wall")(log, files, n, dt, plant_periods(log, n, dt))


# ----------------------------------------------------------------------------- comparing
def _bad(a: np.ndarray, b: np.ndarray, tol: dict | None, fs: float) -> tuple[np.ndarray, np.ndarray | None]:
    """Rows that differ (``tol`` None: at all; else: ``b`` outside ``a``'s range over the lag window, widened)."""
    nan2 = np.isnan(a) & np.isnan(b)
    if tol is None:
        return ~((a == b) | nan2), None
    lag, allowed = int(tol["lag_ticks"]), tol["atol"] + tol["atol_fs"] * fs + tol["rtol"] * np.abs(b)
    if lag == 0:
        err = np.abs(a - b)
    else:
        from numpy.lib.stride_tricks import sliding_window_view
        pad = np.pad(a, lag, mode="edge")
        lo = sliding_window_view(np.where(np.isnan(pad), np.inf, pad), 2 * lag + 1).min(axis=1)
        hi = sliding_window_view(np.where(np.isnan(pad), -np.inf, pad), 2 * lag + 1).max(axis=1)
        err = np.maximum(np.maximum(lo - b, b - hi), 0.0)
    return ~(err <= allowed) & ~nan2, allowed


def compare(orig: dict[str, ChannelData], rep: dict[str, ChannelData], tol: Tolerance | None,
            per: dict[str, dict] | None = None, truncated: bool = False) -> dict:
    """Every signal of ``orig`` against ``rep`` over the shorter length: bit for bit (``tol`` None) or
    within tolerance; the first divergence over all signals is the earliest in time."""
    first, diverged, compared, missing = None, [], 0, []
    live = lambda chs: {t: c for t, c in chs.items() if t not in IGNORED_TOPICS}      # noqa: E731
    orig, rep = live(orig), live(rep)
    n_o, n_r = (max((len(c) for c in chs.values()), default=0) for chs in (orig, rep))
    for topic, ch in orig.items():
        rc = rep.get(topic)
        pairs = [("t", ch.t, None if rc is None else rc.t)] if tol is None else []
        pairs += [(s, ch[s], rc[s] if rc is not None and s in rc.signals else None) for s in ch.signals]
        for name, b, a in pairs:
            if tol is not None and tol.ignored(name):
                continue
            if a is None:
                missing.append(f"{topic}:{name}")
                continue
            compared += 1
            n = min(len(a), len(b))
            a, b, st = a[:n], b[:n], None
            if tol is not None:
                fin, p, st = np.abs(b[np.isfinite(b)]), (per or {}).get(name, {}), tol.of(name)
                st = {**st, "atol": st["atol"] + p.get("quantum", 0.0), "lag_ticks": st["lag_ticks"]
                      + p.get("frame_ticks", 0)}
            bad, allowed = _bad(a, b, st, float(fin.max()) if st is not None and fin.size else 0.0)
            if bad.any():
                i = int(np.argmax(bad))
                d = {"signal": name, "topic": topic, "index": i, "t": float(ch.t[i]), "logged": _f(b[i]),
                     "replayed": _f(a[i]), "rows": int(bad.sum())}
                if allowed is not None:
                    d["tolerance"] = _f(allowed[i])
                diverged.append(d)
                if first is None or d["t"] < first["t"]:
                    first = d
    extra = [f"{t}:{s}" for t, c in rep.items() for s in c.signals if t not in orig or s not in orig[t].signals]
    slack = 0 if tol is None else int(tol.base["length_ticks"])
    if (n_r < n_o or not truncated) and abs(n_o - n_r) > slack and (first is None or min(n_o, n_r) <= first["index"]):
        end = min(max((float(c.t[-1]) for c in chs.values() if len(c)), default=0.0) for chs in (orig, rep))
        first = {"signal": "(rows)", "topic": "", "index": min(n_o, n_r), "t": end, "logged": float(n_o),
                 "replayed": float(n_r), "rows": abs(n_o - n_r)}      # a truncated log may be the shorter
    return {"same": first is None and not missing and (tol is not None or not extra), "first_divergence": first,
            "signals_compared": compared, "diverged_signals": len(diverged), "missing": missing, "extra": extra,
            "rows": {"logged": n_o, "replayed": n_r}, "diverged": sorted(diverged, key=lambda d: d["t"])[:20]}


def _f(x) -> float | None:
    return float(x) if math.isfinite(float(x)) else None


# ----------------------------------------------------------------------------- the command
def replay(log_path: str, tolerance_file: str | None = None, out: str | None = None) -> dict:
    """Replay a log and compare; the report as a dict (``exit_code`` 0 the same, 1 diverged)."""
    try:
        log = read_log(log_path)
    except (ValueError, OSError) as exc:
        raise ConfigError(log_path, None, "LOG", str(exc) if isinstance(exc, ValueError) else "no such log file"
                          if isinstance(exc, FileNotFoundError) else f"cannot read: {exc}") from None
    if "run" not in log.metadata:
        raise ConfigError(log_path, None, "metadata.run", "the log has no run record: which run to repeat is unknown")
    kind, label = log_kind(log)
    inputs, env = resolve_inputs(log, kind), environment(log)
    files = {i["key"]: i["path"] for i in inputs}
    changed = [i["key"] for i in inputs if i["changed"]] + [k for k, v in env.items() if v["changed"]]
    run = log.metadata["run"]
    r: dict = {"log": str(log_path), "kind": kind, "kind_label": label, "clock": run.get("clock"),
               "dt_s": run.get("dt_s"),
               "cyclogram": run.get("cyclogram") or run.get("scenario"), "truncated": log.truncated,
               "inputs": inputs, "environment": env, "inputs_changed": changed, "replayed_log": None}
    tol = load_tolerance(tolerance_file, WALL_TOL if kind == "wall" else STEPPED_TOL)   # bad: exit 2 first
    if kind == "wall":
        rep, per, notes = replay_wall(log, files)
        m, names = log.channels["/measurements"], rep["/measurements"].signals
        keep = [s for s in m.signals if s in names]               # the wire-only signals have no model
        orig = {m.topic: ChannelData(m.topic, keep, m.units, m.t, m.values[:, [m.signals.index(s) for s in keep]])}
        notes.append("not in the model, not compared: " + ", ".join(s for s in m.signals if s not in names))
        res = compare(orig, rep, tol, per, log.truncated)
        r.update(mode="tolerance", bit_exact=compare(orig, rep, None, truncated=log.truncated)["same"])
    else:
        tmp = None if out else Path(tempfile.mkdtemp(prefix="rig-replay-"))
        path = Path(out) if out else tmp / "replay.mcap"
        try:
            notes = replay_stepped(kind, log, files, path)
            replayed = read_log(path)
        finally:
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)
        res = compare(log.channels, replayed.channels, None, truncated=log.truncated)
        r.update(bit_exact=res["same"], mode="bit-exact", replayed_log=str(path) if out else None)
        if not res["same"] and changed:
            r["first_difference"] = res["first_divergence"]
            res, r["mode"] = compare(log.channels, replayed.channels, tol, truncated=log.truncated), "tolerance"
    r.update(res, notes=notes, exit_code=0 if res["same"] else 1,
             tolerance=None if r["mode"] == "bit-exact" else {**tol.base, "source": tol.source})
    return r


def format_report(r: dict) -> str:
    out = [f"replay of {r['log']} ({r['kind_label']}, {r['clock']} clock, dt {r['dt_s']} s, {r['cyclogram']})"]
    for i in r["inputs"]:
        state = ("missing (not needed)" if i["path"] is None else "sha256 unchanged" if not i["changed"] else
                 f"CHANGED (logged sha256 {i['logged_sha256'][:12]}, now {i['sha256'][:12]})")
        out.append(f"  {i['key']:<15} {i['path'] or i['logged_path']}: {state}")
    for k, v in r["environment"].items():
        if v["changed"]:
            out.append(f"  {k:<15} logged {v['logged'][:60]}, now {v['now'][:60]}")
    out += [f"  note: {n}" for n in r["notes"]]
    out.append(f"  compared {r['signals_compared']} signals over {r['rows']['logged']} logged / "
               f"{r['rows']['replayed']} replayed rows" + (" (the log is truncated)" if r["truncated"] else ""))
    out += ["  not in the replay: " + ", ".join(r["missing"])] if r["missing"] else []
    tol, d = r["tolerance"], r["first_divergence"]
    how = "bit-exact" if tol is None else (f"within tolerance: rtol {tol['rtol']:g}, atol {tol['atol']:g} + "
                                           f"{tol['atol_fs']:g} of full scale, lag {tol['lag_ticks']} ticks "
                                           f"({tol['source']})")
    if r["same"]:
        out.append("  SAME: " + ("bit-exact" if r["bit_exact"] else how))
    else:
        where = "" if d is None else (f": first {d['signal']} at t = {d['t']:.4f} s (row {d['index']}), logged "
                                      f"{d['logged']!r}, replayed {d['replayed']!r}")
        out.append(f"  DIVERGED ({how}){where}; {r['diverged_signals']} signals diverge")
    out.append("  inputs changed since the log: " + (", ".join(r["inputs_changed"]) or "none"))
    return "\n".join(out)


def add_replay_parser(sub) -> None:
    """``rig replay LOG [--json] [--tolerance-file F] [--out LOG.mcap]``."""
    rp = sub.add_parser("replay", help="re-run a log's cyclogram on the current models and compare with the log")
    rp.add_argument("log", help="MCAP log of rig simulate, rig run (--fast, emulated, lab) or a bus scenario")
    rp.add_argument("--json", action="store_true", help="one JSON object on stdout")
    rp.add_argument("--tolerance-file", metavar="F", help="YAML: rtol, atol, atol_fs, lag_ticks, length_ticks, "
                                                         "signals: {NAME|GLOB: {...}}, ignore: [GLOB]")
    rp.add_argument("--out", metavar="LOG.mcap", help="keep the replayed log (stepped runs; default: discarded)")
    rp.set_defaults(func=run_replay_command)


def run_replay_command(args) -> int:
    """``rig replay``: 0 the same (bit-exact, or within tolerance where the inputs changed), 1 diverged,
    2 bad input (the message on stderr)."""
    try:
        r = replay(args.log, getattr(args, "tolerance_file", None), getattr(args, "out", None))
    except ConfigError as exc:
        print(f"rig: error: {exc}", file=sys.stderr)
        return exc.exit_code
    print(json.dumps(r, indent=1, allow_nan=False) if getattr(args, "json", False) else format_report(r))
    return r["exit_code"]
