# A first sweep that finishes in a few minutes on two CPU cores (one compile, eight chunks):
# 32 Sobol candidates over four DSD springs/dampers of the Holding and Compliance controllers,
# each on the same 4 flat worlds for 6 s at 4.09 km/h (4.6 s of steady walking after the stand
# and the ramp-up steps).  Ranges are narrower than BOUNDS, where very soft compliance diverges.
#
#   bhr6p sweep sweeps/quick.yaml
#   bhr6p rollout --config results/sweep/quick/best.yaml
parameters:
  holding.z.k1: {low: 5.0e+5, high: 8.0e+6, scale: log}
  holding.z.d1: {low: 500.0, high: 5000.0, scale: log}
  compliance.z.k1: {low: 1.0e+7, high: 8.0e+7, scale: log}
  compliance.pitch.k1: {low: 1.0e+5, high: 8.0e+5, scale: log}
method: sobol
candidates: 32
worlds: 4
seconds: 6.0
seed: 0
terrain: flat
speed_kmh: 4.09
controller: hierarchical
objective:
  impact_p95_weight: 1.0
  fall_rate_weight: 10.0
  max_fall_rate: 0.25
chunk_worlds: 16
out: results/sweep/quick
