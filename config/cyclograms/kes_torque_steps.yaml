# Charge and discharge of the bus-scale flywheel at constant torque steps across
# its speed range (seed 000, Eq. 6: J dw/dt = M - M_loss), at the stand's working
# vacuum: the data `rig characterise kes` identifies the inertia from and that
# checks eta_KES(w, M) at the torques the bus applies (its PF gives the rotor up
# to ~350 N·m; the stand's drive 200 N·m and 75 kW).  Torques on the rotor shaft,
# + accelerates it.
cyclogram: kes_torque_steps
stand: kes
description: >
  At the working vacuum (100 Pa): charge at 50, 100 and 150 N·m up to 3000, 6000 and 8000 rpm;
  discharge at 150, 100 and 50 N·m down to 6000, 3000 and 1000 rpm; to rest.
initial:
  drive/enable: 0
  drive/torque_setpoint: 0
  brake/torque_setpoint: 0
  vacuum/pressure_setpoint: 100 Pa
steps:
  - "Set vacuum/pressure_setpoint to 100 Pa until kes/housing_pressure < 110 Pa for 1 s timeout 400 s"
  - "Set drive/enable to 1 for 0.5 s"
  - name: charge_50Nm
    text: "Set drive/torque_setpoint to 50 N·m until kes/speed > 3000 rpm timeout 200 s"
  - name: charge_100Nm
    text: "Set drive/torque_setpoint to 100 N·m until kes/speed > 6000 rpm timeout 200 s"
  - name: charge_150Nm
    text: "Set drive/torque_setpoint to 150 N·m until kes/speed > 8000 rpm timeout 200 s"
  - name: hold_8000rpm
    text: "Set drive/torque_setpoint to 0 N·m for 10 s"
  - name: discharge_150Nm
    text: "Set drive/torque_setpoint to -150 N·m until kes/speed < 6000 rpm timeout 200 s"
  - name: discharge_100Nm
    text: "Set drive/torque_setpoint to -100 N·m until kes/speed < 3000 rpm timeout 200 s"
  - name: discharge_50Nm
    text: "Set drive/torque_setpoint to -50 N·m until kes/speed < 1000 rpm timeout 200 s"
  - name: to_rest
    text: "Set drive/torque_setpoint to -50 N·m until kes/speed < 5 rpm timeout 200 s"
  - "Set drive/torque_setpoint to 0 N·m, drive/enable to 0, vacuum/pressure_setpoint to 100 Pa for 1 s"
