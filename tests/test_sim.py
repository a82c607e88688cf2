"""Closed-loop rollouts: walking at 1-3 km/h under position control, the
hierarchical controller at 4.09 km/h, NaN isolation, and the CLI's JSON.

One compiled rollout per controller serves every test (the plan is an
argument, so other speeds reuse it).
"""
import json
import subprocess
import sys

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from bhr6p_jax import config as config_lib
from bhr6p_jax.planning import GaitConfig, make_plan
from bhr6p_jax.robot import constants as rc
from bhr6p_jax.sim import engine, runner

SECONDS = 10.0
WORLDS = 2
SPEED_RTOL = 0.10  # the brief's "mean speed within 10 % of the command"
COM_MODEL_TOL_M = 0.005  # planner CoM constants against the model's CoM


def _prepare(controller, speed_kmh=3.0, trace_every=0):
    cfg = config_lib.build(
        {},
        {
            "run.batch": WORLDS,
            "run.seconds": SECONDS,
            "run.controller": controller,
            "gait.speed_kmh": speed_kmh,
            "engine.trace_every": trace_every,
        },
    )
    fn, args, _ = runner.prepare(cfg)
    return cfg, fn.lower(*args).compile(), args


@pytest.fixture(scope="module")
def position():
    return _prepare("position")


def _with_speed(cfg, args, speed_kmh):
    m, _, params, inits = args
    plan = make_plan(cfg.gait, SECONDS, speed_kmh=speed_kmh)
    return m, plan, params, inits


@pytest.mark.parametrize("speed_kmh", [1.0, 2.0, 3.0])
def test_position_control_walks_flat(position, speed_kmh):
    cfg, compiled, args = position
    out = compiled(*_with_speed(cfg, args, speed_kmh))
    m = jax.tree.map(np.asarray, out.metrics)
    assert not m.fallen.any() and not m.diverged.any()
    np.testing.assert_allclose(m.speed_kmh, speed_kmh, rtol=SPEED_RTOL)


def test_diverged_world_is_flagged_and_isolated(position):
    cfg, compiled, args = position
    m, plan, params, inits = args
    clean = jax.tree.map(np.asarray, compiled(m, plan, params, inits).metrics)
    bad_qpos = inits.qpos.at[0, rc.ROOT_QPOS_ADR + 2].set(jnp.nan)
    poisoned = jax.tree.map(np.asarray, compiled(m, plan, params, inits._replace(qpos=bad_qpos)).metrics)
    assert poisoned.diverged[0] and not poisoned.diverged[1:].any()
    for name, a, b in zip(clean._fields, clean, poisoned):
        np.testing.assert_array_equal(a[1:], b[1:], err_msg=name)
    assert np.all(np.isfinite(poisoned.impact_peak_n))


def test_hierarchical_walks_at_paper_speed():
    cfg, compiled, args = _prepare("hierarchical", speed_kmh=4.09, trace_every=25)
    m, plan, params, inits = args
    out = compiled(m, plan, params, inits)
    met = jax.tree.map(np.asarray, out.metrics)
    assert not met.fallen.any() and not met.diverged.any()
    np.testing.assert_allclose(met.speed_kmh, 4.09, rtol=SPEED_RTOL)
    # Traces carry the controller's diagnostics; K_H + K_C = 1 per leg.
    tr = jax.tree.map(np.asarray, out.traces)
    assert tr["k_h"].shape[:2] == (WORLDS, int(SECONDS / cfg.gait.control_dt_s) // 25)
    np.testing.assert_allclose(tr["k_h"] + tr["k_c"], 1.0, atol=1e-6)
    # The trunk stays upright (tilt under 15 deg at every sample).
    q = tr["pelvis_quat"]
    tilt = np.arccos(np.clip(1 - 2 * (q[..., 1] ** 2 + q[..., 2] ** 2), -1, 1))
    assert tilt.max() < np.radians(15)


def test_planner_com_constants_match_the_model():
    gait = GaitConfig()
    mj_model = rc.load_model()
    data = mujoco.MjData(mj_model)
    data.qpos[:] = np.asarray(engine.initial_qpos(mj_model, make_plan(gait, 1.0)))
    mujoco.mj_kinematics(mj_model, data)
    mujoco.mj_comPos(mj_model, data)
    com = data.subtree_com[rc.PELVIS_BODY_ID]
    pelvis = data.qpos[rc.ROOT_QPOS_ADR : rc.ROOT_QPOS_ADR + 3]
    assert abs(com[2] - gait.com_height_m) < COM_MODEL_TOL_M
    assert abs((com[0] - pelvis[0]) - gait.com_ahead_of_pelvis_m) < COM_MODEL_TOL_M


def test_cli_rollout_json(tmp_path):
    """The CLI end to end on a tiny batch: one JSON object on stdout with the documented keys."""
    out_dir = tmp_path / "run"
    res = subprocess.run(
        [sys.executable, "-m", "bhr6p_jax.cli", "rollout", "--controller", "position", "--batch", "2",
         "--seconds", "1", "--json", "--out", str(out_dir)],
        capture_output=True, text=True, timeout=600,
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    for key in ("fall_rate", "impact_peak_n", "speed_kmh", "distance_m", "zmp_rms_m", "diverged", "worlds",
                "seconds", "wall_s"):
        assert key in summary
    assert set(summary["impact_peak_n"]) == {"median", "p95", "max"}
    assert summary["worlds"] == 2 and summary["fall_rate"] == 0.0
    assert (out_dir / "metrics.json").is_file() and (out_dir / "traces.npz").is_file()


def test_sensors_skipped_in_a_substep_leave_the_physics_unchanged():
    """``sensors_every_substep: false`` steps all but the last substep with the sensors disabled;
    that must change nothing but the (unread) sensor values of that substep."""
    from mujoco import mjx

    m = mujoco.MjModel.from_xml_path(str(rc.model_path()))
    mx = mjx.put_model(m)
    quiet = mx.replace(opt=mx.opt.replace(disableflags=mx.opt.disableflags | mjx.DisableBit.SENSOR))
    d = mjx.make_data(mx)
    q0 = jnp.asarray(m.qpos0).at[2].add(0.02)  # dropped onto the floor: contacts in the step
    d = d.replace(qpos=q0, qvel=jnp.zeros(m.nv).at[0].set(0.1))

    @jax.jit
    def two_steps(d):
        both = mjx.step(mx, mjx.step(mx, d))
        skipped = mjx.step(mx, mjx.step(quiet, d))
        first_quiet = mjx.step(quiet, d)
        return both, skipped, first_quiet

    both, skipped, first_quiet = two_steps(d)
    for name in ("qpos", "qvel", "qacc", "sensordata"):
        np.testing.assert_array_equal(np.asarray(getattr(skipped, name)), np.asarray(getattr(both, name)), err_msg=name)
    assert np.all(np.asarray(first_quiet.sensordata) == 0.0)  # the quiet step computed none
