# The course of `bhr6p reproduce fig10` (the paper's Fig. 10 impact test): one stair of 3.5-4.5 cm
# whose edge lies 0.62-0.78 m ahead, so that at 4.09 km/h the swing foot of the first full-length
# steps lands on it rather than across it; a 1.8 m landing, then down again. The landing's length
# puts the step down between two footfalls as well: the last foot on the top ends with its toe at
# most a few cm over the edge, and the first one below lands with its whole sole past it. (With a
# 1.5 m landing a foot lands across the down edge, its heel on the top, in every world.)
kind: stairs
height_m: [0.035, 0.045]
start_x_m: [0.62, 0.78]
length_m: 1.8
steps: 1
profile: up_down
