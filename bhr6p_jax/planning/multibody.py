"""Multibody ZMP of a planned walk, for the second stage of the preview control.

The cart-table model puts the robot's whole mass at one point at a constant
height.  The legs are 12 of the robot's 45 kg, and a swing foot travels two step
lengths in a third of a second, so the ZMP of the motion the servos are asked to
follow differs from the cart-table ZMP the plan was made for.  Kajita et al.
(2003, "Biped walking pattern generation by using preview control of zero-moment
point", section IV) correct the CoM by running the same preview servo a second
time on that difference; :func:`bhr6p_jax.planning.plan.make_plan` does so
``GaitConfig.multibody_passes`` times.

The ZMP here is that of the robot's bodies as point masses (each at its own CoM,
from the MJX kinematics of the robot model in the planned pose, the soles on the
flat ground z = 0 of the plan)::

    p = sum_i m_i ((z_i'' + g) r_i - z_i r_i'') / sum_i m_i (z_i'' + g),

with the accelerations from second differences over the plan's samples.  The
bodies' rotational inertia is left out: the rates of the planned pose are small
next to the swing foot's translation.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from mujoco import mjx

from bhr6p_jax.robot import constants as rc
from bhr6p_jax.robot import kinematics as kin

GRAVITY_M_S2 = 9.81


@functools.lru_cache(maxsize=1)
def _mj_model():
    return rc.load_model()


def _robot():
    """The robot model on MJX, its default qpos and its body masses.  Only the host model is
    cached: arrays made inside a traced plan must not outlive that trace."""
    mj_model = _mj_model()
    return mjx.put_model(mj_model), jnp.asarray(mj_model.qpos0), jnp.asarray(mj_model.body_mass)


def planned_qpos(pelvis_pos_m, ankle_pos_m, qpos0):
    """qpos of one planned instant: the pelvis upright at its position, the feet flat (leg IK)."""
    eye = jnp.eye(3, dtype=pelvis_pos_m.dtype)
    legs = jnp.stack([kin.leg_ik(pelvis_pos_m, eye, ankle_pos_m[leg], eye, leg) for leg in range(2)])
    root = rc.ROOT_QPOS_ADR
    qpos = qpos0.astype(pelvis_pos_m.dtype).at[root:root + 3].set(pelvis_pos_m)
    qpos = qpos.at[root + 3:root + 7].set(jnp.array([1.0, 0.0, 0.0, 0.0], pelvis_pos_m.dtype))
    return qpos.at[jnp.asarray(rc.LEG_QPOS_ADR)].set(legs)


def body_com_positions_m(pelvis_pos_m, ankle_pos_m):
    """(T, n_body, 3) CoM of every body over a plan's pelvis (T, 3) and ankle (T, 2, 3) targets."""
    model, qpos0, _ = _robot()

    def one(pelvis, ankles):
        d = mjx.make_data(model).replace(qpos=planned_qpos(pelvis, ankles, qpos0).astype(jnp.float32))
        return mjx.kinematics(model, d).xipos

    return jax.vmap(one)(pelvis_pos_m, ankle_pos_m)


def _second_difference(x, dt_s):
    """x'' by central differences along axis 0, the ends copied from their neighbours."""
    acc = (x[2:] - 2.0 * x[1:-1] + x[:-2]) / (dt_s * dt_s)
    return jnp.concatenate([acc[:1], acc, acc[-1:]], axis=0)


def multibody_zmp_m(pelvis_pos_m, ankle_pos_m, dt_s):
    """(T, 2) ZMP on the ground z = 0 of the bodies as point masses (module docstring)."""
    _, _, mass = _robot()
    r = body_com_positions_m(pelvis_pos_m, ankle_pos_m)  # (T, B, 3)
    acc = _second_difference(r, dt_s)
    m = mass.astype(r.dtype)[None, :]
    lift = m * (acc[..., 2] + GRAVITY_M_S2)  # (T, B)
    num = jnp.sum(lift[..., None] * r[..., :2] - (m * r[..., 2])[..., None] * acc[..., :2], axis=1)
    return num / jnp.sum(lift, axis=1)[:, None]
