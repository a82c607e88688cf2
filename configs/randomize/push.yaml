# The ideal robot pushed: two pushes per world on the trunk, 0.1 s each, up to 150 N (15 N s),
# from any heading, between 2 and 8 s into the walk.
push:
  count: 2
  start_s: [2.0, 8.0]
  force_n: [0.0, 150.0]
  duration_s: 0.1
  direction_deg: [0.0, 360.0]
