"""Vertical step adjustment: the Nadir against C MuJoCo, the Eq. 12 filter against scipy."""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
import scipy.linalg
import scipy.signal

from bhr6p_jax.control import vsa
from bhr6p_jax.control.base import ADJUSTMENT_SHAPE, Obs
from bhr6p_jax.robot import constants as rc
from bhr6p_jax.robot import kinematics

NADIR_TOL_M = 2e-6  # float32 kinematics vs C MuJoCo (float64), lever arms up to ~1 m
DC_GAIN_RTOL = 1e-4
STEP_RESPONSE_ATOL = 5e-6  # per unit step, float32 ZOH vs the analytic response
STIFF_STEP_RESPONSE_ATOL = 1e-5
ZOH_RTOL = 5e-5  # float32 closed-form exp(A dt) vs float64 scipy expm, relative to the largest entry
SIGN_MIN_DZ_M = 1e-4  # a 1 cm height error must move the ankle at least this far in 20 ms

DT_S = 0.004
N_POSES = 48
MAX_TILT_RAD = np.deg2rad(15.0)

STIFF_SETTINGS = {
    # omega_n = 1000 rad/s, critically damped: omega_n dt = 4.
    "fast_poles": vsa.VsaParams(*map(jnp.asarray, (5e5, 1e3, 1e6, 2e3, 1.0))),
    # Lightly damped at omega_n = 1000 rad/s (zeta 0.025): aliased, still exact at the samples.
    "ringing": vsa.VsaParams(*map(jnp.asarray, (8e5, 0.0, 1e6, 50.0, 1.0))),
    # Tiny mass: a pole at -6e5 rad/s next to one at -15 rad/s.
    "tiny_mass": vsa.VsaParams(*map(jnp.asarray, (720.0, 12.0, 900.0, 60.0, 1e-4))),
}


# ---------------------------------------------------------------- shared compiled functions


@functools.partial(jax.jit, static_argnames="n_steps")
def step_response(params, dt_s, n_steps: int):
    """Unclamped filter output for a unit error held from t = 0, samples at dt .. n dt."""

    def body(x, _):
        dz, x = vsa.vsa_filter_step(params, x, jnp.ones(()), dt_s)
        return x, dz

    _, dz = jax.lax.scan(body, jnp.zeros(2), None, length=n_steps)
    return dz


nadir_heights_batch = jax.jit(
    jax.vmap(vsa.nadir_heights, in_axes=(0, 0, None)), static_argnums=2)

CONTROLLER = vsa.vsa_controller(vsa.VsaConfig())


@functools.partial(jax.jit, static_argnames="n_steps")
def run_controller(params, obs, n_steps: int):
    """Controller outputs (n, 2, 3) for a constant observation."""

    def body(state, _):
        adj, state = CONTROLLER.step(params, state, obs, DT_S)
        return state, adj

    _, adj = jax.lax.scan(body, CONTROLLER.init(params), None, length=n_steps)
    return adj


def analytic_step(params, t_s):
    p = [float(v) for v in params[:5]]
    kp1, kd1, kp2, kd2, m2 = p
    num = np.trim_zeros([kd1, kp1], "f")
    _, y = scipy.signal.step((num, [m2, kd2, kp2]), T=np.concatenate([[0.0], t_s]))
    return y[1:]


def rpy_quat(roll, pitch, yaw):
    """(w, x, y, z) of R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch),
                              np.cos(yaw), np.sin(yaw))
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (rz @ ry @ rx).reshape(-1))
    return quat


def make_obs(body_quat, joint_pos_rad, height_planned_m):
    z2, z23 = jnp.zeros(2), jnp.zeros((2, 3))
    return Obs(wrench=z23, wrench_des=z23,
               ankle_height_planned_m=jnp.asarray(height_planned_m, jnp.float32),
               ankle_pos_planned_m=z23, support_planned=z2,
               body_quat=jnp.asarray(body_quat, jnp.float32),
               gyro_rad_s=jnp.zeros(3), joint_pos_rad=jnp.asarray(joint_pos_rad, jnp.float32),
               weight_n=jnp.asarray(rc.ROBOT_WEIGHT_N), time_s=jnp.zeros(()))


# ---------------------------------------------------------------- Nadir vs C MuJoCo


@pytest.fixture(scope="module")
def mujoco_poses():
    """Random tilted poses and their C MuJoCo sole points and IMU quaternions."""
    model = rc.load_model()
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    lo, hi = rc.LEG_JOINT_RANGE_RAD[..., 0], rc.LEG_JOINT_RANGE_RAD[..., 1]
    quats, joints, corners, origins = [], [], [], []
    for _ in range(N_POSES):
        q_leg = rng.uniform(lo, hi)
        roll, pitch = rng.uniform(-MAX_TILT_RAD, MAX_TILT_RAD, size=2)
        data.qpos[:] = rc.STAND_QPOS
        data.qpos[rc.ROOT_QPOS_ADR:rc.ROOT_QPOS_ADR + 3] = rng.uniform(-1.0, 1.0, 3)
        data.qpos[rc.ROOT_QPOS_ADR + 3:rc.ROOT_QPOS_ADR + 7] = rpy_quat(
            roll, pitch, rng.uniform(-np.pi, np.pi))
        data.qpos[rc.LEG_QPOS_ADR] = q_leg
        mujoco.mj_forward(model, data)
        quats.append(data.sensordata[rc.BODY_QUAT_IDX].copy())
        joints.append(data.qpos[rc.LEG_QPOS_ADR].copy())
        corners.append(data.site_xpos[rc.SOLE_CORNER_SITE_IDS].copy())
        ft_rot = data.site_xmat[rc.FT_SITE_IDS].reshape(2, 3, 3)
        origins.append(data.site_xpos[rc.FT_SITE_IDS] - ft_rot[:, :, 2] * rc.ANKLE_TO_SOLE_M)
    return tuple(map(np.asarray, (quats, joints, corners, origins)))


def test_nadir_matches_lowest_mujoco_corner(mujoco_poses):
    quats, joints, corners, _ = mujoco_poses
    lowest = corners[..., 2].min(axis=2)  # (N, 2) lowest corner height per foot, world
    expected = lowest - lowest[:, ::-1]
    got = nadir_heights_batch(jnp.asarray(quats, jnp.float32), jnp.asarray(joints, jnp.float32),
                              vsa.ZEROPOINT_LOWEST_CORNER)
    np.testing.assert_allclose(np.asarray(got), expected, atol=NADIR_TOL_M, rtol=0)
    # The poses are genuinely tilted, with feet at different heights and orientations.
    assert np.ptp(expected) > 0.2


def test_nadir_sole_origin_zeropoint_matches_mujoco(mujoco_poses):
    quats, joints, corners, origins = mujoco_poses
    expected = corners[..., 2].min(axis=2) - origins[:, ::-1, 2]
    got = nadir_heights_batch(jnp.asarray(quats, jnp.float32), jnp.asarray(joints, jnp.float32),
                              vsa.ZEROPOINT_SOLE_ORIGIN)
    np.testing.assert_allclose(np.asarray(got), expected, atol=NADIR_TOL_M, rtol=0)


def test_nadir_height_swing_leg_index_and_weight(mujoco_poses):
    quats, joints, _, _ = mujoco_poses
    quats, joints = jnp.asarray(quats[:8], jnp.float32), jnp.asarray(joints[:8], jnp.float32)
    both = nadir_heights_batch(quats, joints, vsa.ZEROPOINT_LOWEST_CORNER)
    weight = jnp.linspace(0.0, 1.0, 8)
    blended = jax.jit(jax.vmap(vsa.nadir_height))(quats, joints, weight)
    np.testing.assert_allclose(blended, (1 - weight) * both[:, 0] + weight * both[:, 1],
                               atol=1e-6)
    for leg in (0, 1):
        h = vsa.nadir_height(quats[0], joints[0], leg)
        np.testing.assert_allclose(h, both[0, leg], atol=1e-6)


def test_nadir_of_ik_lifted_foot_equals_lift():
    """Level pelvis, support foot flat, swing foot flat and lifted by IK: h_min is the lift."""
    lift_m = 0.05
    q = stand_lifted_q(lift_m)
    quat = jnp.asarray([1.0, 0.0, 0.0, 0.0])
    h = vsa.nadir_heights(quat, q)
    np.testing.assert_allclose(h, [lift_m, -lift_m], atol=NADIR_TOL_M)
    h_origin = vsa.nadir_heights(quat, q, vsa.ZEROPOINT_SOLE_ORIGIN)
    np.testing.assert_allclose(h_origin, h, atol=NADIR_TOL_M)


def stand_lifted_q(lift_m):
    """Stand keyframe legs with the left ankle raised by ``lift_m`` (pelvis level)."""
    q = jnp.asarray(rc.STAND_LEG_Q, jnp.float32)
    ankle, rot = kinematics.leg_fk(q[0], 0)
    q_left = kinematics.leg_ik(jnp.zeros(3), jnp.eye(3), ankle + jnp.asarray([0.0, 0.0, lift_m]),
                               rot, 0)
    return q.at[0].set(q_left)


# ---------------------------------------------------------------- filter (Eq. 12)


def test_dc_gain_is_kp1_over_kp2():
    rng = np.random.default_rng(1)
    settings = [vsa.VsaParams()] + list(STIFF_SETTINGS.values()) + [
        vsa.VsaParams(*map(jnp.asarray, (rng.uniform(10, 900), rng.uniform(0, 20),
                                         rng.uniform(900, 2000), rng.uniform(20, 100),
                                         rng.uniform(0.5, 2.0))))
        for _ in range(4)]
    for p in settings:
        ad, bd, c = vsa.vsa_discretize(p, DT_S)
        dc = c @ jnp.linalg.solve(jnp.eye(2) - ad, bd)
        np.testing.assert_allclose(dc, p.kp1 / p.kp2, rtol=DC_GAIN_RTOL)
    default = vsa.VsaParams()
    assert float(default.kp1 / default.kp2) < 1.0


@pytest.mark.parametrize("params", [
    vsa.VsaParams(),
    vsa.VsaParams(*map(jnp.asarray, (1500.0, 30.0, 2500.0, 20.0, 1.0))),  # underdamped
], ids=["default", "underdamped"])
def test_step_response_matches_analytic(params):
    n = 150
    got = np.asarray(step_response(params, DT_S, n_steps=n))
    expected = analytic_step(params, DT_S * np.arange(1, n + 1))
    np.testing.assert_allclose(got, expected, atol=STEP_RESPONSE_ATOL, rtol=0)


def test_default_time_constants():
    """Defaults: critically damped double pole at -30 rad/s, no overshoot, settled by 0.25 s."""
    p = vsa.VsaParams()
    poles = np.roots([float(p.m2), float(p.kd2), float(p.kp2)])
    np.testing.assert_allclose(poles, [-30.0, -30.0], rtol=1e-3)
    y = np.asarray(step_response(p, DT_S, n_steps=100))
    dc = float(p.kp1 / p.kp2)
    assert np.all(np.diff(y) > -1e-7) and y.max() <= dc * (1 + DC_GAIN_RTOL)
    assert abs(y[int(0.25 / DT_S) - 1] - dc) < 0.02 * dc


@pytest.mark.parametrize("name", sorted(STIFF_SETTINGS))
def test_stable_at_control_period_for_stiff_settings(name):
    params = STIFF_SETTINGS[name]
    a, _, _ = vsa.vsa_state_space(params)
    # Forward Euler at this period diverges: the setting is stiff at 4 ms.
    assert np.max(np.abs(np.linalg.eigvals(np.eye(2) + DT_S * np.asarray(a)))) > 1.0
    ad, _, _ = vsa.vsa_discretize(params, DT_S)
    assert np.max(np.abs(np.linalg.eigvals(np.asarray(ad)))) < 1.0
    n = 500
    got = np.asarray(step_response(params, DT_S, n_steps=n))
    assert np.all(np.isfinite(got))
    expected = analytic_step(params, DT_S * np.arange(1, n + 1))
    np.testing.assert_allclose(got, expected, atol=STIFF_STEP_RESPONSE_ATOL, rtol=0)
    np.testing.assert_allclose(got[-1], params.kp1 / params.kp2, rtol=1e-3)


def test_zoh_matches_float64_matrix_exponential():
    """Closed-form ZOH in every regime: complex, near-repeated (series), real, stiff."""
    rng = np.random.default_rng(2)
    # (omega_n rad/s, zeta, m2 kg): boundaries of the series branch included.
    cases = [(30.0, 1.0, 1.0), (30.0, 1.0 + 1e-4, 1.0), (30.0, 1.0 - 1e-4, 1.0),
             (30.0, 6.0, 1.0), (30.0, 0.2, 1.0), (1000.0, 1.0, 1.0), (3000.0, 100.0, 1e-4)]
    cases += [(10 ** rng.uniform(0, 3), 10 ** rng.uniform(-2, 2), 10 ** rng.uniform(-4, 1))
              for _ in range(40)]
    for dt_s in (DT_S, 0.001):
        for omega, zeta, m2 in cases:
            p = vsa.VsaParams(*map(jnp.asarray, (0.5 * omega**2 * m2, 0.01, omega**2 * m2,
                                                 2 * zeta * omega * m2, m2)))
            a = np.array([[0.0, 1.0], [-omega**2, -2 * zeta * omega]])
            blk = np.zeros((3, 3))
            blk[:2, :2], blk[1, 2] = a * dt_s, omega**2 * dt_s
            expected = scipy.linalg.expm(blk)
            ad, bd, _ = vsa.vsa_discretize(p, dt_s)
            for got, ref in ((ad, expected[:2, :2]), (bd, expected[:2, 2])):
                np.testing.assert_allclose(np.asarray(got), ref, rtol=0,
                                           atol=ZOH_RTOL * np.abs(ref).max())


# ---------------------------------------------------------------- controller


@pytest.mark.parametrize("planned_offset_m, direction", [(+0.01, +1.0), (-0.01, -1.0)],
                         ids=["foot_lower_than_planned", "foot_higher_than_planned"])
def test_sign_lower_than_planned_raises_ankle(planned_offset_m, direction):
    lift_m = 0.04
    q = stand_lifted_q(lift_m)
    obs = make_obs([1.0, 0.0, 0.0, 0.0], q, [lift_m + planned_offset_m, 0.0])
    adj = np.asarray(run_controller(vsa.VsaParams(), obs, n_steps=5))
    assert adj.shape == (5,) + ADJUSTMENT_SHAPE
    # Left swinging: planned higher than the measured Nadir -> it will strike early -> raise it.
    assert direction * adj[-1, 0, 0] > SIGN_MIN_DZ_M
    assert np.all(direction * adj[:, 0, 0] >= 0.0)
    # The right leg, seen as swinging over the left sole, has the mirrored error.
    np.testing.assert_allclose(adj[:, 1, 0], -adj[:, 0, 0], atol=1e-6)
    np.testing.assert_array_equal(adj[..., 1:], 0.0)


def test_on_plan_gives_no_adjustment_and_clamp_holds():
    lift_m = 0.04
    q = stand_lifted_q(lift_m)
    on_plan = np.asarray(run_controller(vsa.VsaParams(), make_obs([1, 0, 0, 0], q, [lift_m, 0.0]),
                                        n_steps=50))
    assert np.abs(on_plan).max() < 10 * NADIR_TOL_M
    far_off = np.asarray(run_controller(vsa.VsaParams(), make_obs([1, 0, 0, 0], q, [0.5, 0.0]),
                                        n_steps=50))
    np.testing.assert_allclose(far_off[-1, :, 0], [vsa.DZ_LIMIT_M, -vsa.DZ_LIMIT_M], rtol=1e-6)


def test_gradient_through_controller_is_finite():
    q = stand_lifted_q(0.04)
    obs = make_obs([0.99, 0.05, -0.05, 0.0], q, [0.05, 0.0])

    def loss(params):
        return jnp.sum(run_controller(params, obs, n_steps=25)[:, 0, 0])

    grads = jax.grad(loss)(vsa.VsaParams())
    flat = np.asarray(jax.tree_util.tree_leaves(grads))
    assert np.all(np.isfinite(flat)) and np.any(flat != 0.0)


def test_loop_closed_through_encoders_is_stable_and_compensates():
    """The Nadir sees the applied adjustment one period later: e_k = d - dz_(k-1)."""
    params, disturbance_m = vsa.VsaParams(), 0.01

    def body(carry, _):
        x, dz = carry
        dz, x = vsa.vsa_filter_step(params, x, disturbance_m - dz, DT_S)
        return (x, dz), dz

    _, dz = jax.lax.scan(body, (jnp.zeros(2), jnp.zeros(())), None, length=250)
    share = float(params.kp1 / (params.kp1 + params.kp2))
    np.testing.assert_allclose(dz[-1], share * disturbance_m, rtol=1e-3)
    assert float(jnp.max(dz)) < 1.1 * share * disturbance_m


def test_controller_vmaps_over_worlds_and_params():
    q = stand_lifted_q(0.04)
    obs = jax.tree_util.tree_map(lambda v: jnp.stack([v] * 4),
                                 make_obs([1, 0, 0, 0], q, [0.05, 0.0]))
    gains = vsa.VsaParams()[:5]
    params = vsa.VsaParams(*(jnp.linspace(0.5, 1.0, 4) * v for v in gains),
                           clamp_z_m=jnp.full(4, vsa.DZ_LIMIT_M))
    state = jax.vmap(CONTROLLER.init)(params)
    adj, state = jax.jit(jax.vmap(CONTROLLER.step, in_axes=(0, 0, 0, None)))(
        params, state, obs, DT_S)
    assert adj.shape == (4,) + ADJUSTMENT_SHAPE and state.x.shape == (4, 2, 2)
    # Scaling all five gains together leaves the filter unchanged.
    np.testing.assert_allclose(adj, jnp.broadcast_to(adj[0], adj.shape), atol=1e-7)
    assert float(adj[0, 0, 0]) > 0.0
