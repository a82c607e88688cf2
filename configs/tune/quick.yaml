# A small gradient-tuning run that finishes on two CPU cores in minutes: three DSD springs of
# the Holding and Compliance controllers, tuned on 4 fresh flat worlds of 2.4 s per iteration
# (the stand and the first three steps), validated on 8 held-out worlds of 4 s.
#
#   bhr6p tune configs/tune/quick.yaml
parameters:
  holding.z.k1: {}
  compliance.z.k1: {low: 5.0e+6, high: 2.0e+8}
  compliance.pitch.k1: {}
terrain: flat
speed_kmh: 4.09
iterations: 8
train: {worlds: 4, seconds: 2.4, seed: 100}
heldout: {worlds: 8, seconds: 4.0, seed: 9000}
heldout_every: 3
gradient: {mode: forward, window_steps: 0}
optimizer: {name: adam, learning_rate: 0.15, clip_norm: 1.0, schedule: cosine}
loss: {impact_weight: 1.0, fall_weight: 20.0, zmp_margin_weight: 2.0}
objective: {impact_p95_weight: 1.0, fall_rate_weight: 10.0}
random_search: {enabled: true}
cmaes: {enabled: true, population: 4, sigma: 1.0}
out: results/tune/quick
