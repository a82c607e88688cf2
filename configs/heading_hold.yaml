# The paper's speed with the heading hold (bhr6p_jax.control.heading; not in the paper) at
# 3 per second, written out: this is now the default of the `hierarchical` controller, so this
# file changes nothing there; it documents the setting (engine.heading.gain_per_s: 0 turns the
# hold off). Without it the blind walk turns and drifts sideways (benchmarks/RESULTS.md,
# "A heading hold").
gait:
  speed_kmh: 4.09
engine:
  heading:
    gain_per_s: 3.0
