# The step up of the Fig. 10 course alone: one 4 cm stair whose edge lies 0.62-0.78 m ahead (at
# 4.09 km/h the swing foot of the first full-length steps lands on it), and the top goes on.
kind: stairs
height_m: 0.04
start_x_m: [0.62, 0.78]
steps: 1
profile: up
