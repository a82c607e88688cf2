# Fewer falls and lower peaks on the paper's Table II course (`mixed`: 2-4 cm stairs up and
# down, 2.5-5 deg slopes with up to 2 deg of roll, edges skewed per world), with robots
# randomized as a built BHR-6P would be (`randomize: realistic`: servo and sensor delays, F/T
# and IMU errors, masses, friction).  The ideal robot falls on so few of these courses that no
# paired interval on 1024 worlds can lower the rate; the randomized one falls on a large share
# of them with the hand-set gains: that is where tuning has to pay (benchmarks/RESULTS.md).
#
# 21 parameters across the hierarchy and the stabilizer around it, on 8 s walks that cross
# about three of the course's segments.  Forward-mode gradients: reverse mode needs MJX's solver
# at one iteration, and that model's landings on these courses are several times harder than
# the shipped model's, so the tangents are paid for.  Windows of 50 control steps (0.2 s): through 8 s of contacts the
# untruncated derivative grows by orders of magnitude, and the windowed one's tuned set fell
# less often on fresh worlds (benchmarks/RESULTS.md, "Tuning on Table II's course", has both
# measurements).  The loss is the mean over the worst quarter of each iteration's worlds (a
# tail mean, CVaR) of the soft impact peak and the soft fall margin.  Random search and CMA-ES
# get the same primal physics steps.  Sized for one GPU (96 worlds, 21 tangents each, per
# iteration); on two CPU cores use configs/tune/table2_cpu.yaml.  The held-out worlds here only
# report; score the three results on fresh seeds with benchmarks/confirm_tuning.py.
#
#   bhr6p tune configs/tune/table2.yaml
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
iterations: 8
train: {worlds: 96, seconds: 8.0, seed: 300}
heldout: {worlds: 512, seconds: 8.0, seed: 9300}
heldout_every: 8
gradient: {mode: forward, window_steps: 50, world_clip: 3.0}
optimizer: {name: adam, learning_rate: 0.1, clip_norm: 1.0, schedule: cosine}
loss: {impact_weight: 1.0, fall_weight: 20.0, zmp_margin_weight: 0.0, tail_fraction: 0.25}
objective: {impact_p95_weight: 1.0, fall_rate_weight: 10.0}
random_search: {enabled: true}
cmaes: {enabled: true, population: 8, sigma: 1.0}
out: results/tune/table2
