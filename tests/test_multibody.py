"""The multibody ZMP of a plan (bhr6p_jax.planning.multibody) against C MuJoCo, and the preview
servo's second stage (GaitConfig.multibody_passes) that brings it onto the plan's ZMP."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from bhr6p_jax.planning import GaitConfig, make_plan
from bhr6p_jax.planning import multibody
from bhr6p_jax.robot import constants as rc

STATIC_TOL_M = 1e-5  # float32 kinematics against C MuJoCo's double-precision CoM
GAIT = GaitConfig(speed_kmh=4.09)
DURATION_S = 3.0


def test_a_standing_pose_has_its_zmp_at_the_centre_of_mass():
    plan = make_plan(GAIT, 0.2)
    # The plan's first pose, held: no body accelerates, so the ZMP is the CoM's ground projection.
    pelvis = jnp.broadcast_to(plan.pelvis_pos_m[0], (20, 3))
    ankles = jnp.broadcast_to(plan.ankle_pos_m[0], (20, 2, 3))
    zmp = np.asarray(multibody.multibody_zmp_m(pelvis, ankles, GAIT.control_dt_s))
    m = rc.load_model()
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(multibody.planned_qpos(plan.pelvis_pos_m[0], plan.ankle_pos_m[0],
                                                  jnp.asarray(m.qpos0, jnp.float32)))
    mujoco.mj_forward(m, d)
    com = d.subtree_com[0, :2]  # the world body's subtree: the whole robot
    np.testing.assert_allclose(zmp, np.broadcast_to(com, zmp.shape), atol=STATIC_TOL_M)


def _gap_rms_m(passes):
    gait = GaitConfig(speed_kmh=4.09, multibody_passes=passes)
    plan = make_plan(gait, DURATION_S)
    zmp = np.asarray(multibody.multibody_zmp_m(plan.pelvis_pos_m, plan.ankle_pos_m, gait.control_dt_s))
    walk = np.asarray(plan.time_s) > gait.stand_s
    return np.sqrt(np.mean((zmp - np.asarray(plan.zmp_plan_m))[walk] ** 2, axis=0))


def test_the_second_stage_puts_the_multibody_zmp_on_the_plan():
    cart_only, two_passes = _gap_rms_m(0), _gap_rms_m(2)
    # The legs' 12 kg make the cart-table plan's multibody ZMP centimetres off, mostly along x.
    assert cart_only[0] > 0.03
    np.testing.assert_array_less(two_passes, 0.25 * cart_only)


WALK_TOL_RMS_M = 2e-3  # finite differences of float32 kinematics against C MuJoCo's momenta (1.1 mm seen)


def _momentum_rates(plan, dt_s):
    """C MuJoCo's whole-body CoM (T, 3), linear momentum rate P' (T, 3) and angular momentum rate
    H' (T, 3) about the world origin over a plan's poses (rates by central differences), and the
    robot's mass."""
    """ZMP of the planned motion from C MuJoCo's whole-body linear and angular momentum: with the
    robot's CoM c, momentum P and angular momentum H about the world origin,
    p_x = (M g c_x - H'_y) / (P'_z + M g), p_y = (M g c_y + H'_x) / (P'_z + M g)."""
    m = rc.load_model()
    d = mujoco.MjData(m)
    qpos = np.asarray(jax.vmap(multibody.planned_qpos, in_axes=(0, 0, None))(
        plan.pelvis_pos_m, plan.ankle_pos_m, jnp.asarray(m.qpos0, jnp.float32)), float)
    root = m.jnt_bodyid[0]
    mass = m.body_subtreemass[root]
    com, lin, ang = [], [], []
    for i in range(len(qpos)):
        i0, i1 = max(i - 1, 0), min(i + 1, len(qpos) - 1)
        mujoco.mj_differentiatePos(m, d.qvel, (i1 - i0) * dt_s, qpos[i0], qpos[i1])
        d.qpos[:] = qpos[i]
        for fn in (mujoco.mj_kinematics, mujoco.mj_comPos, mujoco.mj_comVel, mujoco.mj_subtreeVel):
            fn(m, d)
        c, p = d.subtree_com[root].copy(), mass * d.subtree_linvel[root]
        com.append(c), lin.append(p), ang.append(d.subtree_angmom[root] + np.cross(c, p))
    com, lin_rate, ang_rate = np.array(com), np.gradient(np.array(lin), dt_s, axis=0), np.gradient(np.array(ang), dt_s, axis=0)
    return com, lin_rate, ang_rate, mass


def _momentum_zmp_m(plan, dt_s):
    """ZMP of the planned motion from C MuJoCo's whole-body linear and angular momentum: with the
    robot's CoM c, momentum P and angular momentum H about the world origin,
    p_x = (M g c_x - H'_y) / (P'_z + M g), p_y = (M g c_y + H'_x) / (P'_z + M g)."""
    com, lin_rate, ang_rate, mass = _momentum_rates(plan, dt_s)
    fz = lin_rate[:, 2] + mass * multibody.GRAVITY_M_S2
    return np.stack([(mass * multibody.GRAVITY_M_S2 * com[:, 0] - ang_rate[:, 1]) / fz,
                     (mass * multibody.GRAVITY_M_S2 * com[:, 1] + ang_rate[:, 0]) / fz], axis=-1)


def test_a_walking_plans_zmp_matches_c_mujocos_momentum_balance():
    plan = make_plan(GAIT, DURATION_S)
    zmp = np.asarray(multibody.multibody_zmp_m(plan.pelvis_pos_m, plan.ankle_pos_m, GAIT.control_dt_s))
    reference = _momentum_zmp_m(plan, GAIT.control_dt_s)
    walk = np.asarray(plan.time_s) > GAIT.stand_s
    err = (zmp - reference)[walk][2:-2]
    np.testing.assert_array_less(np.sqrt(np.mean(err ** 2, axis=0)), WALK_TOL_RMS_M)
    # The bodies' spin is a real part of it: the point masses alone are further off than that.
    r = multibody.body_com_positions_m(plan.pelvis_pos_m, plan.ankle_pos_m)
    acc = multibody._second_difference(r, GAIT.control_dt_s)
    mass = jnp.asarray(rc.load_model().body_mass, r.dtype)[None]
    lift = mass * (acc[..., 2] + multibody.GRAVITY_M_S2)
    points = np.asarray(jnp.sum(lift[..., None] * r[..., :2] - (mass * r[..., 2])[..., None] * acc[..., :2], axis=1)
                        / jnp.sum(lift, axis=1)[:, None])
    assert np.sqrt(np.mean((points - reference)[walk][2:-2, 0] ** 2)) > 3 * WALK_TOL_RMS_M


FORCE_TOL_RMS_N = 3.0  # second differences of float32 kinematics against C MuJoCo's momentum rate


def test_a_walking_plans_horizontal_force_is_c_mujocos_momentum_rate():
    plan = make_plan(GAIT, DURATION_S)
    force = np.asarray(multibody.horizontal_force_n(plan.pelvis_pos_m, plan.ankle_pos_m, GAIT.control_dt_s))
    _, lin_rate, _, mass = _momentum_rates(plan, GAIT.control_dt_s)
    walk = np.asarray(plan.time_s) > GAIT.stand_s
    err = (force - lin_rate[:, :2])[walk][2:-2]
    np.testing.assert_array_less(np.sqrt(np.mean(err ** 2, axis=0)), FORCE_TOL_RMS_N)
    # Not the cart table's M x_c'': the legs' accelerations are in it.
    cart = mass * np.asarray(multibody._second_difference(plan.com_pos_m[:, :2], GAIT.control_dt_s))
    assert np.sqrt(np.mean((force - cart)[walk][2:-2, 0] ** 2)) > 10 * FORCE_TOL_RMS_N
    assert rc.TOTAL_MASS_KG == pytest.approx(mass)
