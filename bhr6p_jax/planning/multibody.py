"""Multibody ZMP of a planned walk, for the second stage of the preview control.

The cart-table model puts the robot's whole mass at one point at a constant
height.  The legs are 12 of the robot's 45 kg, and a swing foot travels two step
lengths in a third of a second, so the ZMP of the motion the servos are asked to
follow differs from the cart-table ZMP the plan was made for.  Kajita et al.
(2003, "Biped walking pattern generation by using preview control of zero-moment
point", section IV) correct the CoM by running the same preview servo a second
time on that difference; :func:`bhr6p_jax.planning.plan.make_plan` does so
``GaitConfig.multibody_passes`` times.

The ZMP here is that of the robot's rigid bodies (each body's mass at its CoM and
its rotational inertia, from the MJX kinematics of the robot model in the planned
pose, the soles on the flat ground z = 0 of the plan)::

    p_x = (sum_i m_i ((z_i'' + g) x_i - z_i x_i'') - L'_y) / sum_i m_i (z_i'' + g),
    p_y = (sum_i m_i ((z_i'' + g) y_i - z_i y_i'') + L'_x) / sum_i m_i (z_i'' + g),

where L = sum_i I_i w_i is the bodies' spin angular momentum about their own CoMs
(I_i in world axes, w_i from the rate of their orientation), with the
accelerations and L' from central differences over the plan's samples.  The spin
term is not small: the swinging thigh and shank rotate while their CoMs
translate, and their spin's momentum cancels part of the translation's.  Without
it the swing's share of the ZMP along x comes out too large (against C MuJoCo's
momenta of a traced rollout, ``benchmarks/RESULTS.md``), and a second stage on
point masses over-corrects.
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
    return (mjx.put_model(mj_model), jnp.asarray(mj_model.qpos0), jnp.asarray(mj_model.body_mass),
            jnp.asarray(mj_model.body_inertia))


def planned_qpos(pelvis_pos_m, ankle_pos_m, qpos0):
    """qpos of one planned instant: the pelvis upright at its position, the feet flat (leg IK)."""
    eye = jnp.eye(3, dtype=pelvis_pos_m.dtype)
    legs = jnp.stack([kin.leg_ik(pelvis_pos_m, eye, ankle_pos_m[leg], eye, leg) for leg in range(2)])
    root = rc.ROOT_QPOS_ADR
    qpos = qpos0.astype(pelvis_pos_m.dtype).at[root:root + 3].set(pelvis_pos_m)
    qpos = qpos.at[root + 3:root + 7].set(jnp.array([1.0, 0.0, 0.0, 0.0], pelvis_pos_m.dtype))
    return qpos.at[jnp.asarray(rc.LEG_QPOS_ADR)].set(legs)


def body_com_frames(pelvis_pos_m, ankle_pos_m):
    """CoM (T, n_body, 3) and inertia-frame orientation (T, n_body, 3, 3) of every body over a
    plan's pelvis (T, 3) and ankle (T, 2, 3) targets."""
    model, qpos0, _, _ = _robot()

    def one(pelvis, ankles):
        d = mjx.make_data(model).replace(qpos=planned_qpos(pelvis, ankles, qpos0).astype(jnp.float32))
        d = mjx.kinematics(model, d)
        return d.xipos, d.ximat

    return jax.vmap(one)(pelvis_pos_m, ankle_pos_m)


def body_com_positions_m(pelvis_pos_m, ankle_pos_m):
    """(T, n_body, 3) CoM of every body over a plan's pelvis (T, 3) and ankle (T, 2, 3) targets."""
    return body_com_frames(pelvis_pos_m, ankle_pos_m)[0]


def _second_difference(x, dt_s):
    """x'' by central differences along axis 0, the ends copied from their neighbours."""
    acc = (x[2:] - 2.0 * x[1:-1] + x[:-2]) / (dt_s * dt_s)
    return jnp.concatenate([acc[:1], acc, acc[-1:]], axis=0)


def spin_angular_momentum(rot, inertia_principal, dt_s):
    """(T, 3) sum over bodies of I_i w_i (world axes) from their inertia frames rot (T, B, 3, 3)
    sampled every dt_s and their principal inertias (B, 3); rates by central differences."""
    rot_rate = jnp.gradient(rot, dt_s, axis=0)
    skew = jnp.einsum("tbij,tbkj->tbik", rot_rate, rot)  # R' R^T = [w]x
    omega = 0.5 * jnp.stack([skew[..., 2, 1] - skew[..., 1, 2], skew[..., 0, 2] - skew[..., 2, 0],
                             skew[..., 1, 0] - skew[..., 0, 1]], axis=-1)
    body_axes = jnp.einsum("tbji,tbj->tbi", rot, omega)  # w in each body's principal axes
    return jnp.sum(jnp.einsum("tbij,tbj->tbi", rot, inertia_principal[None] * body_axes), axis=1)


def multibody_zmp_m(pelvis_pos_m, ankle_pos_m, dt_s):
    """(T, 2) ZMP on the ground z = 0 of the robot's rigid bodies (module docstring)."""
    _, _, mass, inertia = _robot()
    r, rot = body_com_frames(pelvis_pos_m, ankle_pos_m)  # (T, B, 3), (T, B, 3, 3)
    acc = _second_difference(r, dt_s)
    m = mass.astype(r.dtype)[None, :]
    lift = m * (acc[..., 2] + GRAVITY_M_S2)  # (T, B)
    num = jnp.sum(lift[..., None] * r[..., :2] - (m * r[..., 2])[..., None] * acc[..., :2], axis=1)
    spin_rate = jnp.gradient(spin_angular_momentum(rot, inertia.astype(r.dtype), dt_s), dt_s, axis=0)
    num = num + jnp.stack([-spin_rate[:, 1], spin_rate[:, 0]], axis=-1)
    return num / jnp.sum(lift, axis=1)[:, None]


def horizontal_force_n(pelvis_pos_m, ankle_pos_m, dt_s):
    """(T, 2) horizontal ground reaction of the planned motion, sum_i m_i [x_i'', y_i''] [N]:
    the force the soles must pass for the bodies to move as planned, the swinging leg's
    acceleration and braking included."""
    _, _, mass, _ = _robot()
    r = body_com_positions_m(pelvis_pos_m, ankle_pos_m)
    acc = _second_difference(r, dt_s)
    return jnp.sum(mass.astype(r.dtype)[None, :, None] * acc[..., :2], axis=1)

