# configs/tune/impact_cpu.yaml with four times the worlds: 12 iterations on 32 fresh flat worlds
# of 6 s, validated on 256 held-out worlds of 6 s, for a tighter interval on two CPU cores
# (on one CPU: about 9 minutes of tuning and 1.5 of random search).  The loss is the
# mean over the worst 1/8 of each iteration's worlds (tail_fraction, CVaR), the surrogate that
# lowered the p95 most of the three tried, on 1024 fresh worlds (benchmarks/RESULTS.md).
#
#   bhr6p tune configs/tune/impact_cpu_256.yaml
parameters:
  holding.z.k1: {}
  holding.z.d1: {}
  compliance.z.k1: {low: 5.0e+6, high: 2.0e+8}
  compliance.z.d1: {}
terrain: flat
speed_kmh: 4.09
iterations: 12
train: {worlds: 32, seconds: 6.0, seed: 100}
heldout: {worlds: 256, seconds: 6.0, seed: 9000}
heldout_every: 6
gradient: {mode: forward, window_steps: 0, world_clip: 3.0}
optimizer: {name: adam, learning_rate: 0.1, clip_norm: 1.0, schedule: cosine}
# No centre-of-pressure margin term: with it (weight 2) the gradient softened the Holding spring,
# against the direction random search found; without it the gradient stiffens both springs as
# the searches do (benchmarks/RESULTS.md has the held-out results).  The fall margin stays.
loss: {impact_weight: 1.0, fall_weight: 20.0, zmp_margin_weight: 0.0, tail_fraction: 0.125}
objective: {impact_p95_weight: 1.0, fall_rate_weight: 10.0}
random_search: {enabled: true}
cmaes: {enabled: false, population: 8, sigma: 1.0}
out: results/tune/impact_cpu_256
