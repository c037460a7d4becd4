"""The A7V28 / ZM44 + KES1/KES2 laboratory stand of seed 000 (Section 5, Fig. 7, Table 3)."""
from foundation.stand_registry import StandKind

STAND = StandKind(
    name="a7v_zm44_kes",
    description="induction motor EM, pump A7V28 with its constant-pressure control, motor ZM44, "
                "flywheels KES1/KES2, relief valve 13, valves PX06/PX10 (seed 000, Section 5)",
    config="config/stands/a7v_zm44_kes.yaml",
    dbc="config/can/a7v_zm44_kes.dbc",
    register_map="config/modbus/a7v_zm44_kes.yaml",
    cyclograms=("config/cyclograms/stand_regimes_ab.yaml", "config/cyclograms/stand_smoke.yaml",
                "config/cyclograms/stand_soak.yaml", "config/cyclograms/bus_hil_charge_and_brake.yaml"),
    parts={
        "load_config": "rig.simulate:load_stand",
        "signals": "drivers.signals:A7V_ZM44_KES_SIGNALS",
        "profile": "stands.a7v_zm44_kes.profile:A7V_PROFILE",
        "codec": "drivers.can_codec:CanCodec",
        "register_map": "drivers.modbus_map:load_register_map",
        "fault_switches": "sim_hw.faults:FaultSwitches",
        "emulator": "sim_hw.emulator:Emulator",
        "simulate": "rig.simulate:simulate_command",
        "run": "rig.a7v_run:run_a7v_command",
        "envelope": "stands.a7v_zm44_kes.envelope:a7v_envelope",
        "kpis": "stands.a7v_zm44_kes.kpis:a7v_kpis",
        "report": "stands.a7v_zm44_kes.report:a7v_report",
        "plot": "stands.a7v_zm44_kes.plot:plot_stand_run",
        "replay_kind": "stands.a7v_zm44_kes.replay:a7v_replay_kind",
        "replay_stepped": "stands.a7v_zm44_kes.replay:a7v_replay_stepped",
        "replay_wall": "stands.a7v_zm44_kes.replay:a7v_replay_wall",
        "inertias": "stands.a7v_zm44_kes.kpis:compare_inertias",
    },
    default_kind=True,        # files before the `stand:` key; its stand file's `stand:` is free text
)
