"""Per-world metrics (bhr6p_jax.metrics) on hand-made steps: the sideways drift and heading
error are the pelvis's y and the trunk's yaw at the last step before a fall."""
import math

import jax.numpy as jnp
import pytest

from bhr6p_jax import metrics

TOL = 1e-6


def _step(acc, t_s, y_m, yaw_rad, height_m=0.78):
    quat = jnp.array([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)])
    return metrics.update(
        acc, crit=metrics.FallCriteria(), finite=jnp.array(True), time_s=jnp.asarray(t_s),
        walk_start_s=0.6, pelvis_pos_m=jnp.array([0.5 * t_s, y_m, height_m]), pelvis_quat=quat,
        ankle_z_m=jnp.array([0.11, 0.11]), fz_n=jnp.array([220.0, 220.0]), fz_des_n=jnp.array([220.0, 220.0]),
        zmp_m=jnp.zeros(2), zmp_ref_m=jnp.zeros(2), weight_n=jnp.asarray(441.0))


def test_drift_and_heading_are_signed_and_frozen_at_the_fall():
    acc = metrics.init_accum(0.0)
    acc = _step(acc, 1.0, 0.05, 0.1)
    acc = _step(acc, 2.0, -0.30, -0.2)
    m = metrics.finalize(acc, 0.6)
    assert float(m.lateral_drift_m) == pytest.approx(-0.30, abs=TOL)
    assert float(m.heading_error_rad) == pytest.approx(-0.2, abs=TOL)
    # A fall (the pelvis down at the ankles) freezes both at the last standing step.
    acc = _step(acc, 3.0, -0.9, 1.0, height_m=0.2)
    acc = _step(acc, 4.0, -1.5, 2.0, height_m=0.2)
    m = metrics.finalize(acc, 0.6)
    assert bool(m.fallen) and float(m.fall_time_s) == 3.0
    assert float(m.lateral_drift_m) == pytest.approx(-0.30, abs=TOL)
    assert float(m.heading_error_rad) == pytest.approx(-0.2, abs=TOL)
