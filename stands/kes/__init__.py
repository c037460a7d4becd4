"""The KES flywheel characterisation stand (the flywheel the bus model of seed 000 uses)."""
from foundation.stand_registry import StandKind

STAND = StandKind(
    name="kes",
    description="KES flywheel on a torque-controlled drive in a vacuum housing: losses, inertia, "
                "bearing temperatures, containment (characterises the bus model's KES)",
    config="config/stands/kes.yaml",
    dbc="config/can/kes.dbc",
    register_map="config/modbus/kes.yaml",
    cyclograms=("config/cyclograms/kes_spin_down.yaml", "config/cyclograms/kes_torque_steps.yaml"),
    parts={
        "load_config": "stands.kes.params:load_kes_stand_config",
        "signals": "stands.kes.signals:KES_STAND_SIGNALS",
        "profile": "stands.kes.profile:KES_PROFILE",
        "codec": "stands.kes.profile:kes_codec",
        "register_map": "stands.kes.profile:load_kes_register_map",
        "fault_switches": "stands.kes.faults:KesFaultSwitches",
        "emulator": "stands.kes.emulator:KesEmulator",
        "simulate": "stands.kes.run:simulate_kes_command",
        "run": "stands.kes.run:run_kes_command",
        "envelope": "stands.kes.envelope:kes_envelope",
        "kpis": "stands.kes.review:kes_kpis",
        "report": "stands.kes.report:kes_report",
        "characterise": "stands.kes.characterise:add_characterise_target",
        "replay_kind": "stands.kes.replay:kes_replay_kind",
        "replay_stepped": "stands.kes.replay:kes_replay_stepped",
        "replay_wall": "stands.kes.replay:kes_replay_wall",
    },
    legacy_run_kinds=("kes",),
)
