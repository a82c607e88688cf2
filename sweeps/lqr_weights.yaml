# LQR state weights of Holding, Compliance and Balance on rough ground at 4.09 km/h.  Only the
# ratio q/r sets an LQR gain, so r stays at its default and q is swept element by element
# (force and deflection weights of the DSD axes, the ZMP weight of the balance axes), over the
# two decades of BOUNDS on a log scale.
parameters:
  holding.z.q[0]: {}
  holding.z.q[1]: {}
  compliance.z.q[0]: {}
  compliance.z.q[1]: {}
  compliance.pitch.q[0]: {}
  compliance.roll.q[0]: {}
  balance.pitch.q[0]: {}
  balance.roll.q[0]: {}
method: random
candidates: 256
worlds: 16
seconds: 6.0
seed: 0
terrain: rough
speed_kmh: 4.09
controller: hierarchical
objective:
  impact_p95_weight: 1.0
  fall_rate_weight: 10.0
  max_fall_rate: 0.1
chunk_worlds: 512
out: results/sweep/lqr_weights
