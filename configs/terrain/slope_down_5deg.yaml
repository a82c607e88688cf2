# A blind downhill plate of 5 deg pitch, no roll, from x = 1 m.
kind: slope
alpha_deg: -5.0
beta_deg: 0.0
start_x_m: 1.0
length_m: 12.0
