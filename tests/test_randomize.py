"""Randomized robots, sensors and pushes: the draws, their errors, and what each does to a world.

The effects are measured on one compiled program: a configuration that varies every field (so
every path is compiled) with hand-set draws, one effect per world, on a standing robot under
the ``position`` controller (no feedback, so an effect shows as it is).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import numpy as np
import pytest
import yaml
from mujoco import mjx

from bhr6p_jax import config as config_lib
from bhr6p_jax.robot import constants as rc
from bhr6p_jax.sim import randomize, runner

ROOT = Path(__file__).resolve().parents[1]
SEED = 7
# Tolerances of the physical checks (the static ones hold to float rounding).
STATIC_FORCE_REL = 0.01  # the F/T sensors remove the foot's nominal weight: ~0.4 % of the load
ZMP_SHIFT_TOL_M = 0.0015
# The standing robot without feedback still settles and a softer knee bends further, which
# loads it more: the sag of half the stiffness is a little more than twice the nominal one.
SAG_RATIO_RANGE = (1.8, 2.8)
IMU_ANGLE_TOL_RAD = 2e-4  # float32 arccos of a dot product near 1
ENCODER_TOL_RAD = 1e-3
NOISE_STD_REL = 0.2
# The share of a push's impulse / mass that the standing robot's centre of mass keeps: at most
# all of it (the ground can only hold the feet back) and, on the nominal floor, most of it.
PUSH_SHARE_MIN, PUSH_SHARE_MAX = 0.5, 1.02


def test_presets_load_and_write_back():
    assert randomize.load("none") == randomize.OFF and not randomize.OFF.on
    real = randomize.load("realistic")
    assert real.name == "realistic" and real.model_on and real.sensors_on and real.servo_on and not real.push_on
    assert randomize.load("push").push_on
    again = randomize.parse(randomize.to_mapping(real), name="realistic")
    assert again == real


@pytest.mark.parametrize("value, message", [
    ("nope", "unknown randomize preset 'nope'"),
    ("../x", "neither a preset name"),
    ("missing.yaml", "randomize file not found"),
    ({"frction": 1.0}, "unknown key 'randomize.frction'"),
    ({"friction": [1.2, 0.6]}, "randomize.friction: reversed range"),
    ({"friction": 9.0}, "randomize.friction: 9.0 is out of range"),
    ({"friction": "high"}, "randomize.friction: expected a number"),
    ({"servo_delay_periods": [0, 1.5]}, "randomize.servo_delay_periods: expected whole control periods"),
    ({"push": {"count": 17}}, "randomize.push.count: 17 is out of range"),
    ({"push": {"force": 10}}, "unknown key 'randomize.push.force'"),
    ({"push": 3}, "randomize.push: expected a mapping"),
])
def test_bad_settings_are_one_line_errors(value, message):
    with pytest.raises(config_lib.ConfigError) as err:
        config_lib.build({"randomize": value})
    assert message in str(err.value) and "\n" not in str(err.value)


def test_a_config_file_section_and_the_override():
    cfg = config_lib.build({"randomize": {"friction": [0.5, 0.9]}}, {"randomize": "realistic"})
    assert cfg.randomize.name == "realistic"
    cfg = config_lib.build({"randomize": {"friction": [0.5, 0.9]}})
    assert cfg.randomize.friction == randomize.Range(0.5, 0.9) and cfg.randomize.name == "custom"
    assert config_lib.build({}).randomize == randomize.OFF


def test_a_worlds_draw_depends_on_the_seed_and_its_index_only():
    cfg = randomize.load("realistic")
    cfg = dataclasses.replace(cfg, push=randomize.load("push").push)
    whole = randomize.draw_worlds(cfg, SEED, 6)
    again = randomize.draw_worlds(cfg, SEED, 6)
    part = randomize.draw_worlds(cfg, SEED, 2, start=3)  # a chunk of worlds 3 and 4
    fewer = randomize.draw_worlds(cfg, SEED, 3)
    other = randomize.draw_worlds(cfg, SEED + 1, 6)
    for k, v in whole.items():
        np.testing.assert_array_equal(v, again[k])
        np.testing.assert_array_equal(v[3:5], part[k])
        np.testing.assert_array_equal(v[:3], fewer[k])
    assert not np.array_equal(whole["friction"], other["friction"])
    # one field's draw does not depend on whether another is drawn
    alone = randomize.draw_worlds(randomize.parse({"friction": [0.6, 1.2]}), SEED, 6)
    np.testing.assert_array_equal(alone["friction"], whole["friction"])
    # every draw lies in its range; whole periods are whole
    assert np.all((whole["friction"] >= 0.6) & (whole["friction"] <= 1.2))
    assert set(np.unique(whole["servo_delay_periods"])) <= {1, 2}
    assert whole["servo_delay_periods"].dtype == np.int32


def test_the_runner_batches_exactly_the_fields_it_says():
    cfg = config_lib.build({"run": {"batch": 3, "seconds": 0.1, "seed": SEED}, "randomize": "realistic"})
    _, (m, _, _, inits), _, axes = runner.prepare_sharded(cfg, info=False)
    names = runner.batched_model_fields(cfg)
    assert set(names) >= {"geom_friction", "body_mass", "actuator_gainprm"}
    for name in names:
        assert getattr(axes[0], name) == 0 and getattr(m, name).shape[0] == 3, name
    assert sum(a == 0 for a in jax.tree.leaves(axes[0])) == len(names)
    assert set(inits.robot) >= {"servo_delay_periods", "noise_key", "encoder_offset_rad"}
    none = config_lib.build({"run": {"batch": 3, "seconds": 0.1}})
    _, (_, _, _, inits_none), _, _ = runner.prepare_sharded(none, info=False)
    assert inits_none.robot == ()  # randomize: none adds nothing to the program


def _identity_draws(cfg, n):
    d = randomize.draw_worlds(cfg, SEED, n)
    identity = {"friction": 1.0, "torsional_friction_m": 0.005, "mass_scale": 1.0, "armature_scale": 1.0,
                "joint_damping_scale": 1.0, "servo_kp_scale": 1.0, "servo_kv_scale": 1.0}
    for k, v in d.items():
        if k in ("noise_key", "push_duration_s"):
            continue
        d[k] = np.full_like(v, identity.get(k, 0))
    d["push_start_s"][:] = 1e3  # never
    return d


@pytest.fixture(scope="module")
def effects():
    """One world per effect, standing (0.6 s of stand, then the first steps' references)."""
    cfg_all = dataclasses.replace(
        randomize.load("realistic"), sensor_delay_periods=randomize.Range(0.0, 3.0),
        servo_delay_periods=randomize.Range(0.0, 3.0),  # delay lines long enough for the draws below
        push=randomize.PushConfig(count=1, start_s=randomize.Range(0.2, 0.2), force_n=randomize.Range(0.0, 500.0),
                                  duration_s=randomize.Range(0.02, 0.02), direction_deg=randomize.Range(0.0, 0.0)))
    n = 12
    d = _identity_draws(cfg_all, n)
    d["mass_scale"][1] = 1.1
    d["trunk_com_offset_m"][2] = [0.02, 0.0, 0.0]
    d["servo_kp_scale"][3] = 0.5
    d["servo_delay_periods"][4] = 2
    d["encoder_offset_rad"][5] = 0.01
    d["sensor_delay_periods"][6] = 2
    d["ft_force_bias_n"][7, :, 2] = 5.0
    d["ft_force_noise_n"][8] = 3.0
    d["imu_attitude_bias_rad"][9] = [0.01, 0.0, 0.0]
    for w in (10, 11):  # a 10 N s forward push at 0.2 s; world 10 on a slippery floor
        d["push_start_s"][w] = 0.2
        d["push_force_n"][w] = [500.0, 0.0, 0.0]
    d["friction"][10] = 0.05
    cfg = config_lib.build({"run": {"batch": n, "seconds": 0.9, "seed": SEED, "controller": "position"},
                            "engine": {"joint_noise_rad": 0.0, "trace_every": 1}})
    cfg = dataclasses.replace(cfg, randomize=cfg_all)
    fn, (m, plan, params, inits), _ = runner.prepare(cfg)
    mj_model = runner.terrain_model(runner.terrain_spec("flat"))
    base = mjx.put_model(mj_model)
    none_axes = jax.tree.map(lambda _: None, base)
    m, _ = randomize.apply_to_model(cfg_all, mj_model, base, none_axes, d)
    robot = {k: v for k, v in d.items() if k not in randomize.MODEL_FIELDS}
    out = fn(m, plan, params, inits._replace(robot=jax.tree.map(np.asarray, robot)))
    tr = {k: np.asarray(v) for k, v in out.traces.items()}
    return tr, float(cfg.gait.control_dt_s)


def _standing(tr, key):
    t = tr["time_s"][0]
    return tr[key][:, (t > 0.3) & (t < 0.5)]


def test_nominal_draws_change_nothing(effects):
    tr, _ = effects
    np.testing.assert_allclose(tr["wrench_sensed"][0], tr["wrench"][0], atol=1e-4)  # the low-pass of a = 1 rounds
    np.testing.assert_allclose(tr["body_quat_sensed"][0], tr["body_quat"][0], atol=1e-6)
    np.testing.assert_array_equal(tr["joint_cmd_rad"][0], tr["joint_ref_rad"][0])
    assert np.all(tr["push_force_n"][0] == 0.0)


def test_a_heavier_robot_stands_on_its_weight(effects):
    tr, _ = effects
    fz = _standing(tr, "wrench")[..., 0].sum(-1).mean(-1)
    assert fz[0] == pytest.approx(rc.ROBOT_WEIGHT_N, rel=STATIC_FORCE_REL)
    assert fz[1] / fz[0] == pytest.approx(1.1, rel=STATIC_FORCE_REL)


def test_the_trunk_com_offset_moves_the_standing_zmp(effects):
    tr, _ = effects
    zmp_x = _standing(tr, "zmp_m")[..., 0].mean(-1)
    trunk_kg = float(rc.load_model().body_mass[rc.PELVIS_BODY_ID])
    assert zmp_x[2] - zmp_x[0] == pytest.approx(0.02 * trunk_kg / rc.TOTAL_MASS_KG, abs=ZMP_SHIFT_TOL_M)


def test_softer_servos_sag_in_proportion(effects):
    tr, _ = effects
    err = (_standing(tr, "joint_pos_rad") - _standing(tr, "joint_ref_rad"))[..., rc.KNEE].mean(-1)  # (worlds, 2)
    assert abs(err[0]).min() > 1e-4  # the knees do carry the load
    ratio = err[3].mean(0) / err[0].mean(0)
    assert np.all((ratio > SAG_RATIO_RANGE[0]) & (ratio < SAG_RATIO_RANGE[1])), ratio


def test_a_servo_delay_acts_on_the_command_of_periods_ago(effects):
    tr, _ = effects
    ref, cmd = tr["joint_ref_rad"][4], tr["joint_cmd_rad"][4]
    assert np.abs(np.diff(ref, axis=0)).max() > 1e-4  # the references do move (the first steps)
    np.testing.assert_array_equal(cmd[2:], ref[:-2])


def test_an_encoder_offset_shifts_the_joint_the_servo_holds(effects):
    tr, _ = effects
    np.testing.assert_allclose(tr["joint_cmd_rad"][5], tr["joint_ref_rad"][5] - 0.01, atol=1e-6)
    # the hip yaw carries almost no load, so it sits where its servo puts it (the loaded joints
    # also shift the robot's pose and their own sag)
    shift = (_standing(tr, "joint_pos_rad")[5] - _standing(tr, "joint_pos_rad")[0]).mean(0)[:, rc.HIP_YAW]
    np.testing.assert_allclose(shift, -0.01, atol=ENCODER_TOL_RAD)


def test_a_sensor_delay_shifts_the_readings_by_its_periods(effects):
    tr, _ = effects
    sensed, true = tr["body_quat_sensed"][6], tr["body_quat"][6]
    np.testing.assert_allclose(sensed[2:], true[:-2], atol=1e-6)
    assert np.abs(sensed[2:] - true[2:]).max() > 1e-5


def test_force_sensor_bias_and_noise(effects):
    tr, _ = effects
    d_bias = tr["wrench_sensed"][7, :, :, 0] - tr["wrench"][7, :, :, 0]
    np.testing.assert_allclose(d_bias, -5.0, atol=1e-3)  # the ground pushes against the sensor's reading
    d_noise = tr["wrench_sensed"][8, :, :, 0] - tr["wrench"][8, :, :, 0]
    assert np.std(d_noise) == pytest.approx(3.0, rel=NOISE_STD_REL)
    assert abs(np.mean(d_noise)) < 0.5


def test_an_imu_bias_tilts_the_attitude_it_reports(effects):
    tr, _ = effects
    dot = np.abs(np.sum(tr["body_quat_sensed"][9] * tr["body_quat"][9], axis=-1))
    np.testing.assert_allclose(2.0 * np.arccos(np.clip(dot, -1.0, 1.0)), 0.01, atol=IMU_ANGLE_TOL_RAD)


def test_a_push_gives_the_robot_its_impulse(effects):
    """The push's impulse is force x duration, and the robot's centre of mass gains a share of
    impulse / mass: on the nominal floor the standing feet hold, so the ground takes back part of
    it and can add none (the unpushed twin, world 0, subtracts the stance's own sway).  The
    slippery world's contacts chatter under the sliding feet (kilonewton spikes), so its speed is
    not a reference; its slide is, below."""
    tr, dt = effects
    impulse = tr["push_force_n"][10, :, 0].sum() * dt
    assert impulse == pytest.approx(500.0 * 0.02, rel=1e-5)
    t = tr["time_s"][0]
    before, after = np.searchsorted(t, 0.19), np.searchsorted(t, 0.25)  # the push: 0.2-0.22 s
    v = {w: np.gradient(tr["com_pos_m"][w, :, 0], dt) for w in (0, 11)}
    assert abs(v[11][before]) < 0.03  # it stood still before the push
    gain = (v[11][after] - v[11][before]) - (v[0][after] - v[0][before])
    assert PUSH_SHARE_MIN * impulse / rc.TOTAL_MASS_KG < gain < PUSH_SHARE_MAX * impulse / rc.TOTAL_MASS_KG
    # on the slippery floor the feet slide; on the nominal one they hold (until the first step)
    feet = tr["ankle_pos_m"][..., 0]
    standing = (t > 0.19) & (t < 0.55)
    slide = np.abs(feet[:, standing][:, -1] - feet[:, standing][:, 0]).max(-1)
    assert slide[0] < 0.001 and slide[11] < 0.002 and slide[10] > max(0.004, 3.0 * slide[11])


def test_sweeps_and_tuning_files_take_a_randomization(tmp_path):
    from bhr6p_jax.tune import gradient, sweep

    data = yaml.safe_load((ROOT / "sweeps" / "quick.yaml").read_text())
    plain = sweep.parse(data)
    assert plain.randomize == "none" and "randomize" not in plain.resolved()  # earlier files still match
    s = sweep.parse({**data, "randomize": "realistic"})
    assert s.resolved()["randomize"] == "realistic" and s.run_config().randomize.name == "realistic"
    assert sweep.parse(data, randomize="push").run_config().randomize.push_on  # --randomize wins
    assert sweep.best_config(s, {})["randomize"] == "realistic"  # its best replays the same robots
    assert "randomize" not in sweep.best_config(plain, {})
    (tmp_path / "r.yaml").write_text("friction: [0.5, 0.7]\n")
    s = sweep.parse({**data, "randomize": "r.yaml"}, base=tmp_path)  # a file next to the sweep file
    assert s.run_config().randomize.friction == randomize.Range(0.5, 0.7)
    with pytest.raises(config_lib.ConfigError, match="^randomize: unknown randomize preset 'nope'"):
        sweep.parse({**data, "randomize": "nope"})
    with pytest.raises(config_lib.ConfigError, match="^randomize: expected a preset name"):
        sweep.parse({**data, "randomize": 3})
    tdata = yaml.safe_load((ROOT / "configs" / "tune" / "quick.yaml").read_text())
    t = gradient.parse({**tdata, "randomize": "realistic"})
    assert t.resolved()["randomize"] == "realistic"
    assert t.run_config(t.train).randomize.name == "realistic"
    assert gradient.tuned_config(t, {})["randomize"] == "realistic"
    assert "randomize" not in gradient.parse(tdata).resolved()


def test_the_defaults_are_the_models_own_values():
    """A key at its default changes nothing: the friction defaults are the MJCF's."""
    m = rc.load_model()
    for gid in (*np.ravel(rc.SOLE_GEOM_IDS), *np.ravel(rc.SOLE_EDGE_GEOM_IDS), rc.FLOOR_GEOM_ID):
        assert m.geom_friction[gid, 0] == randomize.OFF.friction.lo
        assert m.geom_friction[gid, 1] == pytest.approx(randomize.OFF.torsional_friction_m.lo)
