# A stair of 2-5 cm per world at a random distance: the touchdown phase on the edge varies.
kind: stairs
height_m: [0.02, 0.05]
start_x_m: [0.8, 1.4]
length_m: 1.5
steps: 1
profile: up_down
