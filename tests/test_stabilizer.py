"""The walking stabilizer (bhr6p_jax.control.stabilizer): its kinematics against forward
kinematics, the sign of each loop, the ground it latches, and its configuration."""
import math
from dataclasses import replace as dataclasses_replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bhr6p_jax import config as config_lib
from bhr6p_jax.control import stabilizer as st
from bhr6p_jax.control.base import Obs
from bhr6p_jax.planning import GaitConfig, make_plan
from bhr6p_jax.robot import constants as rc
from bhr6p_jax.sim import engine, randomize

DT_S = 0.004
FK_TOL_M = 2e-5  # float32 IK -> FK round trip of a sole height
TILT_TOL_RAD = 2e-4  # float32 round trip of a foot tilt
LATCH_TOL_M = 1e-3  # the latched ground after the latch window (its low-pass has settled to this)
BAND_TOL = 1e-5  # float32 of a dead band's subtraction [N, N m]

GAIT = GaitConfig(speed_kmh=4.09)
PLAN = make_plan(GAIT, 1.0)


def _quat_pitch(pitch_rad):
    return jnp.array([math.cos(pitch_rad / 2), 0.0, math.sin(pitch_rad / 2), 0.0], jnp.float32)


def _plan_at(k):
    return jax.tree.map(lambda a: a[k], PLAN)


def _obs(plan_t, joint_pos, fz, quat=None, wrench_des=None):
    wrench = jnp.zeros((2, 3)).at[:, 0].set(jnp.asarray(fz, jnp.float32))
    return Obs(
        wrench=wrench, wrench_des=plan_t.wrench_des if wrench_des is None else wrench_des,
        ankle_height_planned_m=plan_t.ankle_height_m, ankle_pos_planned_m=plan_t.ankle_pos_m,
        support_planned=plan_t.support, body_quat=_quat_pitch(0.0) if quat is None else quat,
        gyro_rad_s=jnp.zeros(3), joint_pos_rad=joint_pos, weight_n=jnp.asarray(rc.ROBOT_WEIGHT_N),
        time_s=plan_t.time_s)


def _joints(plan_t, dz_m=(0.0, 0.0), pitch_rad=(0.0, 0.0)):
    """Encoders of the plan's pose with each ankle raised by dz and its foot pitched."""
    ankle = plan_t.ankle_pos_m.at[:, 2].add(jnp.asarray(dz_m, jnp.float32))
    adj = jnp.zeros((2, 3)).at[:, 1].set(jnp.asarray(pitch_rad, jnp.float32))
    return engine.joint_references(plan_t.pelvis_pos_m, ankle, adj)


def test_levelled_kinematics_against_forward_kinematics():
    plan_t = _plan_at(0)
    q = _joints(plan_t, dz_m=(0.03, 0.0), pitch_rad=(0.05, -0.02))
    ankle, sole, tilt, trunk = st.levelled_kinematics(_quat_pitch(0.0), q)
    # Sole heights: the left ankle is 3 cm higher; its sole sits 0.112 m below along the foot's z.
    assert abs(float(sole[0, 2] - sole[1, 2]) - (0.03 + rc.ANKLE_TO_SOLE_M * (1 - math.cos(0.05))
                                                 - rc.ANKLE_TO_SOLE_M * (1 - math.cos(0.02)))) < FK_TOL_M
    np.testing.assert_allclose(np.asarray(tilt[:, 0]), [0.05, -0.02], atol=TILT_TOL_RAD)
    np.testing.assert_allclose(np.asarray(trunk), [0.0, 0.0], atol=TILT_TOL_RAD)
    # A trunk pitched by the IMU pitches every foot with it in the levelled frame.
    _, _, tilt_p, trunk_p = st.levelled_kinematics(_quat_pitch(0.1), q)
    np.testing.assert_allclose(np.asarray(tilt_p[:, 0]), [0.15, 0.08], atol=TILT_TOL_RAD)
    assert abs(float(trunk_p[0]) - 0.1) < TILT_TOL_RAD


def test_ground_plane_signs():
    # A toe-up foot (negative pitch) stands on ground that rises ahead; a positive roll raises +y.
    assert float(st._ground_height_at(0.0, jnp.array([-0.1, 0.0]), 0.4, 0.0)) > 0.0
    assert abs(float(st._ground_height_at(0.0, jnp.array([-0.1, 0.0]), 0.4, 0.0)) - 0.4 * math.tan(0.1)) < 1e-6
    assert float(st._ground_height_at(0.0, jnp.array([0.0, 0.1]), 0.0, 0.15)) > 0.0


def _first(cond):
    return int(np.argmax(np.asarray(cond)))


def test_a_higher_touchdown_is_latched_and_the_pelvis_follows():
    """The right foot lands 4 cm higher on a 3 deg toe-up plate: its ground is the one measured."""
    cfg = st.StabilizerConfig()
    step = jax.jit(lambda s, o, p: st.stabilizer_step(cfg, s, o, p, DT_S))
    k_td = _first((PLAN.support[:, 1] > 0.5) & (PLAN.time_s > GAIT.stand_s + 0.1)
                  & (jnp.roll(PLAN.support[:, 1], 1) < 0.5))
    state = st.stabilizer_init()._replace(contact=jnp.array([1.0, 0.0]), contact_s=jnp.array([1.0, 0.0]))
    for k in range(k_td, k_td + int(0.12 / DT_S)):
        plan_t = _plan_at(k)
        q = _joints(plan_t, dz_m=(0.0, 0.04), pitch_rad=(0.0, -math.radians(3.0)))
        corr, state = step(state, _obs(plan_t, q, fz=(300.0, 300.0)), plan_t)
    # Heights are read at the lowest sole corners: the toe-up foot's heel, the flat foot's sole.
    pitch = math.radians(3.0)
    heel_rise = 0.04 + rc.ANKLE_TO_SOLE_M * (1 - math.cos(pitch)) - float(rc.SOLE_C_M[1]) * math.sin(pitch)
    assert abs(float(state.ground_z_m[1]) - heel_rise) < LATCH_TOL_M
    assert abs(float(state.ground_z_m[0])) < LATCH_TOL_M
    assert abs(float(state.ground_tilt_rad[1, 0]) + math.radians(3.0)) < 1e-3
    # The standing foot's reference is its ground; the pelvis rides at the mean of both.
    np.testing.assert_allclose(np.asarray(corr.ground_offset_m), np.asarray(state.ground_z_m), atol=1e-6)
    # (through its critically damped filter)
    assert 0.2 * float(jnp.mean(state.ground_z_m)) < float(corr.pelvis_offset_m[2]) < float(jnp.mean(state.ground_z_m))
    # Once latched, the ground holds for the rest of the stance whatever the encoders read.
    plan_t = _plan_at(k_td + 40)
    _, held = step(state, _obs(plan_t, _joints(plan_t), fz=(300.0, 300.0)), plan_t)
    assert float(held.ground_z_m[1]) == pytest.approx(float(state.ground_z_m[1]))


ACC_TOL_M_S2 = 0.05  # a float32 second difference of the pelvis offset at a 4 ms period


def _pelvis_after_a_higher_landing(cfg):
    """The pelvis offset over 0.4 s after the right foot lands 4 cm higher (the test above)."""
    step = jax.jit(lambda s, o, p: st.stabilizer_step(cfg, s, o, p, DT_S))
    k_td = _first((PLAN.support[:, 1] > 0.5) & (PLAN.time_s > GAIT.stand_s + 0.1)
                  & (jnp.roll(PLAN.support[:, 1], 1) < 0.5))
    state = st.stabilizer_init()._replace(contact=jnp.array([1.0, 0.0]), contact_s=jnp.array([1.0, 0.0]))
    z = []
    for k in range(k_td, k_td + int(0.4 / DT_S)):
        plan_t = _plan_at(k)
        corr, state = step(state, _obs(plan_t, _joints(plan_t, dz_m=(0.0, 0.04)), fz=(300.0, 300.0)), plan_t)
        z.append(float(corr.pelvis_offset_m[2]))
    return np.asarray(z), float(jnp.mean(state.ground_z_m))


def test_the_pelvis_rises_to_a_landing_within_its_acceleration_bound():
    """A landing 4 cm higher moves the pelvis's target by 2 cm at once: a fast filter with its
    acceleration bounded takes it at no more than ``pelvis_accel_limit_m_s2`` and still arrives,
    where the same filter without the bound accelerates the whole body by several m/s^2."""
    fast = dataclasses_replace(st.TerrainConfig(), pelvis_filter_s=0.03, pelvis_rate_limit_m_s=2.0)
    limited = dataclasses_replace(fast, pelvis_accel_limit_m_s2=3.0, pelvis_rate_limit_m_s=0.15)
    bounded, target = _pelvis_after_a_higher_landing(st.StabilizerConfig(terrain=limited))
    free, _ = _pelvis_after_a_higher_landing(st.StabilizerConfig(terrain=fast))
    acc_bounded = np.abs(np.diff(bounded, 2)).max() / DT_S ** 2
    acc_free = np.abs(np.diff(free, 2)).max() / DT_S ** 2
    assert acc_bounded <= limited.pelvis_accel_limit_m_s2 + ACC_TOL_M_S2
    assert acc_free > 1.5 * limited.pelvis_accel_limit_m_s2
    assert target > 0.015
    assert bounded[-1] == pytest.approx(target, abs=LATCH_TOL_M)


BOUNCE_TOL_M = 2e-3  # the landed foot's reference through a bouncing landing (the latch's low-pass)


def test_a_landing_that_bounces_keeps_the_ground_it_met():
    """A swing foot meets a 4 cm step before its footfall and bounces off it every other period:
    its reference stays on the step (re-aiming it at the swing target at each release moved it
    by the step's height every period, a limit cycle that pounded the foot onto the step)."""
    cfg = st.StabilizerConfig()
    step = jax.jit(lambda s, o, p: st.stabilizer_step(cfg, s, o, p, DT_S))
    late_swing = (PLAN.support[:, 1] < 0.5) & (PLAN.swing_phase[:, 1] > 0.8) & (PLAN.time_s > GAIT.stand_s + 0.5)
    k0 = _first(late_swing)
    state = st.stabilizer_init()._replace(contact=jnp.array([1.0, 0.0]), contact_s=jnp.array([1.0, 0.0]))
    refs = []
    for i in range(12):
        plan_t = _plan_at(k0 + i)
        lift_h = float(plan_t.ankle_height_m[1])
        q = _joints(plan_t, dz_m=(0.0, 0.04 - lift_h))
        fz = (300.0, 300.0 if i % 2 == 0 else 0.0)
        corr, state = step(state, _obs(plan_t, q, fz=fz), plan_t)
        refs.append(lift_h + float(corr.ankle_offset_m[1]))
    assert float(state.ground_z_m[1]) == pytest.approx(0.04, abs=LATCH_TOL_M)
    # From the first touchdown on, the reference sits on the step whether the foot is loaded or not.
    np.testing.assert_allclose(refs, 0.04, atol=BOUNCE_TOL_M)


def test_force_difference_shortens_the_overloaded_leg():
    cfg = st.StabilizerConfig(terrain=st.TerrainConfig(on=False), dcm=st.DcmConfig(on=False))
    k = _first((PLAN.support.min(-1) > 0.5) & (PLAN.time_s > 0.1))
    plan_t = _plan_at(k)
    des = jnp.zeros((2, 3)).at[:, 0].set(220.0)
    corr, state = st.stabilizer_step(cfg, st.stabilizer_init(), _obs(plan_t, _joints(plan_t), (320.0, 120.0),
                                                                     wrench_des=des), plan_t, DT_S)
    expected = DT_S * 200.0 / cfg.force_difference.damping_n_s_m
    assert float(state.force_difference_m) == pytest.approx(expected, rel=1e-4)
    assert float(corr.ankle_offset_m[0]) == pytest.approx(0.5 * expected, rel=1e-4)  # left up
    assert float(corr.ankle_offset_m[1]) == pytest.approx(-0.5 * expected, rel=1e-4)


def test_capture_point_moves_the_desired_zmp_toward_the_error():
    """A pelvis 2 cm ahead of its plan over the stance foot moves the desired ZMP forward by gain * e."""
    cfg = st.StabilizerConfig(terrain=st.TerrainConfig(on=False), force_difference=st.ForceDifferenceConfig(on=False))
    k = _first((PLAN.support[:, 1] < 0.5) & (PLAN.time_s > GAIT.stand_s))
    plan_t = _plan_at(k)
    q = engine.joint_references(plan_t.pelvis_pos_m + jnp.array([0.02, 0.0, 0.0]), plan_t.ankle_pos_m, jnp.zeros((2, 3)))
    state = st.stabilizer_init()._replace(foot_error_m=jnp.array([[0.02, 0.0], [0.02, 0.0]]))  # at rest: no rate
    corr, _ = st.stabilizer_step(cfg, state, _obs(plan_t, q, (441.0, 0.0)), plan_t, DT_S)
    assert float(corr.zmp_shift_m[0]) == pytest.approx(cfg.dcm.gain * 0.02, abs=2e-4)
    assert abs(float(corr.zmp_shift_m[1])) < 2e-4
    # Left alone on the ground: a ZMP further ahead is a more negative pitch torque on that foot.
    d_tau = float(corr.wrench_des[0, 1] - plan_t.wrench_des[0, 1])
    assert d_tau == pytest.approx(-float(corr.zmp_shift_m[0]) * float(plan_t.wrench_des[0, 0]), rel=1e-3)


RATE_FREE_TOL_M = 1e-3  # float32 slack on the desired ZMP's move under a bouncing foot


def test_a_bouncing_landing_foot_moves_the_desired_zmp_only_by_its_share():
    """A foot landed 5 cm short of its plan bounces (loaded every other period) while nothing
    moves: the CoM error against each foot stands still, so the desired ZMP moves by no more
    than the swing of the foot's load share times its placement error.  The rate of the mixed
    error took each swing for a motion of the CoM and moved it by several times that."""
    k = _first((PLAN.support.min(-1) > 0.5) & (PLAN.time_s > GAIT.stand_s + GAIT.step_period_s))
    plan_t = _plan_at(k)
    placement_m = 0.05
    ankle = plan_t.ankle_pos_m.at[1, 0].add(-placement_m)
    q = engine.joint_references(plan_t.pelvis_pos_m, ankle, jnp.zeros((2, 3)))
    cfg = st.StabilizerConfig(terrain=st.TerrainConfig(on=False), force_difference=st.ForceDifferenceConfig(on=False))
    step = jax.jit(lambda s, o: st.stabilizer_step(cfg, s, o, plan_t, DT_S))
    state, shifts, shares = st.stabilizer_init(), [], []
    for i in range(40):
        corr, state = step(state, _obs(plan_t, q, (300.0, 300.0 if i % 2 == 0 else 0.0)))
        shifts.append(float(corr.zmp_shift_m[0]))
        shares.append(float(state.load_share[1] / np.sum(np.asarray(state.load_share))))
    moves, swings = np.abs(np.diff(shifts))[5:], np.abs(np.diff(shares))[5:]
    assert np.max(swings) > 0.1  # the foot does bounce
    assert np.all(moves <= cfg.dcm.gain * placement_m * swings + RATE_FREE_TOL_M)


def test_trunk_attitude_control_turns_the_standing_legs_trunk_against_its_tilt():
    """A trunk pitched 0.05 rad on two standing feet: the correction integrates the tilt at
    ``gain_per_s`` (less its leak), and the standing legs' IK takes the trunk turned back by it."""
    cfg = st.StabilizerConfig(terrain=st.TerrainConfig(on=False), dcm=st.DcmConfig(on=False),
                              force_difference=st.ForceDifferenceConfig(on=False),
                              attitude=st.AttitudeConfig(on=True, gain_per_s=5.0, leak_s=1.0))
    plan_t = _plan_at(10)
    obs = _obs(plan_t, _joints(plan_t), (220.0, 220.0), quat=_quat_pitch(0.05))
    step = jax.jit(lambda s: st.stabilizer_step(cfg, s, obs, plan_t, DT_S))
    state, c = st.stabilizer_init(), 0.0
    for _ in range(50):
        corr, state = step(state)
        c = c + DT_S * (5.0 * 0.05 - c / 1.0)
    assert float(state.attitude_rad[0]) == pytest.approx(c, rel=1e-3)
    assert abs(float(state.attitude_rad[1])) < TILT_TOL_RAD
    np.testing.assert_allclose(np.asarray(corr.ik_tilt_rad[:, 0]), -c, rtol=1e-3)  # w_imu is 0 on both feet
    # Off (the default), nothing integrates.
    corr, state = st.stabilizer_step(dataclasses_replace(cfg, attitude=st.AttitudeConfig()), st.stabilizer_init(),
                                     obs, plan_t, DT_S)
    assert not np.any(np.asarray(state.attitude_rad)) and not np.any(np.asarray(corr.ik_tilt_rad))


def _torque_step():
    """Two standing feet (220 N each) whose ankle torques step to fixed values."""
    plan_t = _plan_at(10)
    obs = _obs(plan_t, _joints(plan_t), (220.0, 220.0))
    torque = jnp.array([[8.0, -3.0], [-5.0, 2.0]], jnp.float32)
    return plan_t, obs._replace(wrench=obs.wrench.at[:, 1:].set(torque)), torque


def test_the_torques_the_hierarchy_reads_are_low_passed_and_the_force_is_not():
    """A step of ankle torque: the hierarchy reads it through the first-order low-pass of
    ``torque_filter_s`` (its exact discretization over the control period), the vertical force
    unfiltered; within a landing's latch window it reads them as measured (by default); with
    the filter at 0 the torques pass as measured."""
    tau_s = 0.012
    cfg = st.StabilizerConfig(torque_filter_s=tau_s, torque_filter_after_latch=False)
    plan_t, obs, torque = _torque_step()
    step = jax.jit(lambda s: st.stabilizer_step(cfg, s, obs, plan_t, DT_S))
    state = st.stabilizer_init()
    for k in range(1, 6):
        corr, state = step(state)
        expected = np.asarray(torque) * (1.0 - math.exp(-k * DT_S / tau_s))
        np.testing.assert_allclose(np.asarray(corr.wrench[:, 1:]), expected, rtol=1e-5)
        np.testing.assert_array_equal(np.asarray(corr.wrench[:, 0]), np.asarray(obs.wrench[:, 0]))
    corr, _ = st.stabilizer_step(dataclasses_replace(cfg, torque_filter_s=0.0), st.stabilizer_init(), obs, plan_t, DT_S)
    np.testing.assert_array_equal(np.asarray(corr.wrench), np.asarray(obs.wrench))
    # A touchdown: both feet just landed, so the latch window reads the torques unfiltered,
    # while the filter's state still follows them.
    landing = st.stabilizer_init()._replace(contact=jnp.zeros(2), contact_s=jnp.zeros(2))
    corr, state = st.stabilizer_step(st.StabilizerConfig(torque_filter_s=tau_s), landing, obs, plan_t, DT_S)
    np.testing.assert_array_equal(np.asarray(corr.wrench), np.asarray(obs.wrench))
    np.testing.assert_allclose(np.asarray(state.torque_nm), np.asarray(torque) * (1.0 - math.exp(-DT_S / tau_s)),
                               rtol=1e-5)


def test_the_command_delay_is_predicted_from_the_adjustments_not_yet_acting():
    """With a delay of d periods, the hierarchy reads each loaded foot's ankle torques less the
    sole's stiffness times its [pitch, roll] adjustments of the last d periods (what the servos
    have been told but not yet done), scaled by the foot's load up to ``gate_n``; without a
    delay it reads them as measured.  The engine's delay is the robot's own command delay."""
    k_nm_rad, gate_n, d = 1000.0, 100.0, 2
    dc = st.DelayCompensationConfig(robot_delay=False, periods=d, stiffness_nm_per_rad=k_nm_rad, gate_n=gate_n)
    cfg = st.StabilizerConfig(torque_filter_s=0.0, delay_compensation=dc)
    plan_t = _plan_at(10)
    obs = _obs(plan_t, _joints(plan_t), (220.0, 40.0))  # the right foot carries 40 % of the gate
    torque = jnp.array([[8.0, -3.0], [-5.0, 2.0]], jnp.float32)
    obs = obs._replace(wrench=obs.wrench.at[:, 1:].set(torque))
    state = st.stabilizer_init()
    adjustments = [jnp.array([[0.01, 0.002, -0.001], [0.0, -0.004, 0.003]]),
                   jnp.array([[0.0, 0.005, 0.0], [0.0, 0.001, -0.002]]),
                   jnp.array([[0.0, -0.001, 0.004], [0.0, 0.002, 0.001]])]
    for a in adjustments:
        state = st.record_adjustment(cfg, state, a)
    corr, _ = st.stabilizer_step(cfg, state, obs, plan_t, DT_S)
    unseen = np.asarray(adjustments[-1][:, 1:] - adjustments[-1 - d][:, 1:])
    loaded = np.array([[1.0], [0.4]])
    np.testing.assert_allclose(np.asarray(corr.wrench[:, 1:]), np.asarray(torque) - loaded * k_nm_rad * unseen,
                               rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(corr.wrench[:, 0]), np.asarray(obs.wrench[:, 0]))
    # No delay: nothing recorded, nothing predicted.
    none = dataclasses_replace(cfg, delay_compensation=dataclasses_replace(dc, periods=0))
    assert st.record_adjustment(none, state, adjustments[0]) is state
    corr, _ = st.stabilizer_step(none, state, obs, plan_t, DT_S)
    np.testing.assert_array_equal(np.asarray(corr.wrench), np.asarray(obs.wrench))
    # The engine's robot: the ideal one has no command delay, `realistic` one period.
    auto = st.StabilizerConfig()
    assert auto.for_robot(0).compensated_periods == 0
    assert auto.for_robot(1).compensated_periods == 1
    assert dataclasses_replace(auto, on=False).for_robot(1).compensated_periods == 0
    assert cfg.for_robot(1).compensated_periods == d  # a fixed delay stays as given
    # The history holds every delay a randomized robot can have.
    assert st.MAX_COMPENSATED_PERIODS == randomize.MAX_DELAY_PERIODS
    assert auto.for_robot(randomize.MAX_DELAY_PERIODS).compensated_periods == randomize.MAX_DELAY_PERIODS


def test_the_lift_s_inertia_is_masked_from_the_hierarchy():
    """In the first ``lift_mask_phase`` of a swing the hierarchy reads F^d for the swing foot
    (its F/T sensor reads the foot's own inertia there, not ground); later in the swing, and
    for the standing foot throughout, it reads the wrench as measured."""
    support, phase = np.asarray(PLAN.support), np.asarray(PLAN.swing_phase)
    sw = 1  # the right foot takes the first step
    swinging = (support[:, sw] < 0.5) & (support[:, 1 - sw] > 0.5)
    early = int(np.flatnonzero(swinging & (phase[:, sw] > 0.1) & (phase[:, sw] < 0.25))[0])
    late = int(np.flatnonzero(swinging & (phase[:, sw] > 0.35))[0])
    measured = jnp.zeros((2, 3)).at[sw].set(jnp.array([35.0, 4.0, -2.0])).at[1 - sw].set(jnp.array([400.0, 6.0, 1.0]))
    cfg = st.StabilizerConfig(lift_mask_phase=0.3)
    for k, masked in ((early, True), (late, False)):
        plan_t = _plan_at(k)
        assert float(plan_t.wrench_des[sw, 0]) == 0.0  # a swing foot's F^d carries nothing
        obs = _obs(plan_t, _joints(plan_t), (0.0, 0.0))._replace(wrench=measured)
        corr, _ = st.stabilizer_step(cfg, st.stabilizer_init(), obs, plan_t, DT_S)
        off, _ = st.stabilizer_step(dataclasses_replace(cfg, lift_mask_phase=0.0), st.stabilizer_init(), obs,
                                    plan_t, DT_S)
        assert float(off.wrench[sw, 0]) == float(measured[sw, 0])  # unmasked, the inertia is read
        want = corr.wrench_des[sw] if masked else off.wrench[sw]
        np.testing.assert_array_equal(np.asarray(corr.wrench[sw]), np.asarray(want))
        np.testing.assert_array_equal(np.asarray(corr.wrench[1 - sw]), np.asarray(off.wrench[1 - sw]))
    # With dead bands of 20 N and 3 N m the lifting foot's error passes beyond them only.
    plan_t = _plan_at(early)
    obs = _obs(plan_t, _joints(plan_t), (0.0, 0.0))._replace(wrench=measured)
    banded = dataclasses_replace(cfg, lift_mask_band_n=20.0, lift_mask_band_nm=3.0)
    corr, _ = st.stabilizer_step(banded, st.stabilizer_init(), obs, plan_t, DT_S)
    err = np.asarray(measured[sw]) - np.asarray(corr.wrench_des[sw])
    want = np.asarray(corr.wrench_des[sw]) + np.sign(err) * np.maximum(np.abs(err) - [20.0, 3.0, 3.0], 0.0)
    np.testing.assert_allclose(np.asarray(corr.wrench[sw]), want, rtol=0, atol=BAND_TOL)


def test_foot_damping_turns_a_standing_foot_with_its_torque_error_beyond_the_dead_band():
    """A standing foot whose ankle torque misses F^d's by more than ``dead_band_m`` times its
    load: its reference tilt integrates the excess at ``gain_rad_per_nm_s`` (less the return),
    in Compliance's sense; a torque error inside the band turns nothing, and at lift-off the
    tilt leaves with the foot's reference (the swing starts from it) and the integral restarts."""
    fd = st.FootDampingConfig(on=True, gain_rad_per_nm_s=0.01, return_s=1.0, limit_rad=0.25, dead_band_m=0.03)
    cfg = st.StabilizerConfig(dcm=st.DcmConfig(on=False), force_difference=st.ForceDifferenceConfig(on=False),
                              torque_filter_s=0.0, foot_damping=fd)
    plan_t = _plan_at(10)
    fz = 220.0
    wrench_des = jnp.zeros((2, 3)).at[:, 0].set(fz)
    torque = jnp.array([[5.0, 0.0], [15.0, -12.0]], jnp.float32)  # right beyond the 6.6 N m band, left inside
    obs = _obs(plan_t, _joints(plan_t), (fz, fz), wrench_des=wrench_des)
    obs = obs._replace(wrench=obs.wrench.at[:, 1:].set(torque))
    step = jax.jit(lambda c, s: st.stabilizer_step(c, s, obs, plan_t, DT_S), static_argnums=0)
    off = dataclasses_replace(cfg, foot_damping=st.FootDampingConfig(on=False))
    state, state_off, d = st.stabilizer_init(), st.stabilizer_init(), np.zeros(2)
    excess = np.array([15.0 - 0.03 * fz, -(12.0 - 0.03 * fz)])
    for _ in range(40):
        corr, state = step(cfg, state)
        corr_off, state_off = step(off, state_off)
        d = d + DT_S * (0.01 * excess - d / 1.0)
    added = np.asarray(corr.foot_tilt_rad - corr_off.foot_tilt_rad)
    np.testing.assert_allclose(added[1], d, rtol=1e-3)
    assert not np.any(added[0])
    np.testing.assert_array_equal(np.asarray(state_off.damping_tilt_rad), 0.0)
    # Lift-off of the right foot (its planned swing starts): the tilt goes into its lift-off reference.
    k_lift = _first((PLAN.support[:, 1] < 0.5) & (PLAN.swing_phase[:, 1] < 0.25))
    assert k_lift > 0
    lift_t = _plan_at(k_lift)
    corr, lifted = st.stabilizer_step(cfg, state, obs._replace(support_planned=lift_t.support), lift_t, DT_S)
    assert not np.any(np.asarray(lifted.damping_tilt_rad[1]))
    np.testing.assert_allclose(np.asarray(lifted.liftoff_tilt_rad[1] - state.ground_tilt_rad[1]),
                               np.asarray(state.damping_tilt_rad[1]), rtol=1e-6)


def _gains(**scales):
    return st.default_stabilizer_gains()._replace(**{k: jnp.asarray(v, jnp.float32) for k, v in scales.items()})


def test_gain_multipliers_scale_each_loop_by_their_factor():
    """``StabilizerGains`` (traced, the tuner's and sweeps' handle on the stabilizer): all ones
    give the configured loops exactly; each multiplier scales its loop's gain as its name says."""
    # Force difference: twice the damping halves dz's first step.
    cfg = st.StabilizerConfig(terrain=st.TerrainConfig(on=False), dcm=st.DcmConfig(on=False))
    k = _first((PLAN.support.min(-1) > 0.5) & (PLAN.time_s > 0.1))
    plan_t = _plan_at(k)
    des = jnp.zeros((2, 3)).at[:, 0].set(220.0)
    obs = _obs(plan_t, _joints(plan_t), (320.0, 120.0), wrench_des=des)
    _, base = st.stabilizer_step(cfg, st.stabilizer_init(), obs, plan_t, DT_S)
    _, ones = st.stabilizer_step(cfg, st.stabilizer_init(), obs, plan_t, DT_S, _gains())
    _, slow = st.stabilizer_step(cfg, st.stabilizer_init(), obs, plan_t, DT_S,
                                 _gains(force_difference_damping_scale=2.0))
    assert float(ones.force_difference_m) == float(base.force_difference_m)
    assert float(slow.force_difference_m) == pytest.approx(0.5 * float(base.force_difference_m), rel=1e-5)
    # Capture point: half the gain, half the ZMP shift.
    cfg = st.StabilizerConfig(terrain=st.TerrainConfig(on=False), force_difference=st.ForceDifferenceConfig(on=False))
    k = _first((PLAN.support[:, 1] < 0.5) & (PLAN.time_s > GAIT.stand_s))
    plan_t = _plan_at(k)
    q = engine.joint_references(plan_t.pelvis_pos_m + jnp.array([0.02, 0.0, 0.0]), plan_t.ankle_pos_m, jnp.zeros((2, 3)))
    state = st.stabilizer_init()._replace(foot_error_m=jnp.array([[0.02, 0.0], [0.02, 0.0]]))
    obs = _obs(plan_t, q, (441.0, 0.0))
    full, _ = st.stabilizer_step(cfg, state, obs, plan_t, DT_S)
    half, _ = st.stabilizer_step(cfg, state, obs, plan_t, DT_S, _gains(dcm_gain_scale=0.5))
    assert float(half.zmp_shift_m[0]) == pytest.approx(0.5 * float(full.zmp_shift_m[0]), rel=1e-5)
    # Torque low-pass: twice the time constant, the exact first-order step of 2 tau.
    tau_s = 0.012
    cfg = st.StabilizerConfig(torque_filter_s=tau_s, torque_filter_after_latch=False)
    plan_t, obs, torque = _torque_step()
    corr, _ = st.stabilizer_step(cfg, st.stabilizer_init(), obs, plan_t, DT_S, _gains(torque_filter_scale=2.0))
    np.testing.assert_allclose(np.asarray(corr.wrench[:, 1:]),
                               np.asarray(torque) * (1.0 - math.exp(-DT_S / (2.0 * tau_s))), rtol=1e-5)
    # Foot damping: a doubled gain turns the foot twice as fast; a doubled dead band (13.2 N m at
    # 220 N) leaves the 12 N m roll error inside it.
    fd = st.FootDampingConfig(on=True, gain_rad_per_nm_s=0.01, return_s=1.0, limit_rad=0.25, dead_band_m=0.03)
    cfg = st.StabilizerConfig(dcm=st.DcmConfig(on=False), force_difference=st.ForceDifferenceConfig(on=False),
                              torque_filter_s=0.0, foot_damping=fd)
    obs = _obs(plan_t, _joints(plan_t), (220.0, 220.0), wrench_des=jnp.zeros((2, 3)).at[:, 0].set(220.0))
    obs = obs._replace(wrench=obs.wrench.at[:, 1:].set(jnp.array([[5.0, 0.0], [15.0, -12.0]], jnp.float32)))
    past_latch = st.stabilizer_init()._replace(contact_s=jnp.full((2,), 1.0))
    _, one = st.stabilizer_step(cfg, past_latch, obs, plan_t, DT_S)
    _, fast = st.stabilizer_step(cfg, past_latch, obs, plan_t, DT_S, _gains(foot_damping_gain_scale=2.0))
    _, wide = st.stabilizer_step(cfg, past_latch, obs, plan_t, DT_S, _gains(foot_damping_dead_band_scale=2.0))
    assert float(one.damping_tilt_rad[1, 0]) > 0.0
    np.testing.assert_allclose(np.asarray(fast.damping_tilt_rad), 2.0 * np.asarray(one.damping_tilt_rad), rtol=1e-5)
    assert float(wide.damping_tilt_rad[1, 1]) == 0.0 and float(wide.damping_tilt_rad[1, 0]) > 0.0


def test_off_changes_nothing():
    plan_t = _plan_at(10)
    obs = _obs(plan_t, _joints(plan_t), (220.0, 220.0))
    corr, state = st.stabilizer_step(st.OFF, st.stabilizer_init(), obs, plan_t, DT_S)
    np.testing.assert_array_equal(np.asarray(corr.wrench_des), np.asarray(obs.wrench_des))
    np.testing.assert_array_equal(np.asarray(corr.wrench), np.asarray(obs.wrench))
    for leaf in (corr.ankle_offset_m, corr.foot_tilt_rad, corr.pelvis_offset_m, corr.ik_tilt_rad):
        assert not np.any(np.asarray(leaf))


@pytest.mark.parametrize("key,value,needle", [
    ("dcm.gain", -1.0, "engine.stabilizer.dcm: gain: must lie in [0, 20]"),
    ("terrain.release_force_n", 500.0, "engine.stabilizer.terrain: release_force_n"),
    ("force_difference.relax_s", 0.0, "engine.stabilizer.force_difference: relax_s"),
    ("torque_filter_s", 0.5, "engine.stabilizer: torque_filter_s: must lie in [0, 0.1] s"),
    ("foot_damping.dead_band_m", -0.01, "engine.stabilizer.foot_damping: dead_band_m"),
    ("lift_mask_phase", 0.8, "engine.stabilizer: lift_mask_phase: must lie in [0, 0.5]"),
    ("lift_mask_band_nm", -1.0, "engine.stabilizer: lift_mask_band_nm: must lie in [0, 1e3] N m"),
    ("delay_compensation.periods", 11, "engine.stabilizer.delay_compensation: periods: must lie in [0, 10]"),
    ("delay_compensation.stiffness_nm_per_rad", -1.0, "engine.stabilizer.delay_compensation: stiffness_nm_per_rad"),
    ("delay_compensation.gate_n", 0.0, "engine.stabilizer.delay_compensation: gate_n: must lie in [1, 1e4] N"),
])
def test_bad_settings_are_one_line_errors(key, value, needle):
    *section, name = key.split(".")
    block = {section[0]: {name: value}} if section else {name: value}
    with pytest.raises(config_lib.ConfigError) as err:
        config_lib.build({"engine": {"stabilizer": block}})
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_unknown_stabilizer_key_names_the_known_ones():
    with pytest.raises(config_lib.ConfigError) as err:
        config_lib.build({"engine": {"stabilizer": {"dcm": {"gian": 1.0}}}})
    assert "engine.stabilizer.dcm.gian" in str(err.value) and "gain" in str(err.value)
