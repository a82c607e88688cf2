# The balance test of the paper's Figs. 11-12: the robot stands on a plate that starts to pitch
# at 5.73 deg/s after 1 s (front up first), reverses after 4 s (23 deg) and keeps turning the
# other way until the clamp at 30 deg; the robot falls somewhere on the way.
kind: platform
rate_deg_s: 5.73
delay_s: 1.0
segment_s: 4.0
directions: [1, -1]
max_angle_deg: 30.0
pivot_x_m: 0.0
axis: y
mirror: none
