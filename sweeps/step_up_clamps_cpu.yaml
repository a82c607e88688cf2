# A screen for the blind 4 cm step up at 4.09 km/h (`configs/terrain/step_up.yaml`), sized for two
# CPU cores (about 4 minutes, one compile): 32 Sobol candidates over the vertical stiffness of the
# swing leg's Holding and the support leg's Compliance (the LQR weight on the deflection) and the
# height clamps of both and of the summed adjustment, each on the same 24 worlds for 6 s.  Its
# best, rounded, is `configs/step_up.yaml`.
#
#   bhr6p sweep sweeps/step_up_clamps_cpu.yaml
parameters:
  compliance.z.q[1]: {low: 2.5e+8, high: 2.5e+10, scale: log}
  holding.z.q[1]: {low: 5.0e+8, high: 5.0e+10, scale: log}
  holding.clamp_z_m: {low: 0.02, high: 0.07}
  compliance.clamp_z_m: {low: 0.02, high: 0.07}
  clamp.z_m: {low: 0.04, high: 0.1}
method: sobol
candidates: 32
worlds: 24
seconds: 6.0
seed: 11
terrain: step_up
speed_kmh: 4.09
controller: hierarchical
objective:
  impact_p95_weight: 1.0
  fall_rate_weight: 10.0
  max_fall_rate: 0.5
chunk_worlds: 256
out: results/sweep/step_up_clamps_cpu
