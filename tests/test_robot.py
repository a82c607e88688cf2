"""Robot model, constants and kinematics against C MuJoCo (the reference)."""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from bhr6p_jax.robot import constants as rc
from bhr6p_jax.robot import kinematics as kin

FK_TOL_M = 1e-5  # float32 FK vs float64 mj_kinematics, positions (m) and rotation entries
IK_POSE_TOL_X64 = 1e-6  # IK -> FK round trip in float64, m and rotation entries
IK_POSE_TOL_F32 = 1e-5  # the same in float32
IK_ANGLE_TOL_X64 = 1e-6  # recovered joint angles (rad), float64
IK_ANGLE_TOL_F32 = 2e-3  # float32: acos near a stretched knee loses digits
IK_SAMPLES = 200

# MJX (float32) vs C MuJoCo (float64), 50 steps from the stand keyframe through the landing.
SENSOR_STEPS = 50
SENSOR_TOL = {  # about 10x the worst difference seen on CPU
    "left_force": 0.2,  # N, on ~210 N
    "right_force": 0.2,
    "left_torque": 0.005,  # N m
    "right_torque": 0.005,
    "body_quat": 2e-6,
    "body_gyro": 1e-4,  # rad/s
    "body_accel": 0.01,  # m/s^2
}

STAND_TIME_S = 2.0
STAND_TILT_TOL_RAD = 0.02
STAND_HEIGHT_TOL_M = 0.005
STAND_FOOT_SLIP_TOL_M = 1e-3
WEIGHT_TOL_REL = 0.005  # sum of ground Fz vs m g while standing still
WRENCH_VS_CONTACT_TOL = 0.05  # N and N m: ground_wrench vs summed contact forces, standing
CONTACT_ZMP_TOL_M = 1e-4  # float32 MJX cfrc_ext against double-precision contact forces

# Joint ranges sampled for the IK round trip: inside the limits, knee clear of full stretch.
IK_Q_LOW = np.array([-0.6, -0.5, -2.0, 0.2, -1.0, -0.5])
IK_Q_HIGH = np.array([0.6, 0.5, 0.7, 2.3, 1.0, 0.5])


@pytest.fixture(scope="module")
def model():
    return rc.load_model()


@pytest.fixture(scope="module")
def stand_run(model):
    """C MuJoCo, servos holding the stand keyframe for STAND_TIME_S; per-step records."""
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, rc.STAND_KEY_ID)
    allowed = set(rc.SOLE_GEOM_IDS.ravel()) | {rc.FLOOR_GEOM_ID}  # the edges touch course boxes only
    contact_geoms = set()
    pelvis_z, tilt = [], []
    ankle_xy0 = None
    for _ in range(int(round(STAND_TIME_S / model.opt.timestep))):
        mujoco.mj_step(model, data)
        for c in data.contact[: data.ncon]:
            contact_geoms |= {int(c.geom1), int(c.geom2)}
        pelvis_z.append(data.qpos[rc.ROOT_QPOS_ADR + 2])
        up = data.xmat[rc.PELVIS_BODY_ID].reshape(3, 3)[:, 2]
        tilt.append(np.arccos(np.clip(up[2], -1.0, 1.0)))
        if ankle_xy0 is None:
            ankle_xy0 = data.site_xpos[rc.FT_SITE_IDS, :2].copy()
    return dict(data=data, allowed=allowed, contact_geoms=contact_geoms,
                pelvis_z=np.array(pelvis_z), tilt=np.array(tilt), ankle_xy0=ankle_xy0)


def _world_targets(q, pelvis_pos, pelvis_rpy, leg):
    pelvis_rot = kin.rpy_to_rot(pelvis_rpy)
    ankle, foot = kin.leg_fk(q, leg)
    return pelvis_rot, pelvis_pos + pelvis_rot @ ankle, pelvis_rot @ foot


def _round_trip(q, pelvis_pos, pelvis_rpy, leg):
    pelvis_rot, ankle_w, foot_w = _world_targets(q, pelvis_pos, pelvis_rpy, leg)
    q_ik = kin.leg_ik(pelvis_pos, pelvis_rot, ankle_w, foot_w, leg)
    _, ankle_w2, foot_w2 = _world_targets(q_ik, pelvis_pos, pelvis_rpy, leg)
    pose_err = jnp.maximum(jnp.max(jnp.abs(ankle_w2 - ankle_w)), jnp.max(jnp.abs(foot_w2 - foot_w)))
    return pose_err, jnp.max(jnp.abs(q_ik - q))


def _ik_samples(seed, dtype):
    rng = np.random.default_rng(seed)
    q = rng.uniform(IK_Q_LOW, IK_Q_HIGH, (IK_SAMPLES, 6))
    pelvis_pos = rng.normal(size=(IK_SAMPLES, 3))
    pelvis_rpy = rng.uniform(-0.5, 0.5, (IK_SAMPLES, 3))
    return [jnp.asarray(x, dtype) for x in (q, pelvis_pos, pelvis_rpy)]


def test_model_follows_conventions(model):
    assert model.nu == 12 and model.nq == 7 + 12 and model.nv == 6 + 12
    for leg in range(2):
        for j in range(6):
            name = rc.JOINT_NAMES[leg][j]
            assert model.actuator(rc.LEG_ACTUATOR_IDS[leg, j]).name == name
            assert model.actuator_trnid[rc.LEG_ACTUATOR_IDS[leg, j], 0] == rc.LEG_JOINT_IDS[leg, j]
    assert rc.JOINT_NAMES[0][0] == "left_hip_yaw" and rc.JOINT_NAMES[1][5] == "right_ankle_roll"
    np.testing.assert_allclose(rc.HIP_OFFSET_PELVIS,
                               [[0.032, 0.075, -0.127], [0.032, -0.075, -0.127]])
    assert rc.THIGH_LENGTH_M == pytest.approx(0.330) and rc.SHANK_LENGTH_M == pytest.approx(0.330)
    assert rc.ANKLE_TO_SOLE_M == pytest.approx(0.112)
    assert rc.STRAIGHT_PELVIS_HEIGHT_M == pytest.approx(0.899)
    np.testing.assert_allclose(rc.SOLE_A_M, 0.155)
    np.testing.assert_allclose(rc.SOLE_C_M, 0.115)
    np.testing.assert_allclose(rc.SOLE_D_M, [0.100, 0.060])
    np.testing.assert_allclose(rc.SOLE_B_M, [0.060, 0.100])
    np.testing.assert_allclose(rc.SOLE_CORNERS_FOOT[:, :, 2], -0.112)
    # Radians: the knee range would be 2.4 degrees if the compiler read degrees.
    np.testing.assert_allclose(rc.LEG_JOINT_RANGE_RAD[:, 3], [[-0.05, 2.4]] * 2)
    act = rc.LEG_ACTUATOR_IDS.ravel()
    np.testing.assert_allclose(model.actuator_ctrlrange[act],
                               model.jnt_range[rc.LEG_JOINT_IDS.ravel()])
    np.testing.assert_allclose(model.actuator_gainprm[act, 0], 3000.0)
    np.testing.assert_allclose(model.actuator_biasprm[act, 1:3], [[-3000.0, -30.0]] * 12)
    np.testing.assert_allclose(model.actuator_forcerange[act], [[-250.0, 250.0]] * 12)
    assert model.actuator_forcelimited[act].all() and model.actuator_ctrllimited[act].all()
    dofs = rc.LEG_QVEL_ADR.ravel()
    np.testing.assert_allclose(model.dof_armature[dofs], 0.2)
    np.testing.assert_allclose(model.dof_damping[dofs], 2.0)
    assert model.opt.timestep == pytest.approx(0.002)
    assert model.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON and model.opt.iterations == 2


def test_only_soles_collide(model):
    robot = model.geom_bodyid != 0
    sole = np.zeros(model.ngeom, bool)
    sole[rc.SOLE_GEOM_IDS.ravel()] = True
    edge = np.zeros(model.ngeom, bool)
    edge[rc.SOLE_EDGE_GEOM_IDS.ravel()] = True
    assert (model.geom_contype[robot & ~sole & ~edge] == 0).all()
    assert (model.geom_conaffinity[robot] == 0).all()
    assert (model.geom_contype[sole] == 1).all()
    assert (model.geom_contype[edge] == 2).all()  # course boxes only: not the floor (conaffinity 1)
    np.testing.assert_allclose(model.geom_size[sole, 0], rc.SOLE_SPHERE_RADIUS_M)
    floor = rc.FLOOR_GEOM_ID
    assert model.geom_contype[floor] == 0 and model.geom_conaffinity[floor] == 1


def test_mass_height_com(model):
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)  # qpos0: legs straight, soles on the floor
    assert rc.TOTAL_MASS_KG == pytest.approx(45.0, abs=0.5)
    legs = sum(model.body_subtreemass[model.body(f"{s}_hip_yaw_link").id] for s in rc.LEG_NAMES)
    assert legs == pytest.approx(12.0, abs=1.0)
    assert data.site_xpos[rc.HEAD_TOP_SITE_ID, 2] == pytest.approx(1.6, abs=0.01)
    assert 0.78 <= data.subtree_com[rc.PELVIS_BODY_ID, 2] <= 0.82
    trunk_com_above_pelvis = model.body_ipos[rc.PELVIS_BODY_ID, 2]
    assert 0.01 <= trunk_com_above_pelvis <= 0.1
    sole_bottoms = data.geom_xpos[rc.SOLE_GEOM_IDS.ravel(), 2] - rc.SOLE_SPHERE_RADIUS_M
    np.testing.assert_allclose(sole_bottoms, 0.0, atol=1e-9)


def test_leg_fk_matches_mujoco(model):
    data = mujoco.MjData(model)
    rng = np.random.default_rng(1)
    fk = jax.jit(jax.vmap(lambda q: [(*kin.leg_fk(q[leg], leg), kin.sole_corners_fk(q[leg], leg))
                                     for leg in range(2)]))
    lo, hi = rc.LEG_JOINT_RANGE_RAD[..., 0], rc.LEG_JOINT_RANGE_RAD[..., 1]
    qs = rng.uniform(lo, hi, (20, 2, 6))
    out = fk(jnp.asarray(qs, jnp.float32))
    for i, q in enumerate(qs):
        data.qpos[:] = rc.STAND_QPOS
        data.qpos[rc.ROOT_QPOS_ADR:rc.ROOT_QPOS_ADR + 3] = rng.normal(size=3)
        quat = rng.normal(size=4)
        data.qpos[rc.ROOT_QPOS_ADR + 3:rc.ROOT_QPOS_ADR + 7] = quat / np.linalg.norm(quat)
        data.qpos[rc.LEG_QPOS_ADR] = q
        mujoco.mj_kinematics(model, data)
        p_pelvis = data.xpos[rc.PELVIS_BODY_ID]
        r_pelvis = data.xmat[rc.PELVIS_BODY_ID].reshape(3, 3)
        for leg in range(2):
            ankle, foot, corners = (np.asarray(x[i]) for x in out[leg])
            site = rc.FT_SITE_IDS[leg]
            np.testing.assert_allclose(ankle, r_pelvis.T @ (data.site_xpos[site] - p_pelvis),
                                       atol=FK_TOL_M)
            mj_foot = data.xmat[rc.FOOT_BODY_IDS[leg]].reshape(3, 3)
            np.testing.assert_allclose(foot, r_pelvis.T @ mj_foot, atol=FK_TOL_M)
            mj_corners = (data.site_xpos[rc.SOLE_CORNER_SITE_IDS[leg]] - p_pelvis) @ r_pelvis
            np.testing.assert_allclose(corners, mj_corners, atol=FK_TOL_M)


@pytest.mark.parametrize("leg", [0, 1])
def test_ik_fk_round_trip_float64(leg):
    with jax.enable_x64(True):
        q, pos, rpy = _ik_samples(10 + leg, jnp.float64)
        pose_err, q_err = jax.jit(jax.vmap(lambda a, b, c: _round_trip(a, b, c, leg)))(q, pos, rpy)
        assert float(pose_err.max()) < IK_POSE_TOL_X64
        assert float(q_err.max()) < IK_ANGLE_TOL_X64


def test_ik_fk_round_trip_float32():
    for leg in range(2):
        q, pos, rpy = _ik_samples(20 + leg, jnp.float32)
        pose_err, q_err = jax.jit(jax.vmap(lambda a, b, c: _round_trip(a, b, c, leg)))(q, pos, rpy)
        assert float(pose_err.max()) < IK_POSE_TOL_F32
        assert float(q_err.max()) < IK_ANGLE_TOL_F32


def test_ik_unreachable_is_stretched_and_differentiable():
    eye = jnp.eye(3)

    def knee(z):
        ankle = jnp.asarray([0.032, 0.075, 0.0]) + jnp.asarray([0.0, 0.0, 1.0]) * z
        return kin.leg_ik(jnp.zeros(3), eye, ankle, eye, 0)[3]

    # Straight below the hip the leg is fully stretched at z = -(0.127 + 0.66) = -0.787 m.
    zs = jnp.asarray([-0.5, -0.786, -0.787, -0.79, -2.0])
    knees, grads = jax.jit(jax.vmap(jax.value_and_grad(knee)))(zs)
    q_far = jax.jit(kin.leg_ik, static_argnums=4)(
        jnp.zeros(3), eye, jnp.asarray([0.1, 0.075, -2.0]), eye, 0)
    assert bool(jnp.all(jnp.isfinite(q_far))) and 0.0 <= float(q_far[3]) < 0.05
    assert bool(jnp.all(jnp.isfinite(grads)))
    assert 0.0 <= float(knees[-1]) < 0.05


def test_mjx_sensors_match_c(model):
    mx = mjx.put_model(model)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, rc.STAND_KEY_ID)
    mujoco.mj_forward(model, data)
    dx = mjx.put_data(model, data)
    step = jax.jit(mjx.step)
    worst = dict.fromkeys(SENSOR_TOL, 0.0)
    for _ in range(SENSOR_STEPS):
        dx = step(mx, dx)
        mujoco.mj_step(model, data)
        sd = np.asarray(dx.sensordata)
        for name in SENSOR_TOL:
            sl = slice(rc.SENSOR_ADR[name], rc.SENSOR_ADR[name] + rc.SENSOR_DIM[name])
            worst[name] = max(worst[name], float(np.abs(sd[sl] - data.sensordata[sl]).max()))
    assert data.ncon == 8
    for name, tol in SENSOR_TOL.items():
        assert worst[name] < tol, (name, worst[name])


def test_stands_on_soles_only(stand_run):
    assert stand_run["contact_geoms"] <= stand_run["allowed"]
    assert stand_run["data"].ncon == 8
    assert stand_run["tilt"].max() < STAND_TILT_TOL_RAD
    np.testing.assert_allclose(stand_run["pelvis_z"], rc.STAND_PELVIS_HEIGHT_M,
                               atol=STAND_HEIGHT_TOL_M)
    slip = stand_run["data"].site_xpos[rc.FT_SITE_IDS, :2] - stand_run["ankle_xy0"]
    assert np.abs(slip).max() < STAND_FOOT_SLIP_TOL_M


def _contact_wrench_on_foot(model, data, leg):
    """Summed contact wrench on a foot, foot frame, about the ankle point (ground truth)."""
    foot, site = rc.FOOT_BODY_IDS[leg], rc.FT_SITE_IDS[leg]
    rot, origin = data.site_xmat[site].reshape(3, 3), data.site_xpos[site]
    wrench = np.zeros(6)
    for i in range(data.ncon):
        con = data.contact[i]
        bodies = model.geom_bodyid[[con.geom1, con.geom2]]
        if foot not in bodies:
            continue
        f6 = np.zeros(6)
        mujoco.mj_contactForce(model, data, i, f6)
        force = con.frame.reshape(3, 3).T @ f6[:3]  # on geom2, world frame
        if bodies[0] == foot:
            force = -force
        wrench[:3] += rot.T @ force
        wrench[3:] += rot.T @ np.cross(con.pos - origin, force)
    return wrench


def test_contact_zmp_is_the_pressure_centre_of_the_contact_forces(model, stand_run):
    """``sim.engine.contact_zmp`` (from MJX's ``cfrc_ext``) against the centre of pressure of C
    MuJoCo's contact forces on the soles, each foot's on its sole plane."""
    from bhr6p_jax.sim.engine import contact_zmp

    data = stand_run["data"]
    num, fz_tot = np.zeros(2), 0.0
    for leg in range(2):
        w = _contact_wrench_on_foot(model, data, leg)
        rot, a = data.site_xmat[rc.FT_SITE_IDS[leg]].reshape(3, 3), data.site_xpos[rc.FT_SITE_IDS[leg]]
        f_w, t_w = rot @ w[:3], rot @ w[3:]
        h = rc.ANKLE_TO_SOLE_M
        num += np.array([a[0] * f_w[2] - t_w[1] - h * f_w[0], a[1] * f_w[2] + t_w[0] - h * f_w[1]])
        fz_tot += f_w[2]
    zmp = np.asarray(contact_zmp(mjx.put_data(model, data)))
    np.testing.assert_allclose(zmp, num / fz_tot, atol=CONTACT_ZMP_TOL_M)


def test_ground_wrench_sign_and_weight(model, stand_run):
    data = stand_run["data"]
    force = data.sensordata[rc.FORCE_SENSOR_IDX]
    torque = data.sensordata[rc.TORQUE_SENSOR_IDX]
    assert (force[:, 2] < 0).all()  # raw MuJoCo: the ankle link pushes the foot down
    foot_rot = data.xmat[rc.FOOT_BODY_IDS].reshape(2, 3, 3)
    wrench = np.asarray(kin.ground_wrench(jnp.asarray(force), jnp.asarray(torque),
                                          jnp.asarray(foot_rot)))
    level = np.asarray(kin.ground_wrench(jnp.asarray(force), jnp.asarray(torque)))
    for leg in range(2):
        np.testing.assert_allclose(wrench[leg], _contact_wrench_on_foot(model, data, leg),
                                   atol=WRENCH_VS_CONTACT_TOL)
    assert wrench[:, 2].sum() == pytest.approx(rc.ROBOT_WEIGHT_N, rel=WEIGHT_TOL_REL)
    assert level[:, 2].sum() == pytest.approx(rc.ROBOT_WEIGHT_N, rel=WEIGHT_TOL_REL)
    gen = np.asarray(kin.foot_generalized_force(jnp.asarray(wrench)))
    np.testing.assert_allclose(gen, wrench[:, [2, 4, 3]])
    cop = np.asarray(kin.center_of_pressure(jnp.asarray(wrench)))
    assert (cop[:, 0] < rc.SOLE_A_M).all() and (cop[:, 0] > -rc.SOLE_C_M).all()
    assert (cop[:, 1] < rc.SOLE_D_M).all() and (cop[:, 1] > -rc.SOLE_B_M).all()
