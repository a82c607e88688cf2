"""Footstep plan and ZMP reference (pure JAX, traceable in the walking speed).

Footprints (ankle points projected on flat ground), with full step length
L = v * T_step and the ramp r_k = min(1, k / (ramp_steps + 1)):

    s_k = r_k * L,        X_0 = 0,   X_k = s_1 + ... + s_k.

Both feet start at x = 0, y = +-w/2 (left +, right -).  Step k swings leg
``swing_leg(k)`` (right for odd k) from X_{k-2} to X_k (X_{-1} = 0) while the
other foot supports at X_{k-1}; so consecutive footprints are s_k apart and
in steady state the walk advances L per T_step, i.e. at speed v.

ZMP reference p_ref (the cart-table ZMP the preview controller tracks,
Kajita et al. 2003):

* initial stand: midpoint of the feet;
* double support of step k: from the previous support ankle (the midpoint
  for k = 1) to the support ankle of step k, with the blend
  beta(sigma) = 3 sigma^2 - 2 sigma^3 of the transfer progress sigma in [0, 1)
  (continuous ZMP and ZMP velocity);
* single support: at the support ankle.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from bhr6p_jax.planning.gait import LEFT, GaitConfig, Timeline, swing_leg_of_step


class Footsteps(NamedTuple):
    """Footstep plan, steps k = 1..S (row k - 1).

    step_length_m (S,): s_k, x distance between footprint k and k - 1.
    position_m (S, 2): landing (x, y) of the swing ankle of step k.
    support_pos_m (S, 2): (x, y) of the support ankle during step k.
    swing_leg (S,): 0 left, 1 right.
    lift_off_s (S,), touchdown_s (S,): start and end of the swing of step k.
    """

    step_length_m: jnp.ndarray
    position_m: jnp.ndarray
    support_pos_m: jnp.ndarray
    swing_leg: jnp.ndarray
    lift_off_s: jnp.ndarray
    touchdown_s: jnp.ndarray


def foot_y_m(gait: GaitConfig, leg):
    """Lateral ankle position of a leg: +w/2 left, -w/2 right."""
    return jnp.where(jnp.asarray(leg) == LEFT, 0.5, -0.5) * gait.step_width_m


def step_lengths_m(gait: GaitConfig, n_steps: int, speed_m_s):
    """s_k, k = 1..n_steps, with the linear start ramp."""
    k = np.arange(1, n_steps + 1)
    ramp = np.minimum(1.0, k / (gait.ramp_steps + 1.0))
    return jnp.asarray(ramp, float) * gait.step_length_m(speed_m_s)


def footprint_x_m(gait: GaitConfig, n_steps: int, speed_m_s):
    """Array F with F[k + 1] = X_k for k = -1..n_steps (F[0] = F[1] = 0)."""
    s = step_lengths_m(gait, n_steps, speed_m_s)
    zero = jnp.zeros((2,), s.dtype)
    return jnp.concatenate([zero, jnp.cumsum(s)])


def n_steps_for(gait: GaitConfig, n_samples: int) -> int:
    """Number of steps that start within the first n_samples control steps."""
    walking = max(n_samples - gait.n_stand, 0)
    return max(-(-walking // gait.n_step), 1)


def make_footsteps(gait: GaitConfig, duration_s: float, speed_kmh=None) -> Footsteps:
    """Footstep plan for the steps that start before duration_s.

    speed_kmh optionally overrides gait.speed_kmh and may be traced.
    """
    speed = gait.speed_m_s if speed_kmh is None else speed_kmh / 3.6
    n = n_steps_for(gait, gait.n_samples(duration_s))
    fx = footprint_x_m(gait, n, speed)
    k = np.arange(1, n + 1)
    swing = swing_leg_of_step(k)
    landing = jnp.stack([fx[k + 1], foot_y_m(gait, swing)], axis=-1)
    support = jnp.stack([fx[k], foot_y_m(gait, 1 - swing)], axis=-1)
    dt = gait.control_dt_s
    lift = (gait.n_stand + (k - 1) * gait.n_step + gait.n_double) * dt
    return Footsteps(
        step_length_m=fx[2:] - fx[1:-1],
        position_m=landing,
        support_pos_m=support,
        swing_leg=jnp.asarray(swing, jnp.int32),
        lift_off_s=jnp.asarray(lift, float),
        touchdown_s=jnp.asarray(lift + gait.n_single * dt, float),
    )


def transfer_blend(sigma):
    """beta(sigma) = 3 sigma^2 - 2 sigma^3: ZMP transfer profile in double support."""
    return sigma * sigma * (3.0 - 2.0 * sigma)


def zmp_reference_m(gait: GaitConfig, tl: Timeline, fx):
    """ZMP reference (M, 2) on the timeline, from footprints fx (footprint_x_m)."""
    k = tl.step
    swing = swing_leg_of_step(k)
    support_xy = jnp.stack([fx[k], foot_y_m(gait, 1 - swing)], axis=-1)
    # Previous support = this step's swing foot before lift-off, except the
    # first transfer (and the stand), which starts from the midpoint.
    from_mid = np.asarray(k <= 1)
    prev_y = jnp.where(from_mid, 0.0, foot_y_m(gait, swing))
    prev_xy = jnp.stack([fx[np.maximum(k - 1, 0)], prev_y], axis=-1)
    beta = np.where(tl.single, 1.0, transfer_blend(tl.blend))
    beta = np.where(k == 0, 0.0, beta)[:, None].astype(np.float32)
    return prev_xy + beta * (support_xy - prev_xy)
