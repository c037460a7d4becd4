# =============================================================================
#  A7V/ZM44 + KES1/KES2 test stand -- Modbus TCP register map (slow signals)
# =============================================================================
#
#  Scope.  The slow signals of the stand: the EM drive (frequency converter),
#  the valve / IO module (relief valve 13, directional valves PX10 (9) and
#  PX06 (8), e-stop and guard inputs) and the temperature module.  The fast
#  signals (speeds, pressures, displacement, heartbeat) are on CAN
#  (config/can/a7v_zm44_kes.dbc).  drivers/ (the controller) and sim_hw/ (the
#  emulator) both read this file; it is the contract, nothing is hard-coded.
#
#  Physical layer.  One Modbus TCP / RTU gateway; each module is an RS-485
#  node behind it, addressed by its unit id (the MBAP "unit identifier").
#  The emulator serves all three unit ids on one TCP port.
#
#  Addressing convention.  `address` is the PROTOCOL (PDU) address, 0-based,
#  exactly what goes on the wire.  Supplier manuals usually print the 1-based
#  Modicon reference instead; it is given in `ref` and checked by the loader:
#
#      table            function codes        ref = prefix + address + 1
#      coil             01 read, 05/15 write  0xxxx   (coil 0     -> 00001)
#      discrete_input   02 read               1xxxx   (input 0    -> 10001)
#      input            04 read               3xxxx   (register 0 -> 30001)
#      holding          03 read, 06/16 write  4xxxx   (register 0 -> 40001)
#
#  mbpoll counts references from 1 too: `mbpoll -t 4 -r 1` reads holding
#  address 0 (pass -0 for 0-based).  pymodbus, like the wire, is 0-based.
#
#  Data types.  bool (one coil / discrete input; 1 = true), uint16, int16
#  (one register), float32 (IEEE 754 single in TWO consecutive registers).
#  Bytes inside a register are big-endian (Modbus standard).  Word order of
#  float32 is BIG-ENDIAN ("ABCD"): the register at `address` holds the high
#  word (sign, exponent, top of mantissa), `address + 1` the low word.
#  (mbpoll: add -B, its default is little-endian words.)
#
#  Scaling.  engineering value = raw * scale + offset, in `unit`; the program
#  converts to SI (drivers/signals.py units).  `range` is in engineering
#  units: a master must not write outside it (the device answers exception
#  03 ILLEGAL DATA VALUE), a sensor saturates at it.
#
#  Access.  r = read only; rw = read and write.  A write to anything that is
#  not rw is answered with exception 02 ILLEGAL DATA ADDRESS; function codes
#  other than 01..06, 15, 16 (and 43 device identification) with 01 ILLEGAL
#  FUNCTION (the emulator also serves 23, read/write multiple holding
#  registers, a write and its read back in one request; the controller does
#  not use it); an unknown unit id with 0B GATEWAY TARGET FAILED TO RESPOND.
#  A write must cover whole values: half of a float32 is refused (02).
#
#  Polling.  The master polls every register at its device's poll_period_s
#  (or the register's own).  The drive and the valve module are polled every
#  50 ms (chosen: the RS-485 segment behind the gateway carries each request
#  and answer in turn -- at 115200 baud one read of a few registers takes
#  about 3 ms with the turnaround, so the four reads of the two devices and
#  the readbacks fill 15-20 ms, too close to a 20 ms cycle; the stepped
#  stand models the same 50 ms, sim_hw/stepped_stand.py MODBUS_PERIOD_S).  Commands (rw) are read back every 0.1 s (chosen:
#  the readback confirms that the device holds what was written -- the EM
#  drive ramps over seconds, a valve switches in tens of ms -- so 10 Hz is
#  ample; at the devices' 50 Hz the readbacks were 3 of the 7 requests of a
#  20 ms poll, ~150 of ~360 round trips per second).
# =============================================================================

document: A7V/ZM44 + KES stand, slow I/O over Modbus TCP
revision: "1.0"

conventions:
  addressing: zero_based         # `address` = protocol address; `ref` = 1-based reference
  word_order: big                # float32: high word first (ABCD)

transport:                       # where the gateway is; kept apart from the device maps
  host: 127.0.0.1                # the emulator binds exactly this address (never 0.0.0.0)
  port: 5020                     # 502 needs root; the lab gateway is configured to 5020 too
  timeout_s: 0.5                 # connect and per-request response timeout (host stalls reach 0.2 s)
  reconnect_min_s: 0.05          # back-off after a lost connection, doubling ...
  reconnect_max_s: 2.0           # ... up to this

devices:

  # ---------------------------------------------------------------------------
  em_drive:
    unit_id: 1
    description: frequency converter of the 3 kW induction motor EM (Table 3)
    poll_period_s: 0.05
    registers:
      - signal: em/enable
        table: coil
        address: 0
        ref: "00001"
        type: bool
        unit: "-"
        access: rw
        poll_period_s: 0.1        # a readback (see "Polling" above)
        range: [0, 1]
        description: run enable; 0 = coast to stop (the drive ramps down on its own)

      - signal: em/speed_setpoint
        table: holding
        address: 0
        ref: "40001"
        type: float32
        unit: rpm
        access: rw
        poll_period_s: 0.1        # a readback (see "Polling" above)
        range: [0, 3000]
        description: speed setpoint (40001 high word, 40002 low word)

      - signal: em/fault_code
        si_unit: "-"
        table: holding
        address: 10
        ref: "40011"
        type: uint16
        unit: "-"
        access: r
        range: [0, 65535]
        description: active fault code of the drive, 0 = no fault (read only)

      - signal: em/drive_speed
        si_unit: rad/s
        table: input
        address: 0
        ref: "30001"
        type: float32
        unit: rpm
        access: r
        range: [-3600, 3600]
        description: >-
          the drive's own (slip-compensated) speed estimate, 30001 high word;
          not the encoder speed em/speed, which is on CAN

      - signal: em/current
        si_unit: A
        table: input
        address: 2
        ref: "30003"
        type: uint16
        unit: A
        scale: 0.01
        access: r
        range: [0, 100]
        description: motor current, RMS, 0.01 A per count

  # ---------------------------------------------------------------------------
  valve_io:
    unit_id: 2
    description: valve and safety I/O module (relief valve 13, PX10 (9), PX06 (8), e-stop, guard)
    poll_period_s: 0.05
    registers:
      - signal: valve/px10_reverse
        table: coil
        address: 1
        ref: "00002"
        type: bool
        unit: "-"
        access: rw
        poll_period_s: 0.1        # a readback (see "Polling" above)
        range: [0, 1]
        description: directional valve PX10 (9) reversed, regime B (1)

      - signal: valve/px06
        table: coil
        address: 2
        ref: "00003"
        type: bool
        unit: "-"
        access: rw
        poll_period_s: 0.1        # a readback (see "Polling" above)
        range: [0, 1]
        description: directional valve PX06 (8) energised (1) = control valve 7 in its regime-B connection

      # relief valve 13 is commanded on CAN (RIG_Command, 1 kHz: one owner per
      # command); the module reports what it applies
      - signal: valve/relief_active_fb
        si_unit: "-"
        table: discrete_input
        address: 2
        ref: "10003"
        type: bool
        unit: "-"
        access: r
        range: [0, 1]
        description: relief valve 13 solenoid energised (1) = set, (0) = fully open / vented

      - signal: valve/relief_setpoint_fb
        si_unit: Pa
        table: input
        address: 0
        ref: "30001"
        type: uint16
        unit: bar
        scale: 0.01
        access: r
        range: [0, 100]
        description: relief valve 13 cracking pressure the proportional pilot applies, 0.01 bar per count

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

      - signal: io/guard_closed
        si_unit: "-"
        table: discrete_input
        address: 1
        ref: "10002"
        type: bool
        unit: "-"
        access: r
        range: [0, 1]
        description: flywheel guard closed and locked (1)

  # ---------------------------------------------------------------------------
  temperatures:
    unit_id: 3
    description: temperature module (Pt100 inputs)
    poll_period_s: 0.5
    registers:
      - signal: oil/tank_temperature
        si_unit: K
        table: input
        address: 0
        ref: "30001"
        type: int16
        unit: degC
        scale: 0.1
        access: r
        range: [-40, 150]
        description: oil temperature in the tank, 0.1 degC per count, signed (oil/temperature on CAN is the pump inlet's)

      - signal: em/winding_temperature
        si_unit: K
        table: input
        address: 1
        ref: "30002"
        type: int16
        unit: degC
        scale: 0.1
        access: r
        range: [-40, 200]
        description: EM stator winding temperature (embedded Pt100), 0.1 degC per count, signed
