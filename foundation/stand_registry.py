"""The registered stands: every stand is one package that provides a :class:`StandKind`.

A stand package declares its kind under the entry-point group ``hil_rig.stands``
(``pyproject.toml``; the model is python-can's interface registry)::

    [project.entry-points."hil_rig.stands"]
    my_stand = "stands.my_stand:STAND"

Nothing of a stand is imported until it is used: :func:`stand_kinds` loads the
entry points (small modules holding a :class:`StandKind`), and a kind's
:meth:`StandKind.part` imports the module behind one role the first time it
is asked for.  Generic code finds a stand from one place only: the ``stand:``
key of a stand file or cyclogram (:func:`stand_of_file`), and for a log its
``run`` metadata (:func:`stand_of_log`).  It never names a stand.

The roles a stand provides (``parts``; a generic command that needs a role
the stand lacks says so, exit code 2):

=================== ==========================================================
``load_config``     ``(path) -> config``: the stand file, checked (ConfigError)
``signals``         the signal table (``drivers.signals.SignalSpec`` tuple)
``profile``         the wire stand's ``drivers.stand_profile.StandProfile``
``codec``           ``(dbc_path) -> CanCodec`` for the stand's DBC
``register_map``    ``(path) -> RegisterMap`` for the stand's register map
``fault_switches``  the emulator's fault-switch class (``.parse(spec)``)
``emulator``        the emulator class ``(cfg, codec, rmap, channel, port, faults, can_interface=)``
``simulate``        ``(args) -> exit code``: ``rig simulate`` of one of its cyclograms
``run``             ``(args) -> RunResult``: ``rig run`` of one of its cyclograms
``envelope``        ``(cfg) -> rig.envelope.Envelope``: what a cyclogram may command
``kpis``            ``(log, out)``: adds the stand run's KPIs to ``out`` (rig/kpis.py)
``inertias``        ``(log) -> dict or None``: the inertias behind its energies (``rig compare``)
``report``          ``(log, summary, phases) -> rig.report.StandSections``: its sections of the HTML report
``plot``            ``(log, out) -> path``: ``rig plot`` of one of its logs (a PNG)
``characterise``    ``(targets)``: adds its targets to ``rig characterise`` (argparse subparsers)
``replay_kind``     ``(run metadata) -> (kind, label)``: which stepped run wrote a log (``rig replay``)
``replay_stepped``  ``(kind, log, files, out, precision) -> notes``: that run again into ``out``
``replay_wall``     ``(log, files, n, dt, plant_ticks) -> (measurements, tolerances, notes)``: the model
                    driven by a wall-clock log's own commands
=================== ==========================================================
"""
from __future__ import annotations

import functools
import importlib
import re
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Mapping

from foundation.errors import ConfigError

__all__ = ["ENTRY_POINT_GROUP", "ROOT", "StandKind", "stand_kinds", "stand_kind", "stand_key_of_file",
           "stand_of_file", "stand_of_log"]

ENTRY_POINT_GROUP = "hil_rig.stands"
#: the repository: a kind's files are relative to it
ROOT = Path(__file__).resolve().parents[1]
#: a top-level ``stand:`` key (no YAML parse: a broken file is reported by the stand's own loader)
_STAND_KEY = re.compile(r"^stand:[ \t]*[\"']?([A-Za-z0-9_.-]+)[\"']?[ \t]*(?:#.*)?$", re.MULTILINE)


@dataclass(frozen=True)
class StandKind:
    """Everything stand-specific, by name.

    Attributes:
        name: The ``stand:`` key of its stand file and cyclograms.
        description: One line for ``rig stands``.
        config: Its default stand file, relative to the repository.
        dbc: Its CAN database, relative to the repository.
        register_map: Its Modbus register map, relative to the repository.
        cyclograms: Its shipped cyclograms, relative to the repository.
        parts: Role -> ``"module:attribute"``, imported on first use (the roles: module docstring).
        legacy_run_kinds: Values of a log's ``run.kind`` that logs written before ``run.stand_kind``
            existed used for this stand.
        default_kind: A file without a ``stand:`` key, or with a name no registered stand has, is this
            stand (files written before the key existed; a stand whose file's ``stand:`` is free text,
            a lab's copy under its own name); at most one registered stand says so.
    """

    name: str
    description: str
    config: str
    dbc: str
    register_map: str
    cyclograms: tuple[str, ...] = ()
    parts: Mapping[str, str] = field(default_factory=dict)
    legacy_run_kinds: tuple[str, ...] = ()
    default_kind: bool = False

    def has(self, role: str) -> bool:
        """Whether the stand provides ``role``."""
        return role in self.parts

    def part(self, role: str) -> Any:
        """The object behind ``role``, imported now if it was not yet.

        Raises:
            ConfigError: The stand does not provide ``role`` (exit code 2).
        """
        target = self.parts.get(role)
        if target is None:
            raise ConfigError(self.path("config"), None, "stand",
                              f"the {self.name} stand provides no {role!r} (it has: {', '.join(sorted(self.parts))})")
        return _resolve(target)

    def path(self, which: str) -> Path:
        """``"config"``, ``"dbc"`` or ``"register_map"`` as an absolute path."""
        return ROOT / getattr(self, which)

    def describe(self) -> dict[str, Any]:
        """The kind for ``rig stands --json``."""
        return {"name": self.name, "description": self.description, "config": self.config, "dbc": self.dbc,
                "register_map": self.register_map, "cyclograms": list(self.cyclograms)}


@functools.lru_cache(maxsize=None)
def _resolve(target: str) -> Any:
    module, _, attr = target.partition(":")
    obj: Any = importlib.import_module(module)
    for name in attr.split(".") if attr else ():
        obj = getattr(obj, name)
    return obj


@functools.lru_cache(maxsize=1)
def stand_kinds() -> dict[str, StandKind]:
    """Every registered stand by name, in the order of their names."""
    kinds: dict[str, StandKind] = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        kind = ep.load()
        if not isinstance(kind, StandKind) or kind.name != ep.name:
            raise TypeError(f"entry point {ep.name} = {ep.value!r} is not the StandKind named {ep.name!r}")
        kinds[kind.name] = kind
    if sum(k.default_kind for k in kinds.values()) > 1:
        raise TypeError("more than one registered stand claims files without a `stand:` key")
    return dict(sorted(kinds.items()))


def stand_kind(name: str, source: str = "<args>", line: int | None = None) -> StandKind:
    """The registered stand ``name``; a name no stand has is the default stand (:attr:`StandKind.default_kind`).

    Raises:
        ConfigError: No such stand and no default, naming ``source``, ``line`` and the registered ones
            (exit code 2).
    """
    kinds = stand_kinds()
    if name in kinds:
        return kinds[name]
    default = next((k for k in kinds.values() if k.default_kind), None)
    if default is not None:
        return default
    raise ConfigError(source, line, "stand", f"unknown stand {name[:40]!r}; registered: {', '.join(kinds) or 'none'}")


def stand_key_of_file(path: str | Path) -> tuple[str | None, int | None]:
    """The top-level ``stand:`` value of a YAML file and its line (``None, None`` without one or unreadable);
    the first 64 kB, no YAML parse."""
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            text = fh.read(65536)
    except OSError:
        return None, None
    m = _STAND_KEY.search(text)
    if m is None:
        return None, None
    return m.group(1), text.count("\n", 0, m.start()) + 1


def stand_of_file(path: str | Path) -> StandKind:
    """The stand of a stand file or cyclogram: its ``stand:`` key (see :func:`stand_kind`); without one the
    default stand (:attr:`StandKind.default_kind`).

    Raises:
        ConfigError: An unknown ``stand:`` value or no key, and no default stand (exit code 2).
    """
    name, line = stand_key_of_file(path)
    if name is not None:
        return stand_kind(name, str(path), line)
    for kind in stand_kinds().values():
        if kind.default_kind:
            return kind
    raise ConfigError(str(path), None, "stand", f"no `stand:` key; registered: {', '.join(stand_kinds()) or 'none'}")


def stand_of_log(metadata: Mapping[str, Any]) -> StandKind | None:
    """The stand a log was written on, from its ``run`` metadata (``run.stand_kind``; for older logs
    ``run.kind``); None for a log of no registered stand (e.g. the bus model alone)."""
    run = metadata.get("run", {}) if isinstance(metadata, Mapping) else {}
    kinds = stand_kinds()
    name = run.get("stand_kind")
    if name in kinds:
        return kinds[name]
    legacy = run.get("kind")
    for kind in kinds.values():
        if legacy in kind.legacy_run_kinds:
            return kind
    if legacy in (None, ""):
        return next((k for k in kinds.values() if k.default_kind), None)
    return None
