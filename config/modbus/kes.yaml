# =============================================================================
#  KES flywheel characterisation stand -- Modbus TCP register map (slow signals)
# =============================================================================
#
#  Scope.  The slow signals of the KES stand (config/stands/kes.yaml): the
#  servo drive (enable, fault code, current), the vacuum system (pressure
#  setpoint, pump) and the safety I/O (containment interlock, e-stop).  The
#  fast signals (speeds, torques, powers, housing pressure, vibration, bearing
#  temperatures, the drive and brake torque commands, heartbeat, status) are on
#  CAN (config/can/kes.dbc).  drivers/ (the controller) and sim_hw/ (the KES
#  emulator) both read this file; it is the contract, nothing is hard-coded.
#
#  Conventions as in config/modbus/a7v_zm44_kes.yaml (the schema is the same,
#  drivers/modbus_map.py): `address` is the 0-based PROTOCOL address, `ref` the
#  1-based Modicon reference (coil 0 -> 00001, discrete input 0 -> 10001,
#  input register 0 -> 30001, holding register 0 -> 40001); float32 in two
#  registers, big-endian word order (ABCD); engineering value = raw * scale +
#  offset in `unit`; `range` in engineering units (a master must not write
#  outside it: exception 03); r = read only, rw = read and write (commands,
#  read back at the poll rate).  Signals that are not in drivers/signals.py's
#  A7V table carry their `si_unit` (drivers/signals.py KES_STAND_SIGNALS has
#  the same units).
# =============================================================================

document: KES flywheel characterisation stand, slow I/O over Modbus TCP
revision: "1.0"

conventions:
  addressing: zero_based
  word_order: big

transport:
  host: 127.0.0.1                # the emulator binds exactly this address (never 0.0.0.0)
  port: 5021                     # the A7V stand's gateway is on 5020: both emulators can run side by side
  timeout_s: 0.5
  reconnect_min_s: 0.05
  reconnect_max_s: 2.0

devices:

  # ---------------------------------------------------------------------------
  servo_drive:
    unit_id: 1
    description: servo drive charging the rotor through the gear (75 kW, config drive.*)
    poll_period_s: 0.02
    registers:
      - signal: drive/enable
        si_unit: "-"
        table: coil
        address: 0
        ref: "00001"
        type: bool
        unit: "-"
        access: rw
        range: [0, 1]
        description: run enable, like em/enable on the A7V stand; 0 = torque off at once, the rotor coasts

      - signal: drive/fault_code
        si_unit: "-"
        table: holding
        address: 10
        ref: "40011"
        type: uint16
        unit: "-"
        access: r
        range: [0, 65535]
        description: active fault code of the drive, 0 = no fault (read only)

      - signal: drive/current
        si_unit: A
        table: input
        address: 0
        ref: "30001"
        type: uint16
        unit: A
        scale: 0.01
        access: r
        range: [0, 600]
        description: motor current, RMS, 0.01 A per count (the emulator's is an estimate from the drive power)

  # ---------------------------------------------------------------------------
  vacuum:
    unit_id: 2
    description: vacuum pump and bleed valve controller of the rotor housing
    poll_period_s: 0.1
    registers:
      - signal: vacuum/pressure_setpoint
        si_unit: Pa
        table: holding
        address: 0
        ref: "40001"
        type: float32
        unit: Pa
        access: rw
        range: [0, 110000]
        initial: 100.0
        description: housing pressure setpoint, absolute (40001 high word, 40002 low word)

      - signal: vacuum/pump_on
        si_unit: "-"
        table: discrete_input
        address: 0
        ref: "10001"
        type: bool
        unit: "-"
        access: r
        range: [0, 1]
        description: vacuum pump running (1); off (0) when the setpoint is at or above atmospheric pressure

  # ---------------------------------------------------------------------------
  safety_io:
    unit_id: 3
    description: safety I/O module (containment interlock, e-stop)
    poll_period_s: 0.02
    registers:
      - signal: io/estop
        si_unit: "-"
        table: discrete_input
        address: 0
        ref: "10001"
        type: bool
        unit: "-"
        access: r
        range: [0, 1]
        description: e-stop pressed (1); the module inverts the NC contact chain

      - signal: kes/containment_closed
        si_unit: "-"
        table: discrete_input
        address: 1
        ref: "10002"
        type: bool
        unit: "-"
        access: r
        range: [0, 1]
        initial: 1.0
        description: containment (burst shield) closed and locked (1); opening it puts the stand in its safe state
