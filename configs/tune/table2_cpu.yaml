# configs/tune/table2.yaml sized for two CPU cores (under 15 minutes): the same 21 parameters,
# Table II's course and the `realistic` robots, forward-mode gradients and loss; 4 iterations on
# 4 fresh worlds of 3 s (the stand and the course's first segment), held-out scores on 4 worlds
# of the same length, so that the held-out evaluation, the random search (4 candidates x 4
# worlds) and CMA-ES (4 generations of 4 candidates x 1 world) share one compiled program.  It
# shows the method end to end; the numbers to trust come from the GPU file and
# benchmarks/confirm_tuning.py.
#
#   bhr6p tune configs/tune/table2_cpu.yaml
parameters:
  # the paper's DSD springs and dampers (Holding on the swing leg, Compliance on the support leg)
  holding.z.k1: {}
  holding.pitch.k1: {}
  compliance.z.k1: {low: 5.0e+6, high: 2.0e+8}
  compliance.z.d1: {}
  compliance.pitch.k1: {}
  compliance.pitch.d1: {}
  compliance.roll.k1: {}
  # Compliance's LQR control weights (only q / r sets a gain: a larger r, a softer admittance)
  compliance.z.r: {}
  compliance.pitch.r: {}
  compliance.roll.r: {}
  # the Vertical Step Adjustment's first spring and damper
  vsa.kp1: {}
  vsa.kd1: {}
  # the ZMP Balance controller's preview time constant, pitch and roll
  balance.pitch.t_s: {}
  balance.roll.t_s: {}
  # the fuzzy transition's middle breakpoints (foot height, load)
  fuzzy.h_breakpoints[2]: {}
  fuzzy.f_breakpoints[2]: {}
  # the walking stabilizer's gains, as multipliers of the configured ones
  stabilizer.dcm_gain_scale: {}
  stabilizer.force_difference_damping_scale: {}
  stabilizer.foot_damping_gain_scale: {}
  stabilizer.foot_damping_dead_band_scale: {}
  stabilizer.torque_filter_scale: {}
terrain: mixed
speed_kmh: 4.09
randomize: realistic
iterations: 4
train: {worlds: 4, seconds: 3.0, seed: 300}
heldout: {worlds: 4, seconds: 3.0, seed: 9300}
heldout_every: 4
gradient: {mode: forward, window_steps: 50, world_clip: 3.0}
optimizer: {name: adam, learning_rate: 0.1, clip_norm: 1.0, schedule: cosine}
loss: {impact_weight: 1.0, fall_weight: 20.0, zmp_margin_weight: 0.0, tail_fraction: 0.25}
objective: {impact_p95_weight: 1.0, fall_rate_weight: 10.0}
random_search: {enabled: true}
cmaes: {enabled: true, population: 4, sigma: 1.0}
out: results/tune/table2_cpu
