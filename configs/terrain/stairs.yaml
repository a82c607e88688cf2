# One 4 cm stair across the course (the paper's Fig. 10 impact test): up at x = 1.0 m, a 1.5 m
# landing, then down again.  At 4.09 km/h with 0.4 s steps the first full-length steps reach it.
kind: stairs
height_m: 0.04
start_x_m: 1.0
length_m: 1.5
steps: 1
profile: up_down
