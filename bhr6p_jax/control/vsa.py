"""Vertical step adjustment, VSA (the paper's Section III.B, Eq. 5-12).

Two parts:

* the **Nadir**: the height of the lowest of the swing foot's four sole
  corners above the support foot's sole, in a frame levelled by the IMU body
  orientation, from the joint encoders by exact forward kinematics
  (:func:`nadir_heights`, :func:`nadir_height`; Eq. 5-11);
* the **filter** of Eq. 12, an admittance from the height error to the ankle
  height adjustment, discretized exactly by zero-order hold
  (:func:`vsa_filter_step`), wrapped as a :class:`~bhr6p_jax.control.base.Controller`
  by :func:`vsa_controller`.

Sign (the paper prints Eq. 12 with the error ``h_min - Z^p_ankle``).  The
adjustment is *added* to the planned ankle height, and the Nadir is measured
from the encoders, so it includes that adjustment: with the printed error a
swing foot that is lower than planned would be lowered further, a positive
feedback.  Here the error is::

    e = H_rel - h_min,    H_rel_i = H_i - H_j  (j the other leg)

with ``H`` = ``Obs.ankle_height_planned_m``.  A planned support foot has
``H = 0``, so for the swing leg ``H_rel`` is its planned sole height above
the support sole, and a foot that is lower than planned (it will strike
early: a compressed support leg, a badly fitting support foot, a stair) gives
``e > 0`` and ``dz > 0``: the swing ankle is raised.  Using ``H_i - H_j``
rather than ``H_i`` treats each leg "as if it were swinging" without winding
up the support leg's filter by the swing leg's planned lift: for the support
leg the error is then (about) minus the swing leg's, zero on plan.  The
paper's ``Z^p_ankle`` is an ankle height while ``h_min`` is a sole height;
comparing sole with sole removes the constant ankle-to-sole offset.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax.numpy as jnp

from bhr6p_jax.control._filters import companion_zoh
from bhr6p_jax.control.base import ADJUSTMENT_SHAPE, N_LEGS, Controller, Obs
from bhr6p_jax.robot import constants, kinematics

ZEROPOINT_LOWEST_CORNER = "lowest_corner"
ZEROPOINT_SOLE_ORIGIN = "sole_origin"
ZEROPOINTS = (ZEROPOINT_LOWEST_CORNER, ZEROPOINT_SOLE_ORIGIN)

DZ_LIMIT_M = 0.02  # ankle adjustment clamp of the public BHR-6P walking code


# --------------------------------------------------------------------------
# Nadir (Eq. 5-11)
# --------------------------------------------------------------------------


def _vertical_row(body_quat):
    """Third row of the body-to-world rotation of a (w, x, y, z) quaternion.

    Only heights matter, so the yaw of the IMU drops out: ``z_world = row @ p``
    for any vector ``p`` in the pelvis frame (the ``imu`` site sits in the
    pelvis with the pelvis's orientation).
    """
    return kinematics.quat_to_rot(body_quat / jnp.linalg.norm(body_quat))[2]


def sole_points_pelvis(joint_pos_rad):
    """Sole corners and sole origins of both feet in the pelvis frame.

    Eq. 8 and Eq. 11 with the exact transforms: each foot's pose ``T_A`` from
    forward kinematics of its six encoder angles, applied to the sole
    geometry matrix ``I`` (corners (a, d), (a, -b), (-c, -b), (-c, d) on the
    sole plane, ``constants.SOLE_CORNERS_FOOT``).

    Args:
      joint_pos_rad: (2, 6) leg joint angles, left then right.

    Returns:
      corners (2, 4, 3) and sole origins (2, 3), metres, pelvis frame; the
      sole origin is the point of the sole plane straight below the ankle
      point along the foot's z axis (the paper's point ``h_ankle`` below the
      support ankle, Eq. 10).
    """
    sole_foot = jnp.asarray(constants.SOLE_CORNERS_FOOT, dtype=joint_pos_rad.dtype)
    corners, origins = [], []
    for leg in range(N_LEGS):
        ankle, rot = kinematics.leg_fk(joint_pos_rad[leg], leg)
        corners.append(ankle + sole_foot[leg] @ rot.T)
        origins.append(ankle - rot[:, 2] * constants.ANKLE_TO_SOLE_M)
    return jnp.stack(corners), jnp.stack(origins)


def nadir_heights(body_quat, joint_pos_rad, zeropoint: str = ZEROPOINT_LOWEST_CORNER):
    """Nadir height of each foot taken as the swing foot, the other as support.

    Eq. 5-11, computed exactly.  With ``R_B`` the body orientation from the
    IMU and ``p`` pelvis-frame points from forward kinematics of the
    encoders, the height of a point above another in the levelled frame is
    ``e_z' R_B (p - p0)``.  For leg ``i`` as swing and ``j = 1 - i`` as
    support::

        h_min_i = min_k e_z' R_B (p_corner[i, k] - p_zero[j])

    with ``p_zero[j]`` the Zeropoint of the support foot.

    Relation to Eq. 7-10.  The paper needs the support foot orientation
    ``O_A.sup`` and approximates it by adding the ankle pitch/roll and hip
    adjustment angles to the IMU pitch/roll (Eq. 7, valid for ankle roll
    below about 10 deg), then chains support sole -> support ankle -> hip ->
    swing ankle -> swing sole (Eq. 8-10) rotated by ``R_foot.sup``.  Rotating
    that chain by the exact support foot orientation
    ``R_foot.sup = R_B R_pelvis_foot(q_sup)`` (all six support encoders)
    makes the support-leg rotations cancel: every link is expressed in the
    pelvis frame by forward kinematics and rotated by ``R_B`` alone, which is
    what is done here.  The swing foot orientation of Eq. 11,
    ``R_foot.swi = R_B R_pelvis_foot(q_swi)``, is likewise exact.  No
    small-angle or pitch/roll decoupling assumption remains; the support
    foot orientation enters only through the Zeropoint, and IMU yaw drops
    out.  Errors left: IMU attitude, encoder and link-length errors.

    Zeropoint.  ``"lowest_corner"`` (default): the lowest support corner.  A
    position-controlled foot that is tilted on the ground (rolled onto an
    edge by compliance, or on a bump) touches the ground with its lowest
    point, so on locally flat ground that corner *is* the ground level and
    ``h_min`` is the swing foot's clearance above it; when the support sole
    is flat, all corners and the sole origin have the same height and the
    two choices agree.  ``"sole_origin"``: the sole point below the support
    ankle, the paper's Eq. 10; a support roll of 5 deg raises it about
    9 mm (0.1 m edge distance) above the contact, half the 0.02 m clamp.

    No Python branching on traced values: ``jax.vmap`` and ``jax.grad`` go
    through (the gradient of ``min`` reaches the lowest corner).

    Args:
      body_quat: (4,) pelvis orientation (w, x, y, z), IMU.
      joint_pos_rad: (2, 6) leg encoders, left then right.
      zeropoint: ``"lowest_corner"`` or ``"sole_origin"`` (static).

    Returns:
      (2,) ``h_min_m``: [left as swing over right sole, right over left].
    """
    if zeropoint not in ZEROPOINTS:
        raise ValueError(f"zeropoint must be one of {ZEROPOINTS}, got {zeropoint!r}")
    corners, origins = sole_points_pelvis(joint_pos_rad)
    up = _vertical_row(body_quat.astype(corners.dtype))
    corner_z = corners @ up  # (2, 4)
    lowest = jnp.min(corner_z, axis=1)
    zero = lowest if zeropoint == ZEROPOINT_LOWEST_CORNER else origins @ up
    return lowest - zero[::-1]


def nadir_height(
    body_quat, joint_pos_rad, swing_leg, zeropoint: str = ZEROPOINT_LOWEST_CORNER
):
    """Nadir height ``h_min_m`` (Eq. 11) of the swing foot above the support sole.

    Args:
      body_quat: (4,) pelvis orientation (w, x, y, z), IMU.
      joint_pos_rad: (2, 6) leg encoders.
      swing_leg: 0 (left) or 1 (right), or a weight in [0, 1] (traced is fine)
        blending the two: ``(1 - w) h_min[left] + w h_min[right]``.
      zeropoint: see :func:`nadir_heights`.

    Returns:
      () height in metres.
    """
    h = nadir_heights(body_quat, joint_pos_rad, zeropoint)
    w = jnp.asarray(swing_leg, dtype=h.dtype)
    return (1.0 - w) * h[0] + w * h[1]


# --------------------------------------------------------------------------
# Filter (Eq. 12)
# --------------------------------------------------------------------------


class VsaParams(NamedTuple):
    """Gains of Eq. 12, ``dz(s) = (kp1 + kd1 s) / (kp2 + kd2 s + m2 s^2) e(s)``.

    Read as an admittance: a virtual force ``kp1 e + kd1 de/dt`` (N, with
    ``kp1`` in N/m, ``kd1`` in N s/m) drives a mass ``m2`` (kg) on a spring
    ``kp2`` (N/m) and damper ``kd2`` (N s/m) whose displacement is ``dz``.
    Only ratios matter (scaling all five changes nothing); ``kp2 > 0`` and
    ``m2 > 0`` are required.  ``clamp_z_m`` (m) clamps the output to ``±clamp_z_m``.

    Defaults: DC gain kp1/kp2 = 0.8; poles a double root at
    -sqrt(kp2/m2) = -30 rad/s (critically damped, time constant 33 ms);
    zero at -kp1/kd1 = -60 rad/s (17 ms) for a little lead; the step
    response rises monotonically (no overshoot).  Closed through the encoders (the
    Nadir sees the adjustment; with ``K_H = 1`` and ideal servos) the loop
    is ``m2 s^2 + (kd2 + kd1) s + (kp2 + kp1)``: poles -36 +- 18j rad/s,
    and a constant height disturbance is compensated by the share
    kp1/(kp1 + kp2) = 0.44.
    """

    kp1: jnp.ndarray = jnp.asarray(720.0)
    kd1: jnp.ndarray = jnp.asarray(12.0)
    kp2: jnp.ndarray = jnp.asarray(900.0)
    kd2: jnp.ndarray = jnp.asarray(60.0)
    m2: jnp.ndarray = jnp.asarray(1.0)
    clamp_z_m: jnp.ndarray = jnp.asarray(DZ_LIMIT_M)


def _coefficients(params: VsaParams):
    p = jnp.asarray(params.kp2)
    dtype = jnp.result_type(p, jnp.float32)
    gains = (params.kp1, params.kd1, params.kp2, params.kd2, params.m2)
    return tuple(jnp.asarray(v, dtype) for v in gains)


def vsa_state_space(params: VsaParams):
    """Continuous realization ``x' = A x + B e``, ``dz = C x`` of Eq. 12.

    ``x = [y, y']`` with ``m2 y'' + kd2 y' + kp2 y = kp2 e`` (``y`` is the
    error low-passed at unit DC gain, metres) and
    ``dz = (kp1 y + kd1 y') / kp2``, so ``A = [[0, 1], [-a0, -a1]]``,
    ``B = [0, a0]'`` with ``a0 = kp2/m2``, ``a1 = kd2/m2``.
    """
    kp1, kd1, kp2, kd2, m2 = _coefficients(params)
    a0, a1 = kp2 / m2, kd2 / m2
    zero, one = jnp.zeros_like(a0), jnp.ones_like(a0)
    a = jnp.stack([jnp.stack([zero, one]), jnp.stack([-a0, -a1])])
    b = jnp.stack([zero, a0])[:, None]
    c = jnp.stack([kp1 / kp2, kd1 / kp2])
    return a, b, c


# |disc| dt^2 below this: Taylor series of cosh/sinhc (4-5 terms, error < 2e-7).
def vsa_discretize(params: VsaParams, dt_s):
    """Exact zero-order-hold ``(A_d (2, 2), B_d (2,), C (2,))`` of Eq. 12.

    ``A_d = exp(A dt)`` in closed form (:func:`~bhr6p_jax.control._filters.companion_zoh`,
    the same exact update the admittance and balance filters use), and
    ``B_d = (A_d - I) A^-1 B = [1 - A_d[0, 0], -A_d[1, 0]]`` because
    ``A^-1 B = [-1, 0]'``: the DC gain ``C (I - A_d)^-1 B_d = kp1/kp2`` holds
    by construction.  A 2x2 closed form rather than a block matrix
    exponential: in float32 the scaling-and-squaring exponential of this
    non-normal companion matrix errs by up to 1 % of its largest entry at
    stiff settings (``kp2/m2 = 1e6`` at 4 ms), a few percent in the step
    response; the closed form keeps float32 precision (about 1e-7 relative)
    for any stable setting and period, and costs a few ``exp``.
    Requires ``kp2 > 0``, ``m2 > 0``, ``kd2 >= 0``.
    """
    kp1, kd1, kp2, kd2, m2 = _coefficients(params)
    a0, a1 = kp2 / m2, kd2 / m2
    phi, gamma = companion_zoh(a0[None], a1[None], jnp.asarray(dt_s, a0.dtype))
    ad = phi[0]
    bd = a0 * gamma[0]  # the filter state is normalized to unit DC gain
    c = jnp.stack([kp1 / kp2, kd1 / kp2])
    return ad, bd, c


def vsa_filter_step(params: VsaParams, x, e_m, dt_s):
    """One exact ZOH step of Eq. 12 for any leading batch of filters.

    The error ``e_m`` is held over the period; the returned adjustment is the
    continuous response at the end of the period, so from ``x = 0`` with a
    constant error the k-th output equals the step response at ``k dt``.

    Args:
      params: :class:`VsaParams`.
      x: (..., 2) filter state.
      e_m: (...) height error, metres (sign: see the module docstring).
      dt_s: period, seconds.

    Returns:
      (dz_m (...), unclamped; x_next (..., 2)).
    """
    ad, bd, c = vsa_discretize(params, dt_s)
    x_next = x @ ad.T + e_m[..., None] * bd
    return x_next @ c, x_next


# --------------------------------------------------------------------------
# Controller
# --------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class VsaConfig:
    """Static configuration of the VSA controller.

    Attributes:
      zeropoint: support sole reference of the Nadir, see :func:`nadir_heights`.
    """

    zeropoint: str = ZEROPOINT_LOWEST_CORNER

    def __post_init__(self):
        if self.zeropoint not in ZEROPOINTS:
            raise ValueError(f"zeropoint must be one of {ZEROPOINTS}, got {self.zeropoint!r}")


class VsaState(NamedTuple):
    x: jnp.ndarray  # (2, 2) per leg filter state [y_m, y_dot_m_s]


def vsa_controller(cfg: VsaConfig = VsaConfig()) -> Controller:
    """VSA as a :class:`Controller`; adjustment (2, 3) = per leg ``[dz_m, 0, 0]``.

    Each leg's VSA runs as if that leg were swinging, the other leg being the
    support (the hierarchy weights it by ``K_H``): error
    ``e_i = (H_i - H_j) - h_min_i`` (module docstring), filtered by Eq. 12
    discretized at ``dt_s``, clamped to ``+- params.clamp_z_m``.
    """

    def init(params: VsaParams) -> VsaState:
        dtype = jnp.result_type(jnp.asarray(params.kp2), jnp.float32)
        return VsaState(x=jnp.zeros((N_LEGS, 2), dtype))

    def step(params: VsaParams, state: VsaState, obs: Obs, dt_s):
        h_min = nadir_heights(obs.body_quat, obs.joint_pos_rad, cfg.zeropoint)
        # The planned sole heights above the ground each plan is referred to (0 on the flat plan).
        h_plan = obs.ankle_height_planned_m
        if obs.ground_offset_m is not None:
            h_plan = h_plan + obs.ground_offset_m
        h_plan = h_plan.astype(h_min.dtype)
        err = (h_plan - h_plan[::-1]) - h_min
        dz, x = vsa_filter_step(params, state.x, err.astype(state.x.dtype), dt_s)
        limit = jnp.asarray(params.clamp_z_m).astype(dz.dtype)
        dz = jnp.clip(dz, -limit, limit)
        adjustment = jnp.zeros(ADJUSTMENT_SHAPE, dz.dtype).at[:, 0].set(dz)
        return adjustment, VsaState(x=x)

    return Controller(init=init, step=step)
