# The A7V/ZM44 + KES1/KES2 laboratory stand of seed 000 (Section 4, Table 3,
# Appendix A, Tables A1/A2).  Units are in the key names; the program converts
# to SI.  "paper" = taken from the paper; "chosen" = the paper marks the value
# as varied or leaves it unstated: the value is ours, with the reason beside it.
# Gear ratios i = omega_in / omega_out.
stand: a7v_zm44_kes
description: EM + A7V28LV variable pump, ZM44 gear motor, flywheels KES1 (on the ZM44) and KES2 (V-belt on the EM shaft)

em:
  nominal_power_kW: 3.0          # paper, Table 3
  rated_speed_rad_s: 150.0       # paper, Table 3 nameplate (the torque polynomial uses omega_N of Table A2)
  nominal_torque_Nm: 19.62       # paper, M_N (Table A2); M_N * omega_N = 3.0 kW
  nominal_speed_rad_s: 152.886   # paper, omega_N (Table A2)
  poly_mu: 2.0                   # paper, A22: mu + b - c = 1, so M(omega_N) = M_N
  poly_b: 2.29666296             # paper
  poly_c: 3.29666296             # paper; torque-free speed 1.0962 omega_N = 167.6 rad/s
  shaft_inertia_kgm2: 0.145      # paper, J_EM^Sigma = EM rotor + A7V + J_KES2 / i_iKES^2 (1.2 / 9 = 0.133)
  # chosen: assumption (e) neglects EM losses, but the experiment decelerates
  # KES2 "with the EM switched off", which needs a drag.  Bearings, V-belt and
  # KES2 windage, lumped on the EM shaft: 0.5 N·m + 0.006 N·m·s * omega
  # (1.5 N·m, 250 W at 167 rad/s: 8 % of P_nom); spin-down 167 -> 0 rad/s in ~27 s.
  coulomb_friction_Nm: 0.5
  viscous_friction_Nms: 0.006

a7v:
  displacement_max_cm3: 29.0     # paper, V_p (Table 3; A7V28: 28.1 cm^3 nominal)
  k_min: 0.2                     # paper, the piston maps onto k_hat 0.2 .. 1.0
  k_max: 1.0
  max_speed_rpm: 3000            # paper, n_p,max
  # chosen (assumption g: constant averages): an axial-piston unit at 25 bar,
  # far below its 350 bar rating, has good volumetric but poor mechanical
  # efficiency (friction torque is a large share of a small load torque).
  volumetric_efficiency: 0.96
  mechanical_efficiency: 0.90
  # chosen: a7v/displacement_setpoint is a stroke limiter (an adjustable upper
  # stop of the piston) that moves at this rate: 0.8 of k_hat in 0.4 s
  stroke_limiter_rate_per_s: 2.0

zm44:
  displacement_cm3: 20.0         # paper, V_M
  max_speed_rpm: 3000            # paper, n_M,max
  volumetric_efficiency: 0.93    # chosen: external gear motor at low pressure
  mechanical_efficiency: 0.85    # chosen
  # chosen: laminar cross-port leakage, Q_L = C_L p_A: 3.8e-5 m^3/s (2.2 L/min)
  # at 25 bar.  Besides eta_V it damps the EM-shaft/pressure oscillation
  # (the hydraulic spring E/V * D_P^2 on J_EM, ~1.5 Hz): without it regime B
  # relaxes in bursts instead of holding its constant pressure.
  leakage_m3_s_Pa: 1.5e-11

kes1:
  inertia_kgm2: 1.2              # paper, J_KES1 (Table 3)
  shaft_inertia_kgm2: 1.205      # paper, J_KES1^Sigma (Table A2): rotor + ZM44
  coulomb_friction_Nm: 0.2       # chosen: rolling bearings of a 1.2 kg·m² rotor; assumption (e) neglects KES1
                                 # losses; with 0.5 bar in the vented circuit KES1 only creeps (0.08 rad/s)
  viscous_friction_Nms: 0.0
  max_speed_rpm: 3000            # the ZM44 limits KES1 (i_iGM = 1)

kes2:
  inertia_kgm2: 1.2              # paper, J_KES2
  max_speed_rpm: 1000            # chosen: EM shaft at 3000 rpm through the 3:1 V-belt

gears:
  i_em: 1.0                      # paper, i_iEM
  i_gm: 1.0                      # paper, i_iGM
  i_kes: 3.0                     # paper, i_iKES (KES2 turns at omega_EM / 3)

fluid:
  density_kg_m3: 880             # paper, rho
  bulk_modulus_Pa: 1.4e9         # paper, E
  kinematic_viscosity_m2_s: 3.0e-5   # paper, nu
  temperature_K: 313.15          # chosen: 40 degC, no thermal model yet
  cavitation_pressure_bar: -0.9  # chosen: the control chamber cannot pull below ~0.1 bar absolute

circuit:
  volume_m3: 2.136e-3            # paper, V^P (volume of the HST contour)
  makeup_flow_coefficient: 0.6   # chosen: anti-cavitation check valve from the tank (open circuit)
  makeup_area_mm2: 200.0         # chosen: a 16 mm check valve; KES1 can suck the full ZM44 flow at -0.15 bar

relief_valve:
  # A19, Q = c_vl (p_A - p_A^max): chosen so that the full pump flow
  # (7.7e-4 m^3/s at k_hat = 1, 167 rad/s) passes with 2 bar override.
  # (Table A2 gives c_vl in "kg/m^4"; for Q = c_vl dp the unit is m^3/(s·Pa).)
  flow_gain_m3_s_Pa: 3.85e-9
  # "fully open" (vented) state before each regime: full flow at 0.5 bar
  vented_flow_gain_m3_s_Pa: 1.54e-8
  setpoint_max_bar: 100          # paper: p_A^max in {50, 85, 100}; printed "MPa", meant bar

control_valve:                   # valve 7 with spool 16
  mass_kg: 0.0185                # paper, m_pl
  area_m2: 1.59e-5               # paper, S_I
  spring_rate_N_m: 85.0e3        # paper, c_2
  # chosen: b_pl from A4 (2 pi d l rho nu / delta) is ~2 kg/s for a 6 mm spool,
  # which leaves the 340 Hz spool mode almost undamped; restrictor 12 and the
  # flow forces damp it in reality.  40 kg/s gives zeta ~ 0.5.
  linear_damping_kg_s: 40.0
  # chosen: b'_pl = rho S_I^3 / (2 c_r^2 S_r^2) for a 0.5 mm restrictor 12 (the
  # printed A4 form S_r^2 S_I / G_r^2 does not have the unit kg/m).
  quadratic_damping_kg_m: 130.0
  end_left_mm: 0.0               # chosen: x_pl^0
  end_right_mm: 10.0             # paper: stroke x_pl,max = 10 mm
  spring_contact_mm: 1.0         # chosen: x_pl bar
  # chosen: null position x_pl^l sets the constant pressure of the control,
  # p_set = c_2 (x_l - x_bar) / S_I = 85e3 * 0.4676e-3 / 1.59e-5 = 25.0 bar
  # ("just around 25 bars", Section 5.2)
  null_position_mm: 1.4676
  flow_coefficient: 0.55         # paper, c_q = 0.48 .. 0.59
  max_flow_area_m2: 2.0e-5       # chosen: f; the metering area is f |x - x_l| / d (A13)
  port_diameter_mm: 6.0          # paper, d

restrictor:                      # restrictor 11, control chamber to tank
  flow_coefficient: 0.55         # paper, c_r
  area_m2: 1.5e-8                # chosen: f_r, a 0.14 mm orifice; 0.03 L/min at 16 bar

control_piston:                  # piston 15 in cylinder 10
  mass_kg: 0.32                  # paper, m_c
  area_pA_m2: 5.02e-5            # paper, S_II
  area_p0_m2: 25.4e-5            # paper, S'_II
  spring_rate_N_m: 3250          # paper, c_1
  spring_force_max_N: 364        # paper, F_sp1^max (at minimum displacement)
  # chosen: x_c^0, the spring's installed compression below F_max: the spring
  # pushes 169 N at minimum and 33 N at maximum displacement.  With x_c^0 = 0
  # (F = F_max at k_min) the control cannot lift off k_max below 11 bar
  # (p_0 <= p_A), and in regime B the circuit falls into a dead, friction-held
  # state at ~2.5 bar with k = 1 instead of the constant-pressure control the
  # paper reports; at 60 mm the control acts from 1.6 bar up.
  spring_offset_mm: 60.0
  stroke_mm: 42.0                # paper, h
  # chosen: A9 gives ~10 kg/s for plausible guides; that leaves the piston on
  # the p_0 column (hydraulic spring E S'^2 / V_0) almost undamped at ~600 Hz.
  damping_kg_s: 300.0
  chamber_volume_m3: 2.5e-5      # chosen: V_0, 10.7 cm^3 swept + 14 cm^3 of passages

impacts:
  restitution: 0.5               # chosen: k bar, steel on steel with oil film
  duration_s: 5.0e-5             # chosen: delta t (used for the reported peak force only)

numerics:
  # ROS2 substeps per 1 ms tick (250 µs, halved where the error estimate
  # asks for it) and Jacobian refresh (once per tick): against 32 substeps
  # with a fresh Jacobian each, regime A stays within 0.006 rad/s, 0.05 bar
  # and 0.003 of k_hat (tests/unit/models/test_integrator.py), and every step
  # of the experiment ends within 3 ms.  See models/stand_a7v_ros2.py.
  substeps_per_tick: 4
  jacobian_every_substeps: 4
  orifice_transition_bar: 0.1    # regularised orifice law below this pressure difference
  friction_speed_rad_s: 0.1      # Coulomb friction regularisation, x / sqrt(1 + x^2) with x = omega / this

limits:
  pressure_max_bar: 100
  em_speed_max_rpm: 3000
  kes1_speed_max_rpm: 3000
