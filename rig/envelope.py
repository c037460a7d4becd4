"""The cyclogram against the stand's envelope, before the stand leaves INACTIVE.

:func:`check_envelope` walks the steps with the command values they set and
refuses (:class:`foundation.errors.CyclogramError`, exit code 2, with the step's
file and line) a step that would command

* a value outside the stand's limits, or an on/off command other than 0 or 1;
* a ramp faster than the actuator follows.

The limits are the stand's :class:`Envelope`, which its ``envelope`` part
builds from the stand file (``stands/<stand>/envelope.py``).

A ``set`` step is a step change: the actuators follow it at their own rate,
which is what they are for; only ramps state a rate.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

from foundation.errors import CyclogramError
from rig.cyclogram import Cyclogram, Step

__all__ = ["Envelope", "check_envelope", "command_ranges", "envelope_of", "ramp_rates"]

@dataclass(frozen=True)
class Envelope:
    """A stand's envelope, its ``envelope`` part (foundation/stand_registry.py) builds it from the stand file.

    Attributes:
        ranges: Command -> (lowest, highest [SI], where the bound comes from).
        rates: Command -> (fastest ramp its actuator follows [SI/s], why).
        on_off: Commands that are on/off: 0 or 1.
        initial: Commands' values before the cyclogram sets them (a ramp's rate starts from here).
    """

    ranges: Mapping[str, tuple[float, float, str]]
    rates: Mapping[str, tuple[float, str]] = field(default_factory=dict)
    on_off: tuple[str, ...] = ()
    initial: Mapping[str, float] = field(default_factory=dict)


def envelope_of(cfg) -> Envelope:
    """The envelope of the stand file ``cfg`` (its ``stand:`` names the stand)."""
    from foundation.stand_registry import stand_kind

    return stand_kind(cfg.stand).part("envelope")(cfg)


def command_ranges(cfg) -> dict[str, tuple[float, float, str]]:
    """Allowed range of each bounded command (SI) and where the bound comes from."""
    return dict(envelope_of(cfg).ranges)


def ramp_rates(cfg) -> dict[str, tuple[float, str]]:
    """The fastest ramp each actuator follows [unit/s] and why."""
    return dict(envelope_of(cfg).rates)


def _refuse(cyc: Cyclogram, step: Step | None, field: str, message: str, hint: str = "") -> CyclogramError:
    line = step.line if step is not None else None
    return CyclogramError(str(cyc.path), line or None, field, message, hint)


def _check_value(cyc: Cyclogram, step: Step | None, field: str, name: str, value: float,
                 env: Envelope) -> None:
    if name not in env.ranges:
        return
    lo, hi, why = env.ranges[name]
    if name in env.on_off:
        if value not in (0.0, 1.0):
            raise _refuse(cyc, step, field, f"{name} is on/off: 0 or 1, got {value:g}")
        return
    if not (lo - 1e-12 * max(1.0, abs(hi)) <= value <= hi * (1 + 1e-12)):
        raise _refuse(cyc, step, field, f"{name} = {value:g} is outside the stand's envelope "
                                        f"{lo:g} .. {hi:g} (SI; {why})",
                      "lower the target, or change the limit in the stand file if the stand allows it")


def check_envelope(cyc: Cyclogram, cfg) -> None:
    """Raise :class:`CyclogramError` at the first step outside the envelope (see the module docstring)."""
    env = envelope_of(cfg)
    rates = env.rates
    commands: dict[str, float] = dict(env.initial)
    for name, value in cyc.initial.items():
        _check_value(cyc, None, f"initial.{name}", name, value, env)
        commands[name] = value
    for step in cyc.steps:
        base = f"steps[{step.index}]"
        for name, value in step.targets.items():
            _check_value(cyc, step, f"{base}.targets.{name}", name, value, env)
            if step.action == "ramp" and name in rates and step.duration_s:
                rate = abs(value - commands.get(name, 0.0)) / step.duration_s
                limit, why = rates[name]
                if rate > limit * (1 + 1e-9):
                    raise _refuse(cyc, step, f"{base}.duration",
                                  f"the ramp of {name} runs at {rate:.4g}/s, faster than the actuator follows "
                                  f"({limit:.4g}/s: {why})",
                                  f"make the ramp last at least {abs(value - commands.get(name, 0.0)) / limit:.3g} s")
        commands.update(step.targets)
