# A blind uphill plate of 2.5 deg pitch, no roll, from x = 1 m (the ladder of benchmarks/RESULTS.md).
kind: slope
alpha_deg: 2.5
beta_deg: 0.0
start_x_m: 1.0
length_m: 12.0
