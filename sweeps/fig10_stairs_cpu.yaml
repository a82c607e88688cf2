# A screen for a controller that walks blind onto the Fig. 10 stair at 4.09 km/h, sized for two
# CPU cores (about 5 minutes, one compile): 256 Sobol candidates over the support leg's pitch
# compliance, the swing leg's vertical Holding DSD, the VSA filter's gains, the Balance ZMP weight
# and the second force breakpoint of the fuzzy transition, each on the same 4 worlds of the
# course for 5 s.  A candidate is feasible when at most half of its worlds fall.
#
#   bhr6p sweep sweeps/fig10_stairs_cpu.yaml
parameters:
  compliance.pitch.k1: {}
  compliance.pitch.d1: {}
  compliance.pitch.k2: {}
  compliance.pitch.d2: {}
  holding.z.k1: {}
  holding.z.d1: {}
  holding.z.k2: {}
  holding.z.d2: {}
  vsa.kp1: {}
  vsa.kp2: {}
  balance.pitch.q[0]: {}
  fuzzy.f_breakpoints[1]: {}
method: sobol
candidates: 256
worlds: 4
seconds: 5.0
seed: 1
terrain: fig10
speed_kmh: 4.09
controller: hierarchical
objective:
  impact_p95_weight: 1.0
  fall_rate_weight: 10.0
  max_fall_rate: 0.5
chunk_worlds: 1024
out: results/sweep/fig10_stairs_cpu
