# The paper's Table II course: stairs up to h = 4 cm, slopes up to alpha = 5 deg pitch and
# beta = 2 deg roll, in a random sequence of 6 segments (each followed by a flat stretch).
kind: mixed
segments: 6
h_min_m: 0.02
h_max_m: 0.04
alpha_min_deg: 2.5
alpha_max_deg: 5.0
beta_max_deg: 2.0
stair_fraction: 0.5
start_x_m: [0.8, 1.2]
slope_length_m: [0.8, 1.5]
flat_length_m: [1.0, 1.6]
