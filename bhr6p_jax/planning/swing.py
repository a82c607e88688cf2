"""Swing ankle trajectory (feet flat: yaw, pitch, roll 0 throughout).

During the single support of step k the swing ankle moves from its footprint
X_{k-2} to X_k with swing phase phi in [0, 1):

    horizontal:  q(phi) = q_0 + (q_1 - q_0) (10 phi^3 - 15 phi^4 + 6 phi^5),
    height:      H(phi) = 64 h phi^3 (1 - phi)^3,

so position, velocity and acceleration are continuous, the ankle leaves and
reaches the ground with zero velocity, and the peak height is h =
foot_lift_m at phi = 1/2.  H is the planned ankle height above the stance
height (the H input of the paper's control transition); the world ankle
point is at z = ANKLE_HEIGHT_M + H on flat ground.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from bhr6p_jax.planning.footsteps import foot_y_m
from bhr6p_jax.planning.gait import GaitConfig, Timeline, swing_leg_of_step


def swing_blend(phase):
    """10 phi^3 - 15 phi^4 + 6 phi^5: horizontal progress of the swing."""
    return phase ** 3 * (10.0 + phase * (-15.0 + 6.0 * phase))


def lift_profile_m(phase, foot_lift_m):
    """H(phi) = 64 h phi^3 (1 - phi)^3: swing height above stance [m]."""
    return 64.0 * foot_lift_m * (phase * (1.0 - phase)) ** 3


def ankle_trajectory(gait: GaitConfig, tl: Timeline, fx):
    """Per-sample ankle targets of both legs.

    Returns:
      xy_m (M, 2, 2): ankle (x, y) per [left, right];
      height_m (M, 2): H, 0 in stance;
      support (M, 2): 1.0 where the foot is planned in contact;
      swing_phase (M, 2): phi during swing, 0 in stance.
    """
    k = tl.step
    swing = swing_leg_of_step(k)
    legs = np.arange(2)
    is_swing = tl.single[:, None] & (legs[None, :] == swing[:, None])  # (M, 2) static
    phase = np.where(is_swing, tl.phase[:, None], 0.0).astype(np.float32)

    support_x = fx[k]
    from_x = fx[np.maximum(k - 1, 0)]
    to_x = fx[k + 1]
    swing_x = from_x + swing_blend(jnp.asarray(tl.phase, float)) * (to_x - from_x)
    swing_x = jnp.where(jnp.asarray(tl.single), swing_x, from_x)
    x = jnp.where(jnp.asarray(legs[None, :] == swing[:, None]), swing_x[:, None], support_x[:, None])
    y = jnp.broadcast_to(foot_y_m(gait, legs), x.shape)
    height = jnp.where(jnp.asarray(is_swing), lift_profile_m(jnp.asarray(phase), gait.foot_lift_m), 0.0)
    support = jnp.asarray(~is_swing, float)
    return jnp.stack([x, y], axis=-1), height, support, jnp.asarray(phase)
