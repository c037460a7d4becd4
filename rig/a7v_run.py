"""``rig run`` on the A7V/ZM44 + KES stand: the cyclogram, the stand file, the supervisor, the clock.

* ``--fast``: the in-process model stand (:class:`drivers.model_stand.ModelStand`)
  on the stepped clock — the same cyclogram as on the wire, as fast as possible;
  with ``--fault``/``--faults`` the in-process emulation of the I/O controller
  and its fault switches (:class:`sim_hw.stepped_stand.SteppedFaultStand`),
  switched on at the start;
* ``--stand emulated`` (default): ``rig emulate`` started as a child process on
  a private CAN channel and a free Modbus port on 127.0.0.1, the controller
  talking to it over the wire with :class:`drivers.wire_stand.WireStand` on
  the wall clock; the child is stopped (SIGINT, by its PID) at the end;
* ``--stand lab``: the same driver against a real stand whose CAN interface and
  channel and Modbus address come from the command line and the register map.

Everything is validated before anything starts (exit code 2).
"""
from __future__ import annotations

from pathlib import Path

from drivers.signals import A7V_ZM44_KES_SIGNALS
from foundation.errors import ConfigError
from rig.cyclogram import load_cyclogram
from rig.run import RunResult, run_cyclogram
from rig.run_setup import compiled_tick, emulator_process, latch_after_trip
from rig.safe_stop import Latch
from rig.simulate import check_stand_matches, load_stand, provenance, resolve_stand_config
from rig.supervisor import Supervisor

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_DBC = ROOT / "config" / "can" / "a7v_zm44_kes.dbc"
DEFAULT_MAP = ROOT / "config" / "modbus" / "a7v_zm44_kes.yaml"


def run_a7v_command(args) -> RunResult:
    """``rig run`` of an A7V/ZM44 + KES stand cyclogram, as parsed by the CLI."""
    cyc = load_cyclogram(args.cyclogram, A7V_ZM44_KES_SIGNALS)
    stand_path = resolve_stand_config(cyc, args.stand_config)
    cfg = load_stand(stand_path)
    check_stand_matches(cyc, stand_path, cfg)
    if not args.safe_wait >= 0:
        raise ConfigError("<args>", None, "--safe-wait", f"must be >= 0 s, got {args.safe_wait:g}")
    watched = tuple(sorted({t.signal for s in cyc.steps if s.until for t in s.until.terms}))
    from rig.envelope import check_envelope

    check_envelope(cyc, cfg)                  # outside the envelope: exit 2 before anything starts
    from realtime.wall_clock import OverrunPolicy

    overrun = OverrunPolicy(args.overrun, args.max_overruns)
    live = None
    if args.live:
        live = {"rrd": str(Path(args.out).with_suffix(".rrd"))} if args.live == "rrd" else {"grpc": args.live}
    files = {"stand_config": stand_path, "cyclogram": cyc.path}
    coupling = None
    from rig.bus_hil import BusCoupling, has_bus_in_the_loop, load_bus_hil

    if has_bus_in_the_loop(cyc.path):
        hil = load_bus_hil(cyc, cfg)          # a bad section: exit 2 before anything starts
        coupling = BusCoupling(hil, 1e-3)
        files["vehicle_config"] = hil.vehicle_path
        if hil.bus.kes.losses_file is not None:   # a measured KES loss map (kes.losses_file)
            files["kes_losses"] = Path(hil.bus.kes.losses_file)
    specs: list[str] = []
    if args.faults or args.fault:
        from sim_hw.faults import load_fault_file, parse_fault_spec

        specs = (load_fault_file(args.faults) if args.faults else []) + list(args.fault or ())
        for spec in specs:
            parse_fault_spec(spec)            # a bad spec: exit 2 before anything starts
    if args.fast:
        from drivers.model_stand import ModelStand

        if specs:                             # the emulator's faults, on the stepped clock, from t = 0
            from sim_hw.faults import parse_fault_spec
            from sim_hw.stepped_stand import SteppedFaultStand

            stand = SteppedFaultStand(cfg)
            for spec in specs:
                stand.inject(0.0, *parse_fault_spec(spec))
        else:
            stand = ModelStand(cfg)
        safety = Supervisor(cfg, tuple(s.name for s in stand.measured), watched)
        md = {"provenance": provenance(files), "run": {"stand": "model (in-process)"}}
        with stand:
            return run_cyclogram(stand, cyc, args.out, clock="stepped", safety=safety, metadata=md, live=live,
                                 coupling=coupling, stand_config=cfg, safe_wait_max_s=args.safe_wait, progress=getattr(args, 'console', None),
                                 log_precision=args.log_precision)
    from drivers.can_codec import CanCodec
    from drivers.modbus_map import load_register_map
    from drivers.wire_stand import WireStand

    codec = CanCodec(DEFAULT_DBC)
    rmap = load_register_map(DEFAULT_MAP)
    files.update({"dbc": DEFAULT_DBC, "register_map": DEFAULT_MAP})
    md = {"provenance": provenance(files)}
    latch = Latch(args.stand, cfg.stand)
    latch.check()                             # a safe stop nobody acknowledged: exit 3 before anything starts
    if args.stand == "emulated":
        with emulator_process(stand_path, args.fault or [], faults_file=args.faults) as emu:
            md["run"] = {"stand": f"emulated (pid {emu['pid']})"}
            stand = WireStand(cfg, codec, rmap, can_interface="rig_unix", can_channel=emu["can_channel"],
                              modbus_port=int(emu["modbus_port"]))
            with stand:
                safety = _supervisor(cfg, stand, watched, args)
                res = run_cyclogram(stand, cyc, args.out, clock="wall", safety=safety, metadata=md, live=live,
                                    overrun=overrun, cpu=args.cpu, fifo_priority=args.fifo,
                                    rt_helpers=(int(emu["pid"]),), coupling=coupling, stand_config=cfg,
                                    safe_wait_max_s=args.safe_wait, progress=getattr(args, 'console', None),
                                    log_precision=args.log_precision, compiled=compiled_tick(args))
        return latch_after_trip(latch, res)
    md["run"] = {"stand": f"lab ({args.can_interface}:{args.can_channel})"}
    stand = WireStand(cfg, codec, rmap, can_interface=args.can_interface, can_channel=args.can_channel)
    with stand:
        safety = _supervisor(cfg, stand, watched, args)
        res = run_cyclogram(stand, cyc, args.out, clock="wall", safety=safety, metadata=md, live=live,
                            overrun=overrun, cpu=args.cpu, fifo_priority=args.fifo, coupling=coupling,
                            stand_config=cfg, safe_wait_max_s=args.safe_wait, progress=getattr(args, 'console', None),
                            log_precision=args.log_precision, compiled=compiled_tick(args))
    return latch_after_trip(latch, res)


def _supervisor(cfg, stand, watched: tuple[str, ...], args) -> Supervisor:
    return Supervisor(cfg, tuple(s.name for s in stand.measured), watched, max_age_s=args.max_signal_age)
