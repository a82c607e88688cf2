"""Walking plan: footsteps -> ZMP reference -> preview CoM -> ankles -> F^d.

``make_plan`` samples everything at the control period.  The footsteps and
the ZMP reference are generated for T + N samples (N preview samples past the
plan's end, the walk continuing), so the CoM of the last plan samples is
previewed on the real pattern; beyond that the reference is held.

The servo also runs preview_s before t = 0 with the ZMP reference held at the
feet midpoint, i.e. as if the robot had stood there with the plan already
known.  Starting it from rest at t = 0 instead would let it react to the
whole revealed pattern at once: a ZMP excursion of ~0.19 m for ~30 ms.  So
the CoM at t = 0 is off the midpoint by a few millimetres and moving at a few
millimetres per second (2.3 mm, 8.5 mm/s laterally with the defaults);
initialize a simulation from the plan's first sample.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bhr6p_jax.planning.footsteps import footprint_x_m, n_steps_for, zmp_reference_m
from bhr6p_jax.planning.gait import ANKLE_HEIGHT_M, GaitConfig, timeline
from bhr6p_jax.planning.multibody import horizontal_force_n, multibody_zmp_m
from bhr6p_jax.planning.preview import cart_table, preview_control, preview_gains
from bhr6p_jax.planning.swing import ankle_trajectory
from bhr6p_jax.planning.wrench import desired_wrench, total_vertical_force_n
from bhr6p_jax.robot.constants import TOTAL_MASS_KG

DEFAULT_MASS_KG = 45.0


class Plan(NamedTuple):
    """Planned walk, leading axis T = number of control steps; legs [left, right].

    time_s (T,): k * control_dt_s.
    com_pos_m (T, 3): CoM; z = com_height_m.
    com_vel_m_s (T, 3): CoM velocity; z = 0.
    zmp_ref_m (T, 2): ZMP reference.
    zmp_plan_m (T, 2): cart-table ZMP of the planned CoM, c - (z_c / g) c''.
    pelvis_pos_m (T, 3): pelvis frame; horizontal = CoM minus com_ahead_of_pelvis_m
      along x, z = pelvis_height_m.
      The pelvis stays upright with zero yaw.
    ankle_pos_m (T, 2, 3): world ankle-point targets; z = ANKLE_HEIGHT_M + H.
      Feet stay flat (yaw, pitch, roll 0).
    ankle_height_m (T, 2): H, ankle height above its stance height.
    wrench_des (T, 2, 3): F^d = [Fz_n, tau_y_nm, tau_x_nm], ground reaction
      on the foot about the ankle point, world-aligned.
    support (T, 2): 1.0 where the foot is planned in contact.
    swing_phase (T, 2): swing phase in [0, 1) during swing, 0 in stance.
    force_xy_n (T, 2): the horizontal ground reaction of the planned motion that F^d's
      torques account for (``GaitConfig.shear_torque``); zeros without it.

    A swing covers the samples with phase 0, 1/n, ..., (n - 1)/n (n =
    gait.n_single): support is 0 from the lift-off sample (H = 0 there) on,
    and 1 again from the touchdown sample (phase 1, the first sample of the
    next double support).
    """

    time_s: jnp.ndarray
    com_pos_m: jnp.ndarray
    com_vel_m_s: jnp.ndarray
    zmp_ref_m: jnp.ndarray
    zmp_plan_m: jnp.ndarray
    pelvis_pos_m: jnp.ndarray
    ankle_pos_m: jnp.ndarray
    ankle_height_m: jnp.ndarray
    wrench_des: jnp.ndarray
    support: jnp.ndarray
    swing_phase: jnp.ndarray
    force_xy_n: jnp.ndarray


def make_plan(gait: GaitConfig, duration_s: float, mass_kg=DEFAULT_MASS_KG, speed_kmh=None) -> Plan:
    """Plan a straight walk on flat ground over [0, duration_s).

    Args:
      gait: GaitConfig (validated here).
      duration_s: plan duration (static); T = ceil(duration_s / control_dt_s).
      mass_kg: robot mass for F^d (may be traced).
      speed_kmh: optional speed overriding gait.speed_kmh; may be a traced
        scalar (e.g. vmapped over worlds), in which case it is not validated.

    Returns:
      Plan (see its docstring).  Jitted: one compilation per (gait without
      its speed, duration_s).
    """
    gait.validate()
    speed = gait.speed_kmh if speed_kmh is None else speed_kmh
    shape_key = dataclasses.replace(gait, speed_kmh=0.0)
    return _make_plan(shape_key, float(duration_s), jnp.asarray(mass_kg, float),
                      jnp.asarray(speed, float) / 3.6)


@functools.partial(jax.jit, static_argnums=(0, 1))
def _make_plan(gait: GaitConfig, duration_s: float, mass_kg, speed_m_s) -> Plan:
    n_out = gait.n_samples(duration_s)
    n_ext = n_out + gait.n_preview
    tl = timeline(gait, n_ext)
    fx = footprint_x_m(gait, n_steps_for(gait, n_ext), speed_m_s)
    zmp_ref = zmp_reference_m(gait, tl, fx)

    model = cart_table(gait.control_dt_s, gait.com_height_m)
    gains = preview_gains(model, gait.preview_q, gait.preview_r, gait.n_preview)
    com_state, zmp_plan = preview_control(gains, model, zmp_ref, n_out, n_before=gait.n_preview)

    tl_out = tl._replace(**{name: v[:n_out] for name, v in tl._asdict().items()})
    ankle_xy, height, support, phase = ankle_trajectory(gait, tl_out, fx)
    force = total_vertical_force_n(mass_kg)

    com_xy, vel_xy = com_state[:, 0], com_state[:, 1]
    ones, zeros = jnp.ones((n_out, 1)), jnp.zeros((n_out, 1))
    ankle = jnp.concatenate([ankle_xy, (ANKLE_HEIGHT_M + height)[..., None]], axis=-1)
    offset = jnp.array([gait.com_ahead_of_pelvis_m, 0.0])
    # Second stage (Kajita 2003): the same servo, run on the gap between the cart-table ZMP and
    # the multibody ZMP of the planned motion, moves the CoM so that the robot's bodies, legs
    # included, put their ZMP where the plan wants it (planning/multibody.py).
    for _ in range(gait.multibody_passes):
        pelvis = jnp.concatenate([com_xy - offset, gait.pelvis_height_m * ones], axis=-1)
        gap = zmp_plan - multibody_zmp_m(pelvis, ankle, gait.control_dt_s)
        d_state, _ = preview_control(gains, model, gap, n_out, n_before=gait.n_preview)
        com_xy, vel_xy = com_xy + d_state[:, 0], vel_xy + d_state[:, 1]
    pelvis = jnp.concatenate([com_xy - offset, gait.pelvis_height_m * ones], axis=-1)
    if gait.shear_torque:
        force_xy = horizontal_force_n(pelvis, ankle, gait.control_dt_s) * (mass_kg / TOTAL_MASS_KG)
    else:
        force_xy = jnp.zeros((n_out, 2))
    wrench = desired_wrench(zmp_plan, ankle_xy, support, force, force_xy)
    return Plan(
        time_s=jnp.asarray(np.arange(n_out) * gait.control_dt_s, float),
        com_pos_m=jnp.concatenate([com_xy, gait.com_height_m * ones], axis=-1),
        com_vel_m_s=jnp.concatenate([vel_xy, zeros], axis=-1),
        zmp_ref_m=zmp_ref[:n_out],
        zmp_plan_m=zmp_plan,
        pelvis_pos_m=pelvis,
        ankle_pos_m=ankle,
        ankle_height_m=height,
        wrench_des=wrench,
        support=support,
        swing_phase=phase,
        force_xy_n=force_xy,
    )
