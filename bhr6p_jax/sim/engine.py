"""Batched closed-loop rollout: ``jit(vmap(scan(control step + MJX substeps)))``.

One control step (period ``control_dt_s``) reads the sensors, asks the
controller for per-leg ankle adjustments, turns planned pelvis and ankle poses
plus adjustments into joint references by analytic leg inverse kinematics,
writes them to the position servos and advances MJX by ``substeps`` physics
steps.  Worlds are independent under ``vmap``: a world whose physics turns
non-finite is flagged ``diverged`` and cannot touch any other world's numbers.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from bhr6p_jax import metrics as metrics_lib
from bhr6p_jax.control import heading as heading_lib
from bhr6p_jax.control import stabilizer as stabilizer_lib
from bhr6p_jax.control.base import Controller, Obs
from bhr6p_jax.planning import Plan
from bhr6p_jax.robot import constants as rc
from bhr6p_jax.robot import kinematics as kin
from bhr6p_jax.sim import randomize as randomize_lib
from bhr6p_jax.sim import sharding


@dataclass(frozen=True)
class EngineConfig:
    """Static settings of a rollout (hashable; a change recompiles)."""

    control_dt_s: float = 0.004
    walk_start_s: float = 0.6  # metrics of speed start here (after the stand)
    trace_every: int = 0  # control steps per trace sample; 0 = no traces
    fall: metrics_lib.FallCriteria = field(default_factory=metrics_lib.FallCriteria)
    joint_noise_rad: float = 0.01  # std of the initial joint perturbation per world (worlds differ)
    ft_noise_n: float = 0.0  # std of force/torque sensor noise per world and step
    checkpoint_steps: bool = False  # jax.checkpoint each control step (for reverse mode)
    # Truncated backpropagation: gradients flow within windows of this many control steps and
    # stop (jax.lax.stop_gradient on the carried state) between them; 0 = one window.
    window_steps: int = 0
    surrogate: metrics_lib.SurrogateConfig = field(default_factory=metrics_lib.SurrogateConfig)
    # [start, end) of the samples that ``window_peak_fz_n`` counts [s]: an experiment's event (the
    # landing onto Fig. 10's stair) without the rest of its course.
    peak_window_s: tuple[float, float] = (0.0, float("inf"))
    # Sensors in every physics substep, as plain ``mjx.step`` computes them (one step in the
    # compiled loop).  False computes them in the last substep of each control period only, the
    # one whose values the controller reads; sensors do not feed back into the physics, so a
    # step's state is bitwise the same (tests/test_sim.py), and a rollout differs only by the
    # float rounding of a differently compiled loop; the price is a second copy of the step.
    sensors_every_substep: bool = True
    scan_unroll: int = 1  # control steps per iteration of the compiled loop (``lax.scan``'s unroll)
    # Heading hold through the stance hip's yaw (not in the paper; off by default):
    # :mod:`bhr6p_jax.control.heading`.
    heading: heading_lib.HeadingConfig = field(default_factory=heading_lib.HeadingConfig)
    # The walking stabilizer around the hierarchy (ground re-referencing, swing attitude,
    # capture-point feedback, foot-force difference; not in the paper):
    # :mod:`bhr6p_jax.control.stabilizer`.  The runner turns it off for every controller but
    # ``hierarchical`` (:func:`for_controller`).
    stabilizer: stabilizer_lib.StabilizerConfig = field(default_factory=stabilizer_lib.StabilizerConfig)
    # Randomized robot, sensors and pushes (:mod:`bhr6p_jax.sim.randomize`): a run config's own
    # ``randomize`` section, which the runner puts here; none by default.
    randomize: randomize_lib.RandomizeConfig = randomize_lib.OFF

    def validate(self) -> "EngineConfig":
        for name in ("trace_every", "window_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"engine.{name}: must be >= 0, got {getattr(self, name)}")
        w = self.peak_window_s
        if len(w) != 2 or not 0.0 <= w[0] < w[1]:
            raise ValueError(f"engine.peak_window_s: must be [start, end) with 0 <= start < end, got {list(w)}")
        if self.scan_unroll < 1:
            raise ValueError(f"engine.scan_unroll: must be >= 1, got {self.scan_unroll}")
        for name in ("joint_noise_rad", "ft_noise_n"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"engine.{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("heading", "stabilizer"):
            try:
                getattr(self, name).validate()
            except ValueError as err:
                raise ValueError(f"engine.{name}.{err}" if name == "stabilizer" else f"engine.{name}: {err}") from None
        return self


# The loops beyond the paper belong to ``hierarchical`` alone: ``paper`` is the paper's
# hierarchy as printed, and the baselines are what the paper compares against.
STABILIZED_CONTROLLERS = ("hierarchical",)


def for_controller(cfg: EngineConfig, name: str) -> EngineConfig:
    """``cfg`` as it applies to controller ``name``: the stabilizer and the heading hold (both
    beyond the paper) stay only for :data:`STABILIZED_CONTROLLERS`."""
    if name in STABILIZED_CONTROLLERS:
        return cfg
    return dataclasses.replace(cfg, stabilizer=stabilizer_lib.OFF, heading=heading_lib.OFF)


class WorldInit(NamedTuple):
    qpos: jnp.ndarray  # (nq,)
    key: jnp.ndarray  # PRNG key
    terrain: Any = ()  # per-world terrain description, read by ``mocap_fn``
    robot: Any = ()  # per-world draws of the randomized robot (randomize.sample), read by the engine


def substeps_for(mj_model: mujoco.MjModel, control_dt_s: float) -> int:
    n = round(control_dt_s / mj_model.opt.timestep)
    if n < 1 or abs(n * mj_model.opt.timestep - control_dt_s) > 1e-9:
        raise ValueError(
            f"control_dt_s={control_dt_s} is not a multiple of the physics timestep {mj_model.opt.timestep}"
        )
    return n


def _rot_pitch_roll(pitch, roll):
    cp, sp, cr, sr = jnp.cos(pitch), jnp.sin(pitch), jnp.cos(roll), jnp.sin(roll)
    ry = jnp.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = jnp.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return ry @ rx


def _rot_yaw(yaw):
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def joint_references(pelvis_pos_m, ankle_pos_m, adjustment, yaw_offset_rad=None,
                     foot_tilt_rad=None, pelvis_tilt_rad=None):
    """Leg IK of the planned poses plus adjustments -> (2, 6) joint references.

    ``yaw_offset_rad`` (2,), optional: each foot's yaw relative to the pelvis
    (the heading hold's output), applied before the pitch and roll adjustments.
    ``foot_tilt_rad`` (2, 2), optional: [pitch, roll] of each foot's reference
    (the ground it stands on), added to the adjustment's.  ``pelvis_tilt_rad``
    (2, 2), optional: the trunk [pitch, roll] each leg's IK takes (upright if absent).
    """
    eye = jnp.eye(3)
    qs = []
    for leg in range(2):
        ankle = ankle_pos_m[leg] + jnp.array([0.0, 0.0, 1.0]) * adjustment[leg, 0]
        pitch, roll = adjustment[leg, 1], adjustment[leg, 2]
        if foot_tilt_rad is not None:
            pitch, roll = pitch + foot_tilt_rad[leg, 0], roll + foot_tilt_rad[leg, 1]
        foot_rot = _rot_pitch_roll(pitch, roll)
        if yaw_offset_rad is not None:
            foot_rot = _rot_yaw(yaw_offset_rad[leg]) @ foot_rot
        pelvis_rot = eye if pelvis_tilt_rad is None else _rot_pitch_roll(pelvis_tilt_rad[leg, 0], pelvis_tilt_rad[leg, 1])
        qs.append(kin.leg_ik(pelvis_pos_m, pelvis_rot, ankle, foot_rot, leg))
    return jnp.stack(qs)


def initial_qpos(mj_model: mujoco.MjModel, plan: Plan):
    """Standing pose of the plan's first instant, soles on the z = 0 plane."""
    qpos = jnp.asarray(mj_model.qpos0, jnp.float32)
    qpos = qpos.at[rc.ROOT_QPOS_ADR : rc.ROOT_QPOS_ADR + 3].set(plan.pelvis_pos_m[0])
    qpos = qpos.at[rc.ROOT_QPOS_ADR + 3 : rc.ROOT_QPOS_ADR + 7].set(jnp.array([1.0, 0.0, 0.0, 0.0]))
    q_legs = joint_references(plan.pelvis_pos_m[0], plan.ankle_pos_m[0], jnp.zeros((2, 3)))
    return qpos.at[jnp.asarray(rc.LEG_QPOS_ADR)].set(q_legs)


def _readings(d: mjx.Data) -> randomize_lib.Readings:
    """What the robot's sensors and encoders read, as the simulator gives them."""
    return randomize_lib.Readings(
        force=d.sensordata[jnp.asarray(rc.FORCE_SENSOR_IDX)],
        torque=d.sensordata[jnp.asarray(rc.TORQUE_SENSOR_IDX)],
        quat=d.sensordata[jnp.asarray(rc.BODY_QUAT_IDX)],
        gyro=d.sensordata[jnp.asarray(rc.BODY_GYRO_IDX)],
        joint_pos=d.qpos[jnp.asarray(rc.LEG_QPOS_ADR)],
    )


def _observe(d: mjx.Data, plan_t, weight_n, noise, readings: randomize_lib.Readings | None = None):
    """The controller's observation from ``readings`` (default: the simulator's own) and the
    (2, 6) ground wrench they give."""
    r = _readings(d) if readings is None else readings
    foot_rot = d.site_xmat[jnp.asarray(rc.FT_SITE_IDS)].reshape(2, 3, 3)
    wrench6 = kin.ground_wrench(r.force, r.torque, foot_rot) + noise  # (2, 6) [f, tau], foot frame
    gen = kin.foot_generalized_force(wrench6)
    obs = Obs(
        wrench=gen,
        wrench_des=plan_t.wrench_des,
        ankle_height_planned_m=plan_t.ankle_height_m,
        ankle_pos_planned_m=plan_t.ankle_pos_m,
        support_planned=plan_t.support,
        body_quat=r.quat,
        gyro_rad_s=r.gyro,
        joint_pos_rad=r.joint_pos,
        weight_n=weight_n,
        time_s=plan_t.time_s,
    )
    return obs, wrench6


def _sole_zmp(ankle_pos_m, force_w, torque_w):
    """ZMP (world x, y) of both feet's world wrenches about their ankle points (2, 3) each: each
    foot's centre of pressure on its sole plane (``ANKLE_TO_SOLE_M`` below the ankle), the ZMP
    their Fz-weighted mean."""
    num = jnp.zeros(2)
    fz_tot = 0.0
    h = rc.ANKLE_TO_SOLE_M
    for leg in range(2):
        a, f_w, t_w = ankle_pos_m[leg], force_w[leg], torque_w[leg]
        fz = jnp.maximum(f_w[2], 0.0)
        px = a[0] * f_w[2] - t_w[1] - h * f_w[0]
        py = a[1] * f_w[2] + t_w[0] - h * f_w[1]
        num = num + jnp.where(f_w[2] > 0.0, jnp.array([px, py]), 0.0)
        fz_tot = fz_tot + fz
    return num / jnp.maximum(fz_tot, 1e-3)


def measured_zmp(d: mjx.Data, wrench6):
    """ZMP of both feet together from per-foot wrenches (2, 6) in the foot frames (world x, y).

    Each foot's wrench is rotated to the world and its centre of pressure taken
    on that foot's sole plane; the ZMP is their Fz-weighted mean.
    """
    rot = [d.site_xmat[rc.FT_SITE_IDS[leg]].reshape(3, 3) for leg in range(2)]
    ankle = jnp.stack([d.site_xpos[rc.FT_SITE_IDS[leg]] for leg in range(2)])
    force_w = jnp.stack([rot[leg] @ wrench6[leg, :3] for leg in range(2)])
    torque_w = jnp.stack([rot[leg] @ wrench6[leg, 3:] for leg in range(2)])
    return _sole_zmp(ankle, force_w, torque_w)


def contact_zmp(d: mjx.Data):
    """ZMP (world x, y) of the ground's contact forces on both feet (``d.cfrc_ext``).

    Each foot's centre of pressure is taken on its sole plane, as in :func:`measured_zmp`.  The
    metrics use :func:`measured_zmp`, the ZMP a robot's force/torque sensors give, and those
    also read a swinging foot's own inertia (``kin.ground_wrench``), which no ground carries.
    This is the ground's own ZMP, traced beside it so that the difference can be seen
    (``benchmarks/RESULTS.md``, "What the flat ZMP error is not").
    """
    # [torque, force] about the robot's centre of mass; MJX 3.17 keeps it with its JAX
    # implementation's data (reading it from ``Data`` itself is deprecated there)
    frc = jnp.stack([d._impl.cfrc_ext[int(rc.FOOT_BODY_IDS[leg])] for leg in range(2)])
    ankle = jnp.stack([d.site_xpos[rc.FT_SITE_IDS[leg]] for leg in range(2)])
    com = d.subtree_com[rc.PELVIS_BODY_ID]
    force_w = frc[:, 3:]
    torque_w = frc[:, :3] + jnp.cross(com[None, :] - ankle, force_w)  # moved to the ankle points
    return _sole_zmp(ankle, force_w, torque_w)


def _ctrl(ctrl, q_ref):
    """Joint references (2, 6) into the servo control vector."""
    return ctrl.at[jnp.asarray(rc.LEG_ACTUATOR_IDS)].set(q_ref)


class Rollout(NamedTuple):
    metrics: metrics_lib.Metrics
    traces: dict


def make_rollout(
    mj_model: mujoco.MjModel,
    controller: Controller,
    cfg: EngineConfig,
    model_in_axes: Any = None,
    step_with_info: Callable | None = None,
    mocap_fn: Callable | None = None,
    mesh: jax.sharding.Mesh | None = None,
):
    """Build ``rollout(mjx_model, plan, params, inits) -> Rollout`` (jitted).

    ``params`` and ``inits`` carry a leading world axis; ``mjx_model`` is
    batched along the fields that ``model_in_axes`` marks ``0`` (``None``: one
    model for all worlds).  ``step_with_info(params, state, obs, dt_s) ->
    (adjustment, state, info)``, the controller's step plus a dict of
    diagnostics, replaces ``controller.step`` when traces are on, and ``info`` is
    traced.  ``mocap_fn(terrain, time_s) -> (mocap_pos,
    mocap_quat)`` moves kinematic terrain (a rotating platform) each control step.
    With a ``mesh`` (see :mod:`bhr6p_jax.sim.sharding`) the world axis is split over its
    devices; the batch must then be a multiple of ``mesh.size``.
    """
    substeps = substeps_for(mj_model, cfg.control_dt_s)
    weight_n = float(rc.ROBOT_WEIGHT_N)
    dt = cfg.control_dt_s
    unroll = int(cfg.scan_unroll)
    rz = cfg.randomize
    sensing = rz.sensors_on or rz.varies("encoder_offset_rad")
    servo = rz.servo_on
    push = rz.push_on
    # The stabilizer predicts the command delay the robot is built with (its least servo delay;
    # none on the ideal robot), not the drawn part of it (control/stabilizer.py).
    stab_cfg = cfg.stabilizer.for_robot(int(rz.servo_delay_periods.lo))

    def world(m: mjx.Model, plan: Plan, params, init: WorldInit):
        key_j, key_n = jax.random.split(init.key)
        qpos = init.qpos
        if cfg.joint_noise_rad > 0.0:
            leg_adr = jnp.asarray(rc.LEG_QPOS_ADR)
            qpos = qpos.at[leg_adr].add(cfg.joint_noise_rad * jax.random.normal(key_j, (2, 6)))
        d = mjx.make_data(m)
        d = d.replace(qpos=qpos, ctrl=_ctrl(d.ctrl, qpos[jnp.asarray(rc.LEG_QPOS_ADR)]))
        if mocap_fn is not None:
            mpos, mquat = mocap_fn(init.terrain, plan.time_s[0])
            d = d.replace(mocap_pos=mpos, mocap_quat=mquat)
        d = mjx.forward(m, d)
        acc = metrics_lib.init_accum(plan.pelvis_pos_m[0, 0])
        cstate = controller.init(params)
        hstate = heading_lib.heading_init(d.qpos.dtype)
        sstate = stabilizer_lib.stabilizer_init(d.qpos.dtype)
        robot = init.robot
        rstate = ()
        if sensing or servo:
            rstate = randomize_lib.sensor_init(rz, _readings(d), qpos[jnp.asarray(rc.LEG_QPOS_ADR)])

        # the hierarchy's parameters carry the multipliers of the stabilizer's gains
        gains = getattr(params, "stabilizer", None)

        def control_step(carry, xs):
            d, cstate, acc, hstate, sstate, rstate = carry
            plan_t, k = xs
            noise = jnp.zeros((2, 6))
            if cfg.ft_noise_n > 0.0:
                noise = cfg.ft_noise_n * jax.random.normal(jax.random.fold_in(key_n, k), (2, 6))
            # ``obs`` is what the controller reads; ``wrench6`` and ``true_wrench`` the ground wrench
            # as the simulator gives it (with ``ft_noise_n``'s noise, as before), which the metrics
            # judge: they differ where the randomized sensors err.
            obs, wrench6 = _observe(d, plan_t, weight_n, noise)
            true_wrench, true_quat = obs.wrench, obs.body_quat
            if sensing:
                sensed, rstate = randomize_lib.sensor_step(rz, robot, rstate, _readings(d), k, dt)
                obs, _ = _observe(d, plan_t, weight_n, noise, sensed)
            stab = cfg.stabilizer.on
            if stab:
                corr, sstate = stabilizer_lib.stabilizer_step(stab_cfg, sstate, obs, plan_t, dt, gains)
                obs_c = obs._replace(wrench=corr.wrench, wrench_des=corr.wrench_des, ground_offset_m=corr.ground_offset_m)
            else:
                obs_c = obs
            info = {}
            if cfg.trace_every and step_with_info is not None:
                adjustment, cstate_new, info = step_with_info(params, cstate, obs_c, dt)
            else:
                adjustment, cstate_new = controller.step(params, cstate, obs_c, dt)
            if stab:
                sstate = stabilizer_lib.record_adjustment(stab_cfg, sstate, adjustment)
            yaw_offset = None
            if cfg.heading.on:
                yaw_offset, hstate = heading_lib.heading_step(cfg.heading, hstate, obs, dt)
            if stab:
                ankle_ref = plan_t.ankle_pos_m.at[:, 2].add(corr.ankle_offset_m)
                q_ref = joint_references(plan_t.pelvis_pos_m + corr.pelvis_offset_m, ankle_ref, adjustment,
                                         yaw_offset, corr.foot_tilt_rad, corr.ik_tilt_rad)
            else:
                q_ref = joint_references(plan_t.pelvis_pos_m, plan_t.ankle_pos_m, adjustment, yaw_offset)
            q_servo = q_ref
            if servo:
                q_servo, rstate = randomize_lib.servo_command(rz, robot, rstate, q_ref)
            d_in = d.replace(ctrl=_ctrl(d.ctrl, q_servo))
            if push:
                f_push = randomize_lib.push_force(robot, plan_t.time_s, dt)
                d_in = d_in.replace(xfrc_applied=d_in.xfrc_applied.at[rc.PELVIS_BODY_ID, :3].set(f_push))
            if mocap_fn is not None:
                mpos, mquat = mocap_fn(init.terrain, plan_t.time_s + dt)
                d_in = d_in.replace(mocap_pos=mpos, mocap_quat=mquat)

            if cfg.sensors_every_substep:
                d_new = jax.lax.fori_loop(0, substeps, lambda _, dd: mjx.step(m, dd), d_in)
            else:  # the substeps before the last skip the sensors
                quiet = m.replace(opt=m.opt.replace(disableflags=m.opt.disableflags | mjx.DisableBit.SENSOR))
                d_new = jax.lax.fori_loop(0, substeps - 1, lambda _, dd: mjx.step(quiet, dd), d_in)
                d_new = mjx.step(m, d_new)
            finite = jnp.all(jnp.isfinite(d_new.qpos)) & jnp.all(jnp.isfinite(d_new.qvel))
            # A diverged world keeps its last finite state so it stays cheap and
            # its (frozen) metrics stay finite; it is flagged in the metrics.
            keep = lambda new, old: jnp.where(finite, new, old)
            d_next = d_new.replace(
                qpos=keep(d_new.qpos, d.qpos),
                qvel=keep(d_new.qvel, d.qvel),
                qacc_warmstart=keep(d_new.qacc_warmstart, d.qacc_warmstart),
            )
            zmp = measured_zmp(d, wrench6)
            # The planned ZMP placed on the feet where they really are: a robot
            # that drifted sideways is judged on balance, not on its heading.
            # F^d's torques include the moment of the planned horizontal force at the sole
            # (``GaitConfig.shear_torque``; zero without it), so that force goes in here too.
            share_des = obs.wrench_des[:, 0] / jnp.maximum(jnp.sum(obs.wrench_des[:, 0]), 1e-6)
            f_xy_des = share_des[:, None] * plan_t.force_xy_n[None, :]
            des6 = jnp.stack(
                [f_xy_des[:, 0], f_xy_des[:, 1], obs.wrench_des[:, 0], obs.wrench_des[:, 2], obs.wrench_des[:, 1],
                 jnp.zeros(2)],
                axis=-1,
            )
            zmp_des = measured_zmp(d, des6)
            pelvis_pos = d.qpos[rc.ROOT_QPOS_ADR : rc.ROOT_QPOS_ADR + 3]
            pelvis_quat = d.qpos[rc.ROOT_QPOS_ADR + 3 : rc.ROOT_QPOS_ADR + 7]
            ankle_z = jnp.stack([d.site_xpos[s][2] for s in rc.FT_SITE_IDS])
            acc = metrics_lib.update(
                acc,
                crit=cfg.fall,
                finite=finite,
                time_s=plan_t.time_s,
                walk_start_s=cfg.walk_start_s,
                pelvis_pos_m=pelvis_pos,
                pelvis_quat=pelvis_quat,
                ankle_z_m=ankle_z,
                fz_n=true_wrench[:, 0],
                fz_des_n=obs.wrench_des[:, 0],
                zmp_m=zmp,
                zmp_ref_m=zmp_des,
                weight_n=weight_n,
                wrench=true_wrench,
                sur=cfg.surrogate,
                peak_window_s=cfg.peak_window_s,
            )
            trace = None
            if cfg.trace_every:
                trace = {
                    "time_s": plan_t.time_s,
                    "pelvis_pos_m": pelvis_pos,
                    "pelvis_quat": pelvis_quat,
                    # the robot's centre of mass (of the step's start): what a push or the
                    # ground's force moves, where the pelvis also turns
                    "com_pos_m": d.subtree_com[rc.PELVIS_BODY_ID],
                    "ankle_pos_m": jnp.stack([d.site_xpos[s] for s in rc.FT_SITE_IDS]),
                    "zmp_m": zmp,
                    "zmp_contact_m": contact_zmp(d),
                    "zmp_ref_m": plan_t.zmp_ref_m,
                    "zmp_des_on_feet_m": zmp_des,
                    "wrench": true_wrench,
                    # the ground's force on each foot in its frame: measured_zmp takes its
                    # horizontal part at the sole, so reading zmp_m needs it
                    "force_n": wrench6[:, :3],
                    "wrench_des": obs.wrench_des,
                    "force_xy_des_n": f_xy_des,
                    "joint_ref_rad": q_ref,
                    # the measured leg joints: with the pelvis pose, the robot's whole pose (a
                    # video of a fall shows the legs as they were, not as they were told to be)
                    "joint_pos_rad": d.qpos[rc.LEG_QPOS_ADR],
                    "adjustment": adjustment,
                }
                if sensing:  # what the controller read, beside what the sensors would have read
                    trace["wrench_sensed"] = obs.wrench
                    trace["body_quat"] = true_quat
                    trace["body_quat_sensed"] = obs.body_quat
                if servo:
                    trace["joint_cmd_rad"] = q_servo  # what the servos act on: delayed, less the encoder offsets
                if push:
                    trace["push_force_n"] = f_push
                if yaw_offset is not None:
                    trace["yaw_offset_rad"] = yaw_offset
                if stab:
                    trace["ground_z_m"] = sstate.ground_z_m
                    trace["ground_tilt_rad"] = sstate.ground_tilt_rad
                    trace["contact"] = sstate.contact
                    trace["zmp_shift_m"] = corr.zmp_shift_m
                    trace["ankle_offset_m"] = corr.ankle_offset_m
                trace.update(info)
            return (d_next, cstate_new, acc, hstate, sstate, rstate), trace

        if cfg.checkpoint_steps:
            control_step = jax.checkpoint(control_step)

        n_steps = plan.time_s.shape[0]
        ks = jnp.arange(n_steps)
        if cfg.window_steps and cfg.trace_every:
            raise ValueError("window_steps and trace_every cannot be combined")
        if cfg.window_steps:
            w = cfg.window_steps
            n_windows = n_steps // w
            n_used = n_windows * w
            xs = jax.tree.map(lambda a: a[:n_used].reshape((n_windows, w) + a.shape[1:]), (plan, ks))

            def truncate(carry):
                # The state's history is cut, but the parameters' direct path is kept: each
                # controller-state leaf keeps its value and takes the derivative that
                # ``controller.init`` gives it (the gains computed from the parameters; zero
                # for filter states that start at rest).  The metrics' accumulator is not the
                # state: it keeps its derivative, so the loss terms of every window count, each
                # differentiated from its own window's start (cut there, the loss would have
                # only the last window's derivative).
                acc_c = carry[2]
                d_c, cstate_c, _, hstate_c, sstate_c, rstate_c = jax.lax.stop_gradient(carry)
                fresh = controller.init(params)
                cstate_c = jax.tree.map(lambda v, f: v + (f - jax.lax.stop_gradient(f)), cstate_c, fresh)
                return d_c, cstate_c, acc_c, hstate_c, sstate_c, rstate_c

            def window(carry, xs_window):
                carry, _ = jax.lax.scan(control_step, truncate(carry), xs_window, unroll=unroll)
                return carry, None

            carry, _ = jax.lax.scan(window, (d, cstate, acc, hstate, sstate, rstate), xs)
            if n_used < n_steps:  # the tail, a last shorter window
                tail = jax.tree.map(lambda a: a[n_used:], (plan, ks))
                carry, _ = jax.lax.scan(control_step, truncate(carry), tail)
            acc = carry[2]
            traces = {}
        elif cfg.trace_every:
            every = cfg.trace_every
            n_chunks = n_steps // every
            n_used = n_chunks * every
            xs = jax.tree.map(lambda a: a[:n_used].reshape((n_chunks, every) + a.shape[1:]), (plan, ks))

            def chunk(carry, xs_chunk):
                carry, traces = jax.lax.scan(control_step, carry, xs_chunk, unroll=unroll)
                return carry, jax.tree.map(lambda a: a[-1], traces)

            (_, _, acc, _, _, _), traces = jax.lax.scan(chunk, (d, cstate, acc, hstate, sstate, rstate), xs)
        else:
            (_, _, acc, _, _, _), _ = jax.lax.scan(control_step, (d, cstate, acc, hstate, sstate, rstate), (plan, ks),
                                                   unroll=unroll)
            traces = {}
        return Rollout(metrics_lib.finalize(acc, cfg.walk_start_s, cfg.surrogate), traces)

    axes = sharding.rollout_axes(model_in_axes)
    batched = jax.vmap(world, in_axes=axes)
    if mesh is None:
        return jax.jit(batched)
    return sharding.shard(batched, mesh, axes)
