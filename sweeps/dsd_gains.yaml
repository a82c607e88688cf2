# The DSD springs and dampers of Holding (swing leg, vertical) and Compliance (support leg,
# vertical, pitch, roll) over a stair of 2-5 cm at a random distance, at 4.09 km/h: the impact
# at touchdown against the fall rate.  Sized for a GPU: 256 candidates x 64 worlds = 16384
# rollouts of 10 s, in two chunks of 8192 worlds; on two CPU cores set chunk_worlds: 16 and
# expect a day.
parameters:
  holding.z.k1: {}
  holding.z.d1: {}
  holding.z.k2: {}
  holding.z.d2: {}
  compliance.z.k1: {low: 5.0e+6, high: 2.0e+8}
  compliance.z.d1: {}
  compliance.pitch.k1: {}
  compliance.roll.k1: {}
method: sobol
candidates: 256
worlds: 64
seconds: 10.0
seed: 0
terrain: stairs_random
speed_kmh: 4.09
controller: hierarchical
objective:
  impact_p95_weight: 1.0
  fall_rate_weight: 10.0
  max_fall_rate: 0.1
chunk_worlds: 8192
out: results/sweep/dsd_gains
