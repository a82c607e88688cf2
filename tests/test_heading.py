"""The heading hold (bhr6p_jax.control.heading): its update law, its configuration, the
controllers that run it (with the stabilizer, ``hierarchical`` alone), and the foot yaw it gives
the leg inverse kinematics, checked by forward kinematics."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from bhr6p_jax import config as config_lib
from bhr6p_jax.control import heading as hd
from bhr6p_jax.control.base import Obs
from bhr6p_jax.robot import kinematics as kin
from bhr6p_jax.sim import engine

DT_S = 0.004
LAW_TOL = 1e-6  # rad: float32 arithmetic of one or a few updates
FK_YAW_TOL_RAD = 1e-5  # IK -> FK round trip of the foot's yaw, float32


def _quat_yaw(yaw_rad):
    return jnp.array([math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)], jnp.float32)


def _obs(yaw_rad, support):
    z2, z23 = jnp.zeros(2), jnp.zeros((2, 3))
    return Obs(wrench=z23, wrench_des=z23, ankle_height_planned_m=z2, ankle_pos_planned_m=z23,
               support_planned=jnp.asarray(support, jnp.float32), body_quat=_quat_yaw(yaw_rad),
               gyro_rad_s=jnp.zeros(3), joint_pos_rad=jnp.zeros((2, 6)),
               weight_n=jnp.asarray(441.0), time_s=jnp.asarray(0.0))


def test_trunk_yaw_of_a_quaternion():
    for yaw in (-3.0, -0.4, 0.0, 0.25, 3.1):
        assert abs(float(kin.quat_yaw_rad(_quat_yaw(yaw))) - yaw) < LAW_TOL


def test_single_support_turns_the_stance_foot_double_support_holds_the_air_relaxes():
    cfg = hd.HeadingConfig(gain_per_s=3.0, filter_s=0.4, swing_relax_per_s=20.0)
    yaw = -0.1
    state = hd.HeadingState(jnp.array([0.01, 0.02]), jnp.asarray(yaw))  # filter already settled
    # Left alone on the ground, right in the air.
    off, new = hd.heading_step(cfg, state, _obs(yaw, [1.0, 0.0]), DT_S)
    assert abs(float(new.yaw_filtered_rad) - yaw) < LAW_TOL
    assert abs(float(off[0]) - (0.01 + DT_S * 3.0 * yaw)) < LAW_TOL
    assert abs(float(off[1]) - 0.02 * math.exp(-DT_S * 20.0)) < LAW_TOL
    # Both feet down: nothing moves.
    off, _ = hd.heading_step(cfg, state, _obs(yaw, [1.0, 1.0]), DT_S)
    np.testing.assert_allclose(np.asarray(off), [0.01, 0.02], atol=LAW_TOL)
    # The sign: with the stance foot fixed in the world, the pelvis's yaw is phi - o, so the
    # offset must grow with the yaw for the trunk to come back.
    off, _ = hd.heading_step(cfg, hd.heading_init(), _obs(0.2, [0.0, 1.0]), DT_S)
    assert float(off[1]) > 0.0 and float(off[0]) == 0.0


def test_filter_is_exact_for_a_held_yaw_and_continuous_through_pi():
    cfg = hd.HeadingConfig(gain_per_s=1.0, filter_s=0.4)
    step = jax.jit(lambda s, o: hd.heading_step(cfg, s, o, DT_S))
    state = hd.heading_init()
    n = 100
    for _ in range(n):
        _, state = step(state, _obs(0.3, [1.0, 1.0]))
    expected = 0.3 * (1.0 - math.exp(-n * DT_S / 0.4))
    assert abs(float(state.yaw_filtered_rad) - expected) < 1e-5
    # A trunk yawed just past +pi reads as just below -pi; the filter moves the short way.
    state = hd.HeadingState(jnp.zeros(2), jnp.asarray(3.1))
    _, state = step(state, _obs(-3.1, [1.0, 1.0]))
    assert abs(float(state.yaw_filtered_rad)) > 3.1


def test_offsets_are_clamped():
    cfg = hd.HeadingConfig(gain_per_s=50.0, clamp_rad=0.05)
    state = hd.HeadingState(jnp.array([0.049, 0.0]), jnp.asarray(0.5))
    off, _ = hd.heading_step(cfg, state, _obs(0.5, [1.0, 0.0]), DT_S)
    assert float(off[0]) == pytest.approx(0.05)


@pytest.mark.parametrize("leg", [0, 1])
def test_joint_references_turn_the_foot_by_the_offset(leg):
    """IK with a yaw offset, then FK: the foot's yaw relative to the pelvis is the offset, and
    the ankle point and the pitch/roll adjustments are where they were."""
    from bhr6p_jax.robot import constants as rc

    pelvis = jnp.array([0.0, 0.0, 0.78])
    ankle = jnp.array([[0.05, 0.075, rc.ANKLE_TO_SOLE_M + 0.02], [-0.05, -0.075, rc.ANKLE_TO_SOLE_M]])
    adj = jnp.array([[0.01, 0.05, -0.03], [0.0, -0.02, 0.04]])
    yaw = jnp.array([0.12, -0.08])
    q = engine.joint_references(pelvis, ankle, adj, yaw)
    q0 = engine.joint_references(pelvis, ankle, adj)
    ankle_fk, rot = kin.leg_fk(q[leg], leg)
    ankle_fk0, rot0 = kin.leg_fk(q0[leg], leg)
    np.testing.assert_allclose(np.asarray(ankle_fk), np.asarray(ankle_fk0), atol=FK_YAW_TOL_RAD)
    # rot = Rz(yaw) rot0: the offset is a turn about the vertical, before pitch and roll.
    turn = np.asarray(rot @ rot0.T)
    assert abs(math.atan2(turn[1, 0], turn[0, 0]) - float(yaw[leg])) < FK_YAW_TOL_RAD
    np.testing.assert_allclose(turn[2], [0.0, 0.0, 1.0], atol=FK_YAW_TOL_RAD)
    # Only the hip yaw and what follows from it change; without an offset the joints are as before.
    np.testing.assert_allclose(np.asarray(engine.joint_references(pelvis, ankle, adj, jnp.zeros(2))),
                               np.asarray(q0), atol=1e-6)


def test_config_keys_and_bounds():
    cfg = config_lib.build({"engine": {"heading": {"gain_per_s": 3.0}}})
    assert cfg.engine.heading == hd.HeadingConfig(gain_per_s=3.0) and cfg.engine.heading.on
    # On by default (for ``hierarchical``; engine.for_controller turns it off for the others).
    assert config_lib.build({}).engine.heading.on
    assert not config_lib.build({"engine": {"heading": {"gain_per_s": 0.0}}}).engine.heading.on
    with pytest.raises(config_lib.ConfigError, match=r"unknown key 'engine.heading.gain'"):
        config_lib.build({"engine": {"heading": {"gain": 3.0}}})
    with pytest.raises(config_lib.ConfigError, match=r"^engine.heading: gain_per_s: must be in \[0, 50\], got -1.0$"):
        config_lib.build({"engine": {"heading": {"gain_per_s": -1.0}}})
    with pytest.raises(config_lib.ConfigError, match=r"^engine.heading: clamp_rad: must be in"):
        config_lib.build({"engine": {"heading": {"clamp_rad": 0.0}}})


@pytest.mark.parametrize("name", ["paper", "spring_damper", "position"])
def test_loops_beyond_the_paper_are_off_for_every_controller_but_hierarchical(name):
    cfg = engine.EngineConfig(heading=hd.HeadingConfig(gain_per_s=3.0))
    assert cfg.stabilizer.on and cfg.heading.on
    assert engine.for_controller(cfg, "hierarchical") == cfg
    off = engine.for_controller(cfg, name)
    assert off.stabilizer.on is False and not off.heading.on
    assert engine.for_controller(engine.EngineConfig(), name).stabilizer.on is False
    # Nothing else changes: the same rollout settings, the paper's hierarchy as printed.
    import dataclasses

    assert dataclasses.replace(off, stabilizer=cfg.stabilizer, heading=cfg.heading) == cfg
