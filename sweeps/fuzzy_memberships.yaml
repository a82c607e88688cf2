# The breakpoints of the fuzzy control transition (Eq. 18): ankle height H, desired foot force
# F and output K_H, five breakpoints each, every element its own axis (15 in all), drawn by a
# Latin hypercube within BOUNDS; each vector is sorted after sampling so that the memberships
# stay ordered.  The paper's Table II course (mixed stairs and slopes) at 4.09 km/h.
parameters:
  fuzzy.h_breakpoints: {}
  fuzzy.f_breakpoints: {}
  fuzzy.k_breakpoints: {}
method: lhs
candidates: 128
worlds: 16
seconds: 8.0
seed: 0
terrain: mixed
speed_kmh: 4.09
controller: hierarchical
objective:
  impact_p95_weight: 1.0
  fall_rate_weight: 10.0
  max_fall_rate: 0.1
chunk_worlds: 512
out: results/sweep/fuzzy_memberships
