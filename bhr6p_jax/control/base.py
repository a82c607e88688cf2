"""The one shape every controller has, and what a controller observes.

A controller is a pair of pure functions over pytrees (the optax pattern)::

    state = controller.init(params)
    adjustment, state = controller.step(params, state, obs, dt_s)

``adjustment`` has shape (2, 3): per leg (0 = left, 1 = right) the ankle
adjustment ``[dz_m, dpitch_rad, droll_rad]`` added to the planned ankle pose
before inverse kinematics.  Quantities derived once from the parameters (LQR
gains, for instance) are computed in ``init`` and carried, unchanged, in the
state, so ``jax.grad`` reaches them through ``init``.
"""
from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax.numpy as jnp

N_LEGS = 2
ADJUSTMENT_SHAPE = (N_LEGS, 3)


class Obs(NamedTuple):
    """What the controllers see at one control step (per world).

    Generalized foot forces are ``[fz_n, tau_y_nm, tau_x_nm]``: the ground
    reaction on the foot, in the foot frame, torques about the ankle point.
    """

    wrench: jnp.ndarray  # (2, 3) measured by the ankle force/torque sensors
    wrench_des: jnp.ndarray  # (2, 3) desired, from the planned ZMP
    ankle_height_planned_m: jnp.ndarray  # (2,) H: planned height above stance
    ankle_pos_planned_m: jnp.ndarray  # (2, 3) planned ankle point, world
    support_planned: jnp.ndarray  # (2,) 1.0 where the plan has the foot down
    body_quat: jnp.ndarray  # (4,) trunk orientation (w, x, y, z), IMU
    gyro_rad_s: jnp.ndarray  # (3,) trunk angular velocity, IMU
    joint_pos_rad: jnp.ndarray  # (2, 6) leg joint encoders
    weight_n: jnp.ndarray  # () robot weight m g
    time_s: jnp.ndarray  # ()
    # (2,) height of the ground each foot's plan is referred to (the stabilizer's
    # re-referencing, :mod:`bhr6p_jax.control.stabilizer`); None: the flat plan.
    ground_offset_m: Any = None


class Controller(NamedTuple):
    """``init(params) -> state``; ``step(params, state, obs, dt_s) -> (adjustment, state)``."""

    init: Callable[[Any], Any]
    step: Callable[[Any, Any, Obs, float], tuple[jnp.ndarray, Any]]
