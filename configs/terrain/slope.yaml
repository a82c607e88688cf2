# A ramp of pitch 5 deg and roll 2 deg (the paper's Table II), entered along a crease
# (skewed atan(tan 2 / tan 5) = 21.8 deg from the y axis) at x = 1.0 m; a plateau follows it.
kind: slope
alpha_deg: 5.0
beta_deg: 2.0
start_x_m: 1.0
length_m: 8.0
