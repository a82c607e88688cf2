"""Swing ankle trajectory (feet flat: yaw, pitch, roll 0 throughout).

During the single support of step k the swing ankle moves from its footprint
X_{k-2} to X_k with swing phase phi in [0, 1).  Two shapes (``GaitConfig.swing_shape``):

``"bell"`` (the first planner's)::

    horizontal:  q(phi) = q_0 + (q_1 - q_0) b(phi),  b(u) = 10 u^3 - 15 u^4 + 6 u^5,
    height:      H(phi) = 64 h phi^3 (1 - phi)^3,

so the foot moves forward while it rises and falls.  On ground it cannot see this
turns a height error into a collision: a 4 cm rise is met well before the
footprint with the foot still moving forward fast, and the toe scuffs bumps.

``"box"`` (default; the rectangle orbit of position-controlled humanoids that walk
blind): lift first, travel, descend vertically::

    height:      H(phi) = h b(phi / u)  rising over [0, u], h, then h b((1 - phi) / d)
                 over the last d of the swing,
    horizontal:  b((phi - t0) / (t1 - t0)) over [t0, t1],

with ``u = swing_rise_share``, ``d = swing_descent_share``, ``t0 = swing_travel_start``
and ``t1 = swing_travel_end``.  The foot is up early and comes down late, so a
higher or lower ground is met closer to the footprint and more vertically.  The
horizontal window is a compromise with the swing's speed: at 4.09 km/h a swing foot
travels two step lengths (0.9 m) in 0.32 s, and squeezing that travel into part of
the swing raises the leg's peak speed and the kick it gives the trunk (a window of
[0.15, 0.7] made flat ground fall, ``benchmarks/RESULTS.md``); the default keeps the
whole swing for it.

Either way position, velocity and acceleration are continuous, the ankle leaves
and reaches the ground with zero velocity and the peak height is h =
foot_lift_m.  H is the planned ankle height above the stance height (the H input
of the paper's control transition); the world ankle point is at z =
ANKLE_HEIGHT_M + H on flat ground.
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
    """H(phi) = 64 h phi^3 (1 - phi)^3: swing height above stance [m] (the bell shape)."""
    return 64.0 * foot_lift_m * (phase * (1.0 - phase)) ** 3


def box_lift_m(phase, foot_lift_m, rise_share, descent_share):
    """Box-shape swing height [m]: rise over ``[0, rise_share]``, hold, descend over the last
    ``descent_share`` of the swing (module docstring)."""
    up = swing_blend(jnp.clip(phase / rise_share, 0.0, 1.0))
    down = swing_blend(jnp.clip((1.0 - phase) / descent_share, 0.0, 1.0))
    return foot_lift_m * jnp.minimum(up, down)


def box_travel(phase, start, end):
    """Box-shape horizontal progress in [0, 1]: the quintic blend over ``[start, end]``."""
    return swing_blend(jnp.clip((phase - start) / (end - start), 0.0, 1.0))


def swing_profile(gait: GaitConfig, phase):
    """(horizontal progress in [0, 1], height H [m]) of the swing at ``phase`` for the gait's shape."""
    if gait.swing_shape == "bell":
        return swing_blend(phase), lift_profile_m(phase, gait.foot_lift_m)
    return (box_travel(phase, gait.swing_travel_start, gait.swing_travel_end),
            box_lift_m(phase, gait.foot_lift_m, gait.swing_rise_share, gait.swing_descent_share))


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
    travel, _ = swing_profile(gait, jnp.asarray(tl.phase, float))
    swing_x = from_x + travel * (to_x - from_x)
    swing_x = jnp.where(jnp.asarray(tl.single), swing_x, from_x)
    x = jnp.where(jnp.asarray(legs[None, :] == swing[:, None]), swing_x[:, None], support_x[:, None])
    y = jnp.broadcast_to(foot_y_m(gait, legs), x.shape)
    height = jnp.where(jnp.asarray(is_swing), swing_profile(gait, jnp.asarray(phase))[1], 0.0)
    support = jnp.asarray(~is_swing, float)
    return jnp.stack([x, y], axis=-1), height, support, jnp.asarray(phase)
