# The paper's parameters at the paper's speed, with the heading hold on
# (bhr6p_jax.control.heading; not in the paper): the stance hip's yaw turns the trunk back to
# the planned heading at 3 per second. Without it the blind walk turns and drifts sideways
# (benchmarks/RESULTS.md, "A heading hold").
gait:
  speed_kmh: 4.09
engine:
  heading:
    gain_per_s: 3.0
