# Free spin-downs of the bus-scale flywheel (seed 000, Table 1: J = 10.11 kg m^2,
# n_max = 8000 rpm) on the KES stand, at three housing pressures and from three
# speeds each: the data `rig characterise kes` fits the bearing and windage
# losses to (Eq. 6, Fig. 3).  Between the spin-downs the drive brings the rotor
# to the next speed (charging at its torque and power limit, or regenerating).
# A spin-down is a minute long, not down to rest: at 100 Pa the rotor loses
# only ~0.18 rad/s^2 at 8000 rpm and would coast for hours; a minute gives a
# speed change well above the speed sensor's noise, and the fit works on the
# integral of the loss over windows (stands/kes/fit.py), not on derivatives.
cyclogram: kes_spin_down
stand: kes
description: >
  At the working vacuum of 100 Pa, then at 500 and 2000 Pa: spin up to 8000 rpm, coast 60 s;
  regenerate to 5000 rpm, coast 60 s; to 2000 rpm, coast 60 s. Then the drive
  brings the rotor to rest.
initial:
  drive/enable: 0
  drive/torque_setpoint: 0
  brake/torque_setpoint: 0
  vacuum/pressure_setpoint: 100 Pa
steps:
  - "Set vacuum/pressure_setpoint to 100 Pa until kes/housing_pressure < 110 Pa for 1 s timeout 400 s"
  - "Set drive/enable to 1 for 0.5 s"
  # ---- 100 Pa (the stand's working vacuum: the bus KES's losses of config/vehicles/city_bus.yaml)
  - name: spin_up_100Pa
    text: "Set drive/torque_setpoint to 200 N·m until kes/speed > 8000 rpm timeout 200 s"
  - name: coast_8000rpm_100Pa
    text: "Set drive/torque_setpoint to 0 N·m for 60 s"
  - name: down_to_5000rpm_100Pa
    text: "Set drive/torque_setpoint to -200 N·m until kes/speed < 5000 rpm timeout 200 s"
  - name: coast_5000rpm_100Pa
    text: "Set drive/torque_setpoint to 0 N·m for 60 s"
  - name: down_to_2000rpm_100Pa
    text: "Set drive/torque_setpoint to -200 N·m until kes/speed < 2000 rpm timeout 200 s"
  - name: coast_2000rpm_100Pa
    text: "Set drive/torque_setpoint to 0 N·m for 60 s"
  # ---- 500 Pa (bled up in ~10 s)
  - name: bleed_to_500Pa
    text: "Set vacuum/pressure_setpoint to 500 Pa until kes/housing_pressure > 490 Pa for 1 s timeout 120 s"
  - name: spin_up_500Pa
    text: "Set drive/torque_setpoint to 200 N·m until kes/speed > 8000 rpm timeout 200 s"
  - name: coast_8000rpm_500Pa
    text: "Set drive/torque_setpoint to 0 N·m for 60 s"
  - name: down_to_5000rpm_500Pa
    text: "Set drive/torque_setpoint to -200 N·m until kes/speed < 5000 rpm timeout 200 s"
  - name: coast_5000rpm_500Pa
    text: "Set drive/torque_setpoint to 0 N·m for 60 s"
  - name: down_to_2000rpm_500Pa
    text: "Set drive/torque_setpoint to -200 N·m until kes/speed < 2000 rpm timeout 200 s"
  - name: coast_2000rpm_500Pa
    text: "Set drive/torque_setpoint to 0 N·m for 60 s"
  # ---- 2000 Pa
  - name: bleed_to_2000Pa
    text: "Set vacuum/pressure_setpoint to 2000 Pa until kes/housing_pressure > 1980 Pa for 1 s timeout 120 s"
  - name: spin_up_2000Pa
    text: "Set drive/torque_setpoint to 200 N·m until kes/speed > 8000 rpm timeout 200 s"
  - name: coast_8000rpm_2000Pa
    text: "Set drive/torque_setpoint to 0 N·m for 60 s"
  - name: down_to_5000rpm_2000Pa
    text: "Set drive/torque_setpoint to -200 N·m until kes/speed < 5000 rpm timeout 200 s"
  - name: coast_5000rpm_2000Pa
    text: "Set drive/torque_setpoint to 0 N·m for 60 s"
  - name: down_to_2000rpm_2000Pa
    text: "Set drive/torque_setpoint to -200 N·m until kes/speed < 2000 rpm timeout 200 s"
  - name: coast_2000rpm_2000Pa
    text: "Set drive/torque_setpoint to 0 N·m for 60 s"
  # ---- to rest
  - name: to_rest
    text: "Set drive/torque_setpoint to -100 N·m until kes/speed < 5 rpm timeout 200 s"
  - "Set drive/torque_setpoint to 0 N·m, drive/enable to 0, vacuum/pressure_setpoint to 100 Pa for 1 s"
