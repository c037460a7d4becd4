# The KES stand: a flywheel characterisation stand for the bus-scale rotor of
# seed 000 (Table 1).  A servo drive charges the rotor through a gear, a
# mechanical brake discharges it, a vacuum pump with a bleed valve holds the
# housing pressure.  Units are in the key names; stands/kes/params.py
# converts to SI.  "paper" = seed 000 Table 1; "chosen" = the paper says
# nothing: the value is ours, with the reason beside it.
# Gear ratio i = omega_in / omega_out as on the A7V stand: i_drive = omega_motor / omega_rotor.
stand: kes                              # chosen: the stand's name, cyclograms say "stand: kes"
description: Flywheel characterisation stand, bus KES rotor (seed 000 Table 1), servo drive, brake, vacuum housing  # chosen

rotor:
  inertia_kgm2: 10.11                   # paper, J_KES (Table 1)
  max_speed_rpm: 8000                   # paper, n_KES,max: 1/2 J w^2 = 3.548 MJ at 837.76 rad/s
  overspeed_trip_rpm: 8400              # chosen: 105 % of n_max, the usual margin of an overspeed trip

losses:
  # M_loss(w, p) = (a + b w + (c_vac + c_gas p / p_ref) w^2) * min(1, w / w_eps)   [N·m]
  # At p = p_ref = 100 Pa this is the bus model's a + b w + c w^2
  # (config/vehicles/city_bus.yaml, models/kes_efficiency.py) with c = c_vac + c_gas.
  constant_Nm: 0.3                      # chosen: a of the bus config (bearings + seals), 251 W at 8000 rpm
  viscous_Nms: 5.968e-4                 # chosen: b of the bus config, 0.50 N·m / 419 W at 8000 rpm
  # chosen: c_vac + c_gas = 1.4105e-6, the bus's c at 100 Pa.  The split:
  # in hard vacuum the residual drag (eddy currents, residual gas at the
  # ultimate pressure, seal friction growing with w^2) is 29 % of the 100 Pa
  # windage: 0.29 N·m / 241 W at 8000 rpm; the gas part is 0.70 N·m / 588 W per 100 Pa.
  windage_vacuum_Nms2: 0.4105e-6
  windage_gas_Nms2: 1.0e-6              # chosen: see above; drag proportional to gas density
  reference_pressure_Pa: 100            # chosen: the housing pressure the bus coefficients are read at
  # chosen: drag proportional to density holds in the molecular/transition
  # regime, up to a few kPa in a housing gap of millimetres.  At 5 kPa the law
  # gives 35 N·m / 30 kW at 8000 rpm; above this pressure the numbers are an
  # extrapolation (flagged in the log as kes/loss_law_extrapolated).
  validity_max_pressure_Pa: 5000

drive:
  # chosen: i_drive = omega_motor / omega_rotor = 0.5, the gear steps the speed
  # up: motor at 4000 rpm with the rotor at 8000 rpm (a 4000 rpm servo motor).
  gear_ratio: 0.5
  # chosen: 200 N·m on the rotor shaft (412 N·m at the motor with the gear):
  # 0 -> 375 rad/s (3581 rpm, the corner speed) in 19 s, then power-limited;
  # 0 -> 8000 rpm in 57 s without losses.
  max_torque_Nm: 200
  max_power_kW: 75                      # chosen: a 75 kW servo drive (base speed 1790 rpm at the motor)
  torque_time_constant_ms: 5.0          # chosen: current loop + gear backlash of a servo drive
  gear_efficiency: 0.97                 # chosen: single-stage helical gear, either direction of power

brake:
  # chosen: a caliper disc brake; 400 N·m stops the rotor from 477 rpm in
  # 1.1 s.  The supervisor keeps M_b w within rated_power_kW, so from
  # 8000 rpm the brake may apply 23.9 N·m only.
  max_torque_Nm: 400
  rated_power_kW: 20                    # chosen: continuous rating of the disc (stop from 8000 rpm: 177 s)
  rated_energy_per_stop_MJ: 4.0         # chosen: more than a full rotor (3.548 MJ), one stop from n_max
  torque_time_constant_ms: 50.0         # chosen: electro-hydraulic caliper, pressure build-up

vacuum:
  # chosen: proportional pump/bleed control, first order towards the
  # setpoint: 101325 -> 100 Pa in ln(1013) * 60 s = 7 min
  pump_down_time_constant_s: 60.0
  vent_time_constant_s: 10.0            # chosen: bleed valve, fast venting for tests at higher pressure
  ultimate_pressure_Pa: 5.0             # chosen: a two-stage rotary-vane pump
  atmospheric_pressure_Pa: 101325       # chosen: standard atmosphere
  # chosen: rate of rise of the closed housing (36 Pa per hour); with the
  # pump running the proportional control holds p_set + leak * 60 s = +0.6 Pa
  leak_rate_Pa_s: 0.01
  fault_vent_time_constant_s: 5.0       # chosen: vacuum-loss fault, a broken window or seal vents in ~15 s
  # chosen: runs start pumped down to the reference pressure (a pump-down
  # from atmosphere takes 7 min, too long for the demo and CI)
  initial_pressure_Pa: 100

bearings:
  de:                                   # drive-end bearing
    heat_capacity_J_K: 6000             # chosen: bearing, housing and oil, ~13 kg of steel
    thermal_resistance_K_W: 0.1         # chosen: oil-cooled housing; R C = 600 s = 10 min
  nde:                                  # non-drive-end bearing
    heat_capacity_J_K: 6000             # chosen: as the DE bearing
    thermal_resistance_K_W: 0.1         # chosen: as the DE bearing
  # chosen: the bearing loss (a + b w) w is shared equally by DE and NDE
  # (670 W at 8000 rpm: +33.5 K each, 326.7 K steady state)
  de_loss_share: 0.5
  ambient_temperature_K: 293.15         # chosen: 20 degC lab
  alarm_temperature_K: 353.15           # chosen: 80 degC, usual alarm of rolling bearings
  trip_temperature_K: 373.15            # chosen: 100 degC, above that the lubricant degrades

vibration:
  # v = v0 + k_unb (w / w_max)^2, rms velocity (ISO 10816 style)
  base_mm_s: 0.5                        # chosen: background of the stand at rest
  unbalance_mm_s: 2.0                   # chosen: a balanced rotor, 2.5 mm/s at 8000 rpm (zone B)
  alarm_mm_s: 4.5                       # chosen: ISO 10816-3 zone B/C boundary
  trip_mm_s: 7.1                        # chosen: ISO 10816-3 zone C/D boundary

sensors:                                # noise = standard deviation; used by the emulator
  speed_noise_rpm: 0.5                  # chosen: incremental encoder, differentiated at 1 kHz
  speed_resolution_rpm: 0.1             # chosen: 4096-line encoder
  torque_noise_Nm: 0.2                  # chosen: 0.05 % of a 500 N·m transducer
  torque_resolution_Nm: 0.01            # chosen: 16-bit readout
  pressure_noise_Pa: 1.0                # chosen: Pirani gauge near 100 Pa
  pressure_resolution_Pa: 0.1           # chosen: gauge controller display resolution
  temperature_noise_K: 0.05             # chosen: Pt100, 4-wire
  temperature_resolution_K: 0.1         # chosen: Pt100 transmitter
  vibration_noise_mm_s: 0.05            # chosen: velocity sensor, rms over 1 s
  vibration_resolution_mm_s: 0.01       # chosen: transmitter resolution

numerics:
  # chosen: RK4 substeps per 1 ms tick.  The rotor, pressure and bearing
  # equations have time constants of 19 s and more; the actuator lags are
  # integrated exactly.  Substeps only sharpen the power-limit corner and the
  # instant the rotor comes to rest.  See stands/kes/model_kernels.py.
  substeps_per_tick: 4
  loss_ramp_speed_rad_s: 1.0            # chosen: w_eps of models/kes_efficiency.py, keeps a stopped rotor at rest
