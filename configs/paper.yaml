# The paper's parameters and the robot/gait settings of bhr6p_jax.
# Holding z uses the paper's DSD values (K1 = 2e6 N/m, D1 = 1500 N s/m, K2 = 20 N/m,
# D2 = 20000 N s/m; SI units); the other axes keep the paper's ratios (see `bhr6p params`).
# Every key is optional: the built-in defaults of a run are these values, the paper's
# walking speed of 4.09 km/h included.
run:
  seconds: 10.0
  batch: 8
  seed: 0
  controller: hierarchical
  terrain: flat
gait:
  speed_kmh: 4.09
  step_period_s: 0.4
  single_support_ratio: 0.8
  step_width_m: 0.15
  foot_lift_m: 0.05
  com_height_m: 0.7
  com_ahead_of_pelvis_m: 0.044
  pelvis_height_m: 0.78
  control_dt_s: 0.004
  preview_s: 1.6
  preview_q: 1.0
  preview_r: 1.0e-6
  stand_s: 0.6
  ramp_steps: 2
controller:
  holding.z.k1: 2.0e+6
  holding.z.d1: 1500
  holding.z.k2: 20
  holding.z.d2: 20000
  holding.z.q: [50, 5.0e+9, 1]
  holding.z.r: 1
  holding.pitch.k1: 20000
  holding.pitch.d1: 15
  holding.pitch.k2: 0.2
  holding.pitch.d2: 200
  holding.pitch.q: [1.0e+5, 5.0e+9, 1]
  holding.pitch.r: 1
  holding.roll.k1: 20000
  holding.roll.d1: 15
  holding.roll.k2: 0.2
  holding.roll.d2: 200
  holding.roll.q: [1.0e+5, 5.0e+9, 1]
  holding.roll.r: 1
  compliance.z.k1: 2.0e+7
  compliance.z.d1: 15000
  compliance.z.k2: 200
  compliance.z.d2: 2.0e+5
  compliance.z.q: [1.6, 2.500000e+09, 0.1]
  compliance.z.r: 1
  compliance.pitch.k1: 2.0e+5
  compliance.pitch.d1: 150
  compliance.pitch.k2: 2
  compliance.pitch.d2: 2000
  compliance.pitch.q: [75000, 2.500000e+10, 1]
  compliance.pitch.r: 1
  compliance.roll.k1: 2.0e+5
  compliance.roll.d1: 150
  compliance.roll.k2: 2
  compliance.roll.d2: 2000
  compliance.roll.q: [75000, 2.500000e+10, 1]
  compliance.roll.r: 1
  # Output clamps (m, rad) of the public BHR-6P walking code: 2 cm and 5 deg per controller,
  # 4 cm and 0.3 rad on the summed adjustment.
  holding.clamp_z_m: 0.02
  holding.clamp_angle_rad: 0.0872665
  compliance.clamp_z_m: 0.02
  compliance.clamp_angle_rad: 0.0872665
  vsa.kp1: 720
  vsa.kd1: 12
  vsa.kp2: 900
  vsa.kd2: 60
  vsa.m2: 1
  vsa.clamp_z_m: 0.02
  balance.pitch.l_m: 0.8
  balance.pitch.t_s: 0.1
  balance.pitch.q: [100, 30, 10]
  balance.pitch.r: 1
  balance.roll.l_m: 0.8
  balance.roll.t_s: 0.1
  balance.roll.q: [100, 30, 10]
  balance.roll.r: 1
  fuzzy.h_breakpoints: [0, 0.1, 0.3, 0.6, 1]
  fuzzy.f_breakpoints: [0, 0.15, 0.4, 0.7, 1]
  fuzzy.k_breakpoints: [0, 0.25, 0.5, 0.75, 1]
  clamp.z_m: 0.04
  clamp.angle_rad: 0.3
  # Not the paper's: multipliers of the walking stabilizer's gains (engine.stabilizer), which
  # only the hierarchical controller runs; 1 leaves the configured gains.
  stabilizer.dcm_gain_scale: 1
  stabilizer.force_difference_damping_scale: 1
  stabilizer.foot_damping_gain_scale: 1
  stabilizer.foot_damping_dead_band_scale: 1
  stabilizer.torque_filter_scale: 1
