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
        "load_config": "models.kes_stand_params:load_kes_stand_config",
        "signals": "drivers.signals:KES_STAND_SIGNALS",
        "profile": "drivers.stand_profile:KES_PROFILE",
        "codec": "drivers.kes_stand_profile:kes_codec",
        "register_map": "drivers.kes_stand_profile:load_kes_register_map",
        "fault_switches": "sim_hw.kes_faults:KesFaultSwitches",
        "emulator": "sim_hw.kes_emulator:KesEmulator",
        "simulate": "rig.kes_run:simulate_kes_command",
        "run": "rig.kes_run:run_kes_command",
        "envelope": "stands.kes.envelope:kes_envelope",
        "kpis": "rig.kes_review:kes_kpis",
        "report": "stands.kes.report:kes_report",
        "replay_kind": "stands.kes.replay:kes_replay_kind",
        "replay_stepped": "stands.kes.replay:kes_replay_stepped",
        "replay_wall": "stands.kes.replay:kes_replay_wall",
    },
    legacy_run_kinds=("kes",),
)
