# Lower the impact at touchdown on flat ground at 4.09 km/h without more falls: four DSD springs
# and dampers of Holding (swing leg) and Compliance (support leg), tuned by forward-mode
# gradients on 256 fresh worlds of 6 s per iteration (the stand and about 13 touchdowns, the
# horizon the held-out worlds are judged on), validated on 1024 held-out worlds of 6 s.  The
# equal-budget random search runs in chunks of the held-out size, so it reuses that program.
# world_clip: a few worlds' gradients over 6 s of contacts are tens of times the others' (one of
# 8 at 70x the median norm, measured on CPU); each is capped at 3x the median before the mean.
# Sized for a GPU (on one CPU it took 79 minutes: held-out p95 1.564 -> 1.479 body weights,
# benchmarks/RESULTS.md); on two CPU cores use configs/tune/quick.yaml.
#
#   bhr6p tune configs/tune/impact.yaml
parameters:
  holding.z.k1: {}
  holding.z.d1: {}
  compliance.z.k1: {low: 5.0e+6, high: 2.0e+8}
  compliance.z.d1: {}
terrain: flat
speed_kmh: 4.09
iterations: 12
train: {worlds: 256, seconds: 6.0, seed: 100}
heldout: {worlds: 1024, seconds: 6.0, seed: 9000}
heldout_every: 6
gradient: {mode: forward, window_steps: 0, world_clip: 3.0}
optimizer: {name: adam, learning_rate: 0.1, clip_norm: 1.0, schedule: cosine}
# No centre-of-pressure margin term: with it (weight 2) the gradient softened the Holding spring,
# against the direction random search found; without it the gradient stiffens both springs as
# the searches do (benchmarks/RESULTS.md has the held-out results).  The fall margin stays.
# tail_fraction: the loss is the mean over the worst 1/8 of each iteration's worlds (CVaR), not
# over all: with the plain mean, the gradient lowered the mean impact peak (641 -> 603 N on 256
# held-out worlds) but not the p95 the objective scores (benchmarks/RESULTS.md).
loss: {impact_weight: 1.0, fall_weight: 20.0, zmp_margin_weight: 0.0, tail_fraction: 0.125}
objective: {impact_p95_weight: 1.0, fall_rate_weight: 10.0}
random_search: {enabled: true}
cmaes: {enabled: false, population: 8, sigma: 1.0}
out: results/tune/impact
