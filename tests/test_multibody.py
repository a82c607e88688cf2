"""The multibody ZMP of a plan (bhr6p_jax.planning.multibody) against C MuJoCo, and the preview
servo's second stage (GaitConfig.multibody_passes) that brings it onto the plan's ZMP."""
import jax.numpy as jnp
import mujoco
import numpy as np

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
