# A blind 4 cm step down at x = 0.62-0.78 m (the mirror of step_up): the level below goes on.
kind: stairs
height_m: -0.04
start_x_m: [0.62, 0.78]
steps: 1
profile: up
