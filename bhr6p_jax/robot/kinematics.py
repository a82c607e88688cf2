"""Leg kinematics and ankle force/torque conversion in pure JAX.

Every function is jit-, vmap- and grad-able; ``leg`` (0 = left, 1 = right) is a static Python int.
Dtypes follow the inputs (float32 by default, float64 under ``jax.experimental.enable_x64``).

Leg chain (conventions): hip_yaw (z), hip_roll (x), hip_pitch (y) meeting at the hip centre,
knee (y) a thigh length below, ankle_pitch (y) and ankle_roll (x) meeting at the ankle point a
shank length below the knee; zero pose = straight leg along -z; knee flexion positive.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from bhr6p_jax.robot import constants as rc

KNEE_STRETCH_MARGIN_M = 1e-5
"""The hip-ankle distance used by the IK never exceeds the leg length minus this margin, so the
knee angle (and its derivative) stays finite for an unreachable target."""
KNEE_STRETCH_SOFTNESS_M = 2e-4
"""Width of the smooth saturation of the hip-ankle distance near full stretch; targets more than
about 10 widths short of full stretch are solved to machine precision."""


def _const(x, like):
    return jnp.asarray(x, dtype=jnp.result_type(like))


def rot_x(angle_rad):
    """Rotation matrix (3, 3) about x."""
    c, s = jnp.cos(angle_rad), jnp.sin(angle_rad)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack([jnp.stack([o, z, z]), jnp.stack([z, c, -s]), jnp.stack([z, s, c])])


def rot_y(angle_rad):
    """Rotation matrix (3, 3) about y."""
    c, s = jnp.cos(angle_rad), jnp.sin(angle_rad)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack([jnp.stack([c, z, s]), jnp.stack([z, o, z]), jnp.stack([-s, z, c])])


def rot_z(angle_rad):
    """Rotation matrix (3, 3) about z."""
    c, s = jnp.cos(angle_rad), jnp.sin(angle_rad)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.stack([jnp.stack([c, -s, z]), jnp.stack([s, c, z]), jnp.stack([z, z, o])])


def rpy_to_rot(rpy_rad):
    """Rotation matrix (3, 3) of roll-pitch-yaw angles (3,): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rot_z(rpy_rad[2]) @ rot_y(rpy_rad[1]) @ rot_x(rpy_rad[0])


def rot_to_rpy(rot):
    """Roll, pitch, yaw (3,) of a rotation matrix, inverse of ``rpy_to_rot`` for |pitch| < pi/2."""
    roll = jnp.arctan2(rot[2, 1], rot[2, 2])
    pitch = jnp.arctan2(-rot[2, 0], jnp.sqrt(rot[2, 1] ** 2 + rot[2, 2] ** 2))
    yaw = jnp.arctan2(rot[1, 0], rot[0, 0])
    return jnp.stack([roll, pitch, yaw])


def quat_yaw_rad(quat):
    """Yaw about world z (-pi, pi] of a (w, x, y, z) quaternion: the heading of its x axis."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return jnp.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quat_to_rot(quat):
    """Rotation matrix (3, 3) of a unit quaternion (4,) in MuJoCo order (w, x, y, z)."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    return jnp.stack([
        jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
        jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
        jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
    ])


def leg_fk(q6, leg: int):
    """Forward kinematics of one leg in the pelvis frame.

    Args:
      q6: (6,) joint angles (rad) in the conventions' order.
      leg: 0 = left, 1 = right (static).

    Returns:
      ankle_pos: (3,) ankle point (m), pelvis frame.
      foot_rot: (3, 3) foot orientation, pelvis frame (columns = foot axes).
    """
    hip = _const(rc.HIP_OFFSET_PELVIS[leg], q6)
    down = jnp.zeros(3, dtype=jnp.result_type(q6)).at[2].set(-1.0)
    r_hip = rot_z(q6[0]) @ rot_x(q6[1]) @ rot_y(q6[2])
    knee_to_ankle = rot_y(q6[3]) @ (rc.SHANK_LENGTH_M * down)
    ankle_pos = hip + r_hip @ (rc.THIGH_LENGTH_M * down + knee_to_ankle)
    foot_rot = r_hip @ rot_y(q6[3] + q6[4]) @ rot_x(q6[5])
    return ankle_pos, foot_rot


def sole_corners_fk(q6, leg: int):
    """(4, 3) sole corners (m), pelvis frame; order (a, d), (a, -b), (-c, -b), (-c, d)."""
    ankle_pos, foot_rot = leg_fk(q6, leg)
    corners = _const(rc.SOLE_CORNERS_FOOT[leg], q6)
    return ankle_pos + corners @ foot_rot.T


def _smooth_min(x, upper, softness):
    """min(x, upper) with a softplus corner of the given width: exact far below, -> upper above."""
    return upper - softness * jax.nn.softplus((upper - x) / softness)


def leg_ik(pelvis_pos, pelvis_rot, ankle_pos, foot_rot, leg: int):
    """Analytic 6-DoF leg inverse kinematics (Kajita et al., closed form).

    Args:
      pelvis_pos: (3,) pelvis position (m), world frame.
      pelvis_rot: (3, 3) pelvis orientation, world frame.
      ankle_pos: (3,) target ankle point (m), world frame.
      foot_rot: (3, 3) target foot orientation, world frame.
      leg: 0 = left, 1 = right (static).

    Returns:
      q6: (6,) joint angles (rad).  The knee solution is the flexed one (knee >= 0).  A target
      beyond reach gives the stretched leg pointing at it (hip-ankle distance saturated smoothly
      at the leg length minus ``KNEE_STRETCH_MARGIN_M``), with finite values and gradients.
    """
    thigh, shank = rc.THIGH_LENGTH_M, rc.SHANK_LENGTH_M
    hip_world = pelvis_pos + pelvis_rot @ _const(rc.HIP_OFFSET_PELVIS[leg], pelvis_pos)
    # Hip centre seen from the ankle, in the foot frame: depends only on knee, ankle pitch, roll.
    r = foot_rot.T @ (hip_world - ankle_pos)
    dist = jnp.sqrt(jnp.sum(r * r))
    dist = _smooth_min(dist, thigh + shank - KNEE_STRETCH_MARGIN_M, KNEE_STRETCH_SOFTNESS_M)
    cos_knee = (dist ** 2 - thigh ** 2 - shank ** 2) / (2.0 * thigh * shank)
    knee = jnp.arccos(cos_knee)
    # r = Rx(-roll) v with v in the foot's x-z plane; |roll| < pi/2 fixes the sign of v_z to that
    # of r_z, which keeps poses with the hip below the ankle along the foot's z (knee strongly
    # flexed behind a back-swung thigh) solvable.
    side = jnp.where(r[2] >= 0.0, 1.0, -1.0).astype(r.dtype)
    ankle_roll = jnp.arctan2(side * r[1], side * r[2])
    # Pitch of the hip-from-ankle direction about foot y, minus the triangle angle at the ankle.
    r_yz = side * jnp.sqrt(r[1] ** 2 + r[2] ** 2)
    alpha = jnp.arctan2(thigh * jnp.sin(knee), thigh * cos_knee + shank)
    ankle_pitch = -jnp.arctan2(r[0], r_yz) - alpha
    # Remaining hip rotation Rz(yaw) Rx(roll) Ry(pitch).
    r_hip = pelvis_rot.T @ foot_rot @ rot_x(ankle_roll).T @ rot_y(knee + ankle_pitch).T
    hip_yaw = jnp.arctan2(-r_hip[0, 1], r_hip[1, 1])
    hip_roll = jnp.arctan2(r_hip[2, 1],
                           -r_hip[0, 1] * jnp.sin(hip_yaw) + r_hip[1, 1] * jnp.cos(hip_yaw))
    hip_pitch = jnp.arctan2(-r_hip[2, 0], r_hip[2, 2])
    return jnp.stack([hip_yaw, hip_roll, hip_pitch, knee, ankle_pitch, ankle_roll])


def ground_wrench(force_sensor, torque_sensor, foot_rot_world=None):
    """Ground reaction wrench on each foot from the raw MuJoCo ankle force/torque sensors.

    MuJoCo's ``force`` / ``torque`` sensors on ``left_ft`` / ``right_ft`` report the wrench that the
    ankle link (the foot's parent) exerts on the foot body, in the site frame (= foot frame) about
    the ankle point.  Checked against the summed contact forces of a C MuJoCo standing simulation:
    with the feet on the ground the raw Fz reads about -(weight/2 - foot weight), negative.
    The ground reaction is the rest of the foot's static balance,
        F_ground   = -F_sensor   - m_foot g_foot,
        tau_ground = -tau_sensor - m_foot c_foot x g_foot,
    with g_foot gravity (0, 0, -g) expressed in the foot frame and c_foot the foot CoM relative to
    the ankle point.  The foot's own inertial force (m_foot * acceleration, a few N during swing)
    is not removed.

    Args:
      force_sensor: (2, 3) raw force readings (N), e.g. ``sensordata[FORCE_SENSOR_IDX]``.
      torque_sensor: (2, 3) raw torque readings (N m), ``sensordata[TORQUE_SENSOR_IDX]``.
      foot_rot_world: optional (2, 3, 3) foot orientations in the world frame, for the foot-weight
        term; default: feet level (gravity along the foot's -z).

    Returns:
      (2, 6) [Fx, Fy, Fz, tau_x, tau_y, tau_z] acting on each foot from the ground, foot frame,
      torque about the ankle point; Fz > 0 when the foot is pressed on the ground.
    """
    dtype = jnp.result_type(force_sensor)
    gravity_world = jnp.asarray([0.0, 0.0, -rc.GRAVITY_MPS2], dtype=dtype)
    if foot_rot_world is None:
        gravity_foot = jnp.broadcast_to(gravity_world, (rc.NUM_LEGS, 3))
    else:
        gravity_foot = jnp.einsum("lji,j->li", foot_rot_world, gravity_world)
    foot_weight = _const(rc.FOOT_MASS_KG, force_sensor)[:, None] * gravity_foot
    foot_com = _const(rc.FOOT_COM_FOOT, force_sensor)
    force = -force_sensor - foot_weight
    torque = -torque_sensor - jnp.cross(foot_com, foot_weight)
    return jnp.concatenate([force, torque], axis=-1)


def foot_generalized_force(wrench):
    """(2, 3) generalized foot force [Fz_n, tau_y_nm, tau_x_nm] per leg from ``ground_wrench``."""
    return jnp.stack([wrench[..., 2], wrench[..., 4], wrench[..., 3]], axis=-1)


def center_of_pressure(wrench, min_force_n=1.0):
    """(2, 2) centre of pressure (x, y) on the sole plane, foot frame (m), from ``ground_wrench``.

    Accounts for the sole being ``ANKLE_TO_SOLE_M`` below the ankle point; the vertical force is
    floored at ``min_force_n`` so an unloaded foot gives a finite (meaningless) value.
    """
    h = rc.ANKLE_TO_SOLE_M
    fx, fy, fz = wrench[..., 0], wrench[..., 1], wrench[..., 2]
    tx, ty = wrench[..., 3], wrench[..., 4]
    fz = jnp.maximum(fz, min_force_n)
    return jnp.stack([-(ty + h * fx) / fz, (tx - h * fy) / fz], axis=-1)
