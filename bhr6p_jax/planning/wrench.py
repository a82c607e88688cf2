"""Desired foot wrench F^d from the planned ZMP (Kajita-style distribution).

Per foot i the generalized force is [Fz_n, tau_y_nm, tau_x_nm]: the ground
reaction on the foot, torque about the ankle point, world-aligned (feet are
flat).  With the total vertical force F = m (g + z_c'') = m g (constant CoM
height), ZMP p and ankle points a_L, a_R (horizontal):

* single support: all of F on the support foot;
* double support: alpha = clip((p - a_L).(a_R - a_L) / |a_R - a_L|^2, 0, 1),
  F_R = alpha F, F_L = (1 - alpha) F, i.e. split by where the ZMP lies along
  the segment between the ankles (alpha = 1/2 at the midpoint);
* every loaded foot takes its centre of pressure at cop_i = a_i + d, with
  d = p - ((1 - alpha) a_L + alpha a_R) the part of the ZMP off that segment
  (zero whenever p lies on it), so sum_i F_i (cop_i - p) = 0: the wrenches
  have zero net moment about the ZMP.

Ankle torque tau = r x f with r = cop - a (sole point, from the ankle) and
f = (0, 0, F_i):  tau_x = r_y F_i,  tau_y = -r_x F_i.  So a CoP ahead of the
ankle gives tau_y < 0 and a CoP to the left gives tau_x > 0.
"""
from __future__ import annotations

import jax.numpy as jnp

from bhr6p_jax.planning.preview import GRAVITY_M_S2
from bhr6p_jax.planning.gait import LEFT, RIGHT
from bhr6p_jax.robot.constants import ANKLE_TO_SOLE_M


def support_split(zmp_m, ankle_xy_m, support):
    """Fraction alpha (M,) of the vertical force on the right foot."""
    a_l, a_r = ankle_xy_m[..., LEFT, :], ankle_xy_m[..., RIGHT, :]
    d = a_r - a_l
    alpha = jnp.clip(jnp.sum((zmp_m - a_l) * d, -1) / jnp.sum(d * d, -1), 0.0, 1.0)
    double = (support[..., LEFT] > 0.5) & (support[..., RIGHT] > 0.5)
    return jnp.where(double, alpha, support[..., RIGHT])


def desired_wrench(zmp_m, ankle_xy_m, support, total_force_n, horizontal_force_n=None):
    """F^d (..., 2, 3) = [Fz_n, tau_y_nm, tau_x_nm] per [left, right].

    With ``horizontal_force_n`` (..., 2), the ground's horizontal reaction, split between the
    feet like the vertical one, each foot's torque about its ankle gains the moment of its
    share at the sole, ``h`` = ``ANKLE_TO_SOLE_M`` below: ``tau_y -= h F_x``, ``tau_x += h F_y``,
    so that the centre of pressure on the sole, not a point at ankle height, is at ``cop_i``
    (the ankle's force/torque sensor is ``h`` above the sole; ``sim.engine.measured_zmp``).

    Args:
      zmp_m (..., 2): planned ZMP.
      ankle_xy_m (..., 2, 2): ankle (x, y) per leg.
      support (..., 2): 1.0 where the foot is in contact.
      total_force_n: total vertical ground reaction, m (g + z'') [N].
    """
    alpha = support_split(zmp_m, ankle_xy_m, support)
    share = jnp.stack([1.0 - alpha, alpha], axis=-1)  # (..., 2)
    fz = share * total_force_n
    a_l, a_r = ankle_xy_m[..., LEFT, :], ankle_xy_m[..., RIGHT, :]
    offset = zmp_m - ((1.0 - alpha)[..., None] * a_l + alpha[..., None] * a_r)
    tau_y = -offset[..., None, 0] * fz
    tau_x = offset[..., None, 1] * fz
    if horizontal_force_n is not None:
        f_xy = share[..., None] * horizontal_force_n[..., None, :]
        tau_y = tau_y - ANKLE_TO_SOLE_M * f_xy[..., 0]
        tau_x = tau_x + ANKLE_TO_SOLE_M * f_xy[..., 1]
    return jnp.stack([fz, tau_y, tau_x], axis=-1)


def total_vertical_force_n(mass_kg, com_acc_z_m_s2=0.0, gravity_m_s2=GRAVITY_M_S2):
    """m (g + z''): vertical ground reaction that carries the CoM [N]."""
    return mass_kg * (gravity_m_s2 + com_acc_z_m_s2)
