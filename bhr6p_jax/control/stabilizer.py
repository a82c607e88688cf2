"""Walking stabilizer for blind ground: the loops beyond the paper's ankle controllers.

Not in the paper.  The hierarchy of Fig. 2 adjusts each ankle around a plan made
for flat ground.  Nothing in it re-references that plan to the ground the feet
meet, closes a loop on the centre of mass or puts the trunk's attitude into the
swing leg, so a blind walk turns every height or slope error into leg-length
error and trunk tilt.  The position-controlled humanoids that walk blind on
uneven ground (Kajita et al. 2010, "Biped walking stabilization based on linear
inverted pendulum tracking"; hrpsys-base's Stabilizer and AutoBalancer; Caron
et al. 2019) add a few loops around the same plan.  This module has those, each
in its own block with an ``on`` switch:

**Ground re-referencing** (``terrain``).  A per-foot contact flag (vertical force
above ``touchdown_force_n``, released below ``release_force_n`` or at the planned
lift-off).  For ``latch_s`` after the first touchdown of a stance, the landed sole's
height (at its lowest sole corner) and tilt are taken from the encoders and the
IMU (forward kinematics in the frame levelled by the IMU, the other foot's lowest
corner, standing on ground already measured, as the height anchor) and then held
while the foot stands; the landed foot's reference goes down onto it no faster
than ``press_speed_m_s``.  A standing foot's reference is its ground
(height and tilt) instead of the flat plan, so Compliance and the VSA return to
the ground met; the pelvis height follows the mean of the two feet's grounds
(a swinging foot's counted where it is heading), through a smooth filter.  A swinging foot aims at the ground
predicted by the plane of the standing foot (its height and tilt extended to
the planned footfall), rising to it early when it is higher and following it
as it travels when it is lower; if it finds no ground at the end of its swing it keeps
going down at ``seek_speed_m_s`` (at most ``seek_limit_m``) until it does.  The
plan's clock does not wait for it, so that descent is fast: a slow one leaves
the double support shifting the weight onto a foot still in the air
(``benchmarks/RESULTS.md``, "Blind walking with the stabilizer").

**Swing attitude** (``terrain.swing_imu``).  The swing leg's inverse kinematics
takes the trunk's measured roll and pitch, so the swing foot keeps its planned
world attitude and position under the pelvis when the trunk tilts (a standing
leg keeps the upright pelvis of the plan: with its foot on the ground that is
what holds the trunk up).

**Capture-point (DCM) feedback** (``dcm``, Kajita 2010 Eq. 26 in its DCM form).
The pelvis's position relative to the loaded ankles, from the encoders and the
IMU, against the plan's, gives the CoM error ``e`` (m, horizontal); with its
low-passed rate, the DCM error is ``xi = e + e_dot / omega``
(``omega = sqrt(g / z_c)``).  The desired ZMP is moved by ``gain * xi`` (clipped
to ``limit_m``) and the desired foot wrench F^d redistributed from it, so
Compliance and Balance, which track F^d, push the CoM back to the plan.

**Trunk attitude control** (``attitude``, the body attitude control of Kajita 2010
and hrpsys-base's Stabilizer).  The plan keeps the trunk upright, but the servos'
stiffness and the ankles' compliance let it pitch and roll under the swing's
reaction and on uneven ground.  A leaky integral of the IMU's trunk [pitch, roll]
``c_dot = gain * tilt - c / leak_s`` (clipped to ``limit_rad``) rotates the trunk
that the standing legs' inverse kinematics takes by ``-c``, so the standing legs
turn the trunk back toward upright.

**Foot-force difference control** (``force_difference``, Kajita 2010 Eq. 14).  In
double support, ``dz_dot = ((F_L - F_R) - (F_L^d - F_R^d)) / damping - dz / relax_s``,
applied as ``+dz/2`` to the left ankle's height and ``-dz/2`` to the right's:
the leg that carries more than its share is shortened.

**Foot damping** (``foot_damping``, the foot damping control of hrpsys-base's Stabilizer and
of Caron et al. 2019).  Compliance, the paper's, holds a standing foot to its reference with a
spring: a torque error of 40 N m turns it about 4 deg and no further.  A foot that stands on
one edge of its sole (its heel, its toe, or a stair's edge under it) with the desired centre of
pressure far from that edge stays on it, and the ZMP it cannot reach sends the trunk over: on
Table II's stairs a foot landed toe-up after the one across a stair's edge rolled back onto its
heel and the trunk pitched back until the robot fell (``benchmarks/RESULTS.md``).  Once a
stance's latch window has passed, the torque error beyond a dead band of ``dead_band_m`` times
the vertical force is integrated into the foot's reference tilt,
``d_dot = gain * (tau - tau^d)_beyond_band - d / return_s`` (clipped to ``limit_rad``), in
Compliance's sense, so such a foot turns on until its sole meets the ground and the centre of
pressure can go where F^d puts it.  The dead band leaves the swing's reaction on flat ground,
a few centimetres of centre-of-pressure error, to Compliance.  A foot leaves the ground with
the tilt in its reference (the swing starts from it).

**Torque low-pass** (``torque_filter_s``, ``torque_filter_after_latch``).  The
hierarchy reads the ankle torques through a first-order low-pass once a stance's
latch window has passed; the vertical force, and the torques of a landing, it reads
as measured.  Compliance's fast pole lies above half the control rate (at the
default 4 ms period), so a standing foot whose centre of pressure the swing's
reaction pushes to its heel rocked on that edge in a limit cycle at half the
control rate, with force spikes that set the walk's impact peaks; filtering
through the landings as well slowed the admittance where it absorbs the impact and
raised the step-up peaks (``benchmarks/RESULTS.md``).

**The lift's inertia masked** (``lift_mask_phase``).  A swing foot's F/T sensor sits above
the foot, so as the foot rises and is braked at the top of its lift the sensor reads the foot's
own inertia, tens of newtons, as if the ground pushed it; Holding, the paper's swing-leg
admittance, answers that by lifting the foot further, and the standing foot carries the extra
acceleration of the leg (on Fig. 10's stair that load was the landing window's peak,
``benchmarks/RESULTS.md``).  A foot rising from the ground it left cannot meet ground, so for
the first ``lift_mask_phase`` of a swing (0: off) the hierarchy reads that foot's wrench error
only beyond a dead band (by default wider than any reading, so it reads F^d), and Holding
relaxes toward rest while the foot travels at its full height.  The share
is above the gait's default rise (``GaitConfig.swing_rise_share``) and below the earliest a
5 cm lift can meet a higher ground, its descent.  The torques have a band of their own: a foot
peeling off a stair's edge or a tilted plate reads ground in its torques early in the lift,
which Holding's pitch and roll need (masked with the force, Table II's peaks rose,
``benchmarks/RESULTS.md``).

**The command delay predicted** (``delay_compensation``, a Smith predictor of the ankle
torques).  A built robot's command reaches its servos a bus cycle after the sensors it was
computed from were read, and Compliance's pitch loop, stiff and fast, loses its margin to that
delay: a standing foot rocks heel to toe at tens of hertz until the robot falls
(``benchmarks/RESULTS.md``, "Randomized robots").  The torque a foot will meet once the
adjustments already commanded but not yet acting take effect is predicted from a sole's
rotational stiffness, ``tau_pred = tau - k (a_{t-1} - a_{t-1-d})`` per axis (``a`` the hierarchy's
pitch and roll adjustments, ``d`` the delay in control periods, the prediction scaled by the
foot's load up to ``gate_n``), and the hierarchy reads that.  The delay is the robot's own
command delay (``randomize.servo_delay_periods``, its least value: a bus cycle is a design
constant the controller is built for, not a draw), so on the ideal robot, which has none,
nothing changes; a sensor delay that varies per robot is not predicted.  The stiffness is
below the ankle servos' 3000 N m/rad: the foot and the body give too, and a prediction
stiffer than the loop's own turns the loop unstable (RESULTS, "fifteenth pass").

The stabilizer runs before the hierarchy each control period:
``stabilizer_step(cfg, state, obs, plan_t, dt_s) -> (Correction, state)``; the
engine gives the hierarchy the corrected F^d, the wrench as it reads it and the
ground offsets and applies the rest to the inverse kinematics.  Its state is a
pytree carried per world.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import NamedTuple

import jax.numpy as jnp

from bhr6p_jax.control.base import N_LEGS, Obs
from bhr6p_jax.planning.swing import swing_blend
from bhr6p_jax.planning.wrench import desired_wrench
from bhr6p_jax.robot import constants as rc
from bhr6p_jax.robot import kinematics as kin

GRAVITY_M_S2 = 9.81


def _beyond_dead_band(err, band):
    """The part of ``err`` beyond a symmetric dead band ``band`` (0 inside it), with its sign."""
    return jnp.sign(err) * jnp.maximum(jnp.abs(err) - band, 0.0)


def _check(name, ok, what):
    if not ok:
        raise ValueError(f"{name}: {what}")


@dataclass(frozen=True)
class TerrainConfig:
    """Ground re-referencing and the swing that follows it (module docstring).

    touchdown_force_n, release_force_n: contact hysteresis on the vertical foot force [N].
    latch_s: time after a touchdown over which the ground is measured [s].
    filter_s: time constant of that measurement's low-pass [s].
    max_tilt_rad: bound on a measured ground tilt [rad].
    max_step_m: bound on a landed foot's height relative to the standing one [m].
    seek_speed_m_s, seek_limit_m: touchdown seeking below the predicted ground.
    swing_imu: the swing leg's inverse kinematics takes the trunk's roll and pitch.
    predict_slope: the swing foot aims at the standing foot's plane, not its height.
    pelvis_filter_s: time constant of the pelvis height's critically damped filter [s].
    pelvis_rate_limit_m_s: bound on the target's rate that the filter feeds forward [m/s].
    pelvis_accel_limit_m_s2: bound on the filter's acceleration [m/s^2] (the default, 100,
      bounds nothing that the default filter does).
    press_speed_m_s: the fastest a landed foot's reference goes down into its ground [m/s].
    """

    on: bool = True
    touchdown_force_n: float = 90.0
    release_force_n: float = 25.0
    latch_s: float = 0.08
    filter_s: float = 0.015
    max_tilt_rad: float = 0.2
    max_step_m: float = 0.12
    seek_speed_m_s: float = 0.6
    seek_limit_m: float = 0.06
    swing_imu: bool = True
    predict_slope: bool = True
    pelvis_filter_s: float = 0.15
    pelvis_rate_limit_m_s: float = 0.5
    pelvis_accel_limit_m_s2: float = 100.0
    press_speed_m_s: float = 0.1

    def validate(self):
        _check("release_force_n", 0.0 < self.release_force_n < self.touchdown_force_n,
               f"must lie in (0, touchdown_force_n), got {self.release_force_n}")
        _check("touchdown_force_n", self.touchdown_force_n <= 1000.0,
               f"must be <= 1000 N, got {self.touchdown_force_n}")
        _check("latch_s", 0.0 < self.latch_s <= 1.0, f"must lie in (0, 1] s, got {self.latch_s}")
        _check("filter_s", 0.0 < self.filter_s <= 1.0, f"must lie in (0, 1] s, got {self.filter_s}")
        _check("max_tilt_rad", 0.0 <= self.max_tilt_rad <= 0.5,
               f"must lie in [0, 0.5] rad, got {self.max_tilt_rad}")
        _check("max_step_m", 0.0 <= self.max_step_m <= 0.3, f"must lie in [0, 0.3] m, got {self.max_step_m}")
        _check("seek_speed_m_s", 0.0 <= self.seek_speed_m_s <= 2.0,
               f"must lie in [0, 2] m/s, got {self.seek_speed_m_s}")
        _check("pelvis_filter_s", 0.01 <= self.pelvis_filter_s <= 2.0,
               f"must lie in [0.01, 2] s, got {self.pelvis_filter_s}")
        _check("pelvis_rate_limit_m_s", 0.01 <= self.pelvis_rate_limit_m_s <= 2.0,
               f"must lie in [0.01, 2] m/s, got {self.pelvis_rate_limit_m_s}")
        _check("pelvis_accel_limit_m_s2", 0.1 <= self.pelvis_accel_limit_m_s2 <= 100.0,
               f"must lie in [0.1, 100] m/s^2, got {self.pelvis_accel_limit_m_s2}")
        _check("press_speed_m_s", 0.001 <= self.press_speed_m_s <= 10.0,
               f"must lie in [0.001, 10] m/s, got {self.press_speed_m_s}")
        _check("seek_limit_m", 0.0 <= self.seek_limit_m <= 0.2,
               f"must lie in [0, 0.2] m, got {self.seek_limit_m}")
        return self


@dataclass(frozen=True)
class DcmConfig:
    """Capture-point feedback into the desired ZMP (module docstring).

    gain: ZMP shift per metre of DCM error (dimensionless).
    velocity_filter_s: time constant of the CoM-error rate's low-pass [s].
    load_filter_s: time constant of the low-pass on the feet's load shares that weight the
      CoM error [s] (a long one lags the load's transfer: ``benchmarks/RESULTS.md``).
    limit_x_m, limit_y_m: bounds on the ZMP shift [m].  In single support the plan's ZMP stands
      near the ankle, and the sole reaches 0.115 m behind it and 0.06 m inward of it: 0.09 m
      and 0.06 m let the shift use most of the sole without asking for a ZMP off it.  Narrower
      bounds saturated in the trunk's large swings on Table II's courses, where more worlds
      then fell (``benchmarks/RESULTS.md``).
    """

    on: bool = True
    gain: float = 1.0
    velocity_filter_s: float = 0.03
    load_filter_s: float = 0.004
    limit_x_m: float = 0.09
    limit_y_m: float = 0.06

    def validate(self):
        _check("gain", 0.0 <= self.gain <= 20.0, f"must lie in [0, 20], got {self.gain}")
        _check("velocity_filter_s", 0.0 < self.velocity_filter_s <= 1.0,
               f"must lie in (0, 1] s, got {self.velocity_filter_s}")
        _check("load_filter_s", 0.0 < self.load_filter_s <= 1.0, f"must lie in (0, 1] s, got {self.load_filter_s}")
        for name in ("limit_x_m", "limit_y_m"):
            _check(name, 0.0 <= getattr(self, name) <= 0.2, f"must lie in [0, 0.2] m, got {getattr(self, name)}")
        return self


@dataclass(frozen=True)
class ForceDifferenceConfig:
    """Foot-force difference control in double support (module docstring).

    damping_n_s_m: D [N s/m]; relax_s: T [s]; limit_m: bound on dz [m];
    min_force_n: both feet must carry this much for the loop to act [N].
    """

    on: bool = True
    damping_n_s_m: float = 3500.0
    relax_s: float = 1.0
    limit_m: float = 0.04
    min_force_n: float = 50.0

    def validate(self):
        _check("damping_n_s_m", 100.0 <= self.damping_n_s_m <= 1e6,
               f"must lie in [100, 1e6] N s/m, got {self.damping_n_s_m}")
        _check("relax_s", 0.01 <= self.relax_s <= 100.0, f"must lie in [0.01, 100] s, got {self.relax_s}")
        _check("limit_m", 0.0 <= self.limit_m <= 0.1, f"must lie in [0, 0.1] m, got {self.limit_m}")
        _check("min_force_n", 0.0 <= self.min_force_n <= 500.0,
               f"must lie in [0, 500] N, got {self.min_force_n}")
        return self


@dataclass(frozen=True)
class AttitudeConfig:
    """Trunk attitude control (module docstring).  Off by default: holding the trunk upright
    pushes the swing's reaction into the ground, and the ZMP tracking on flat ground got worse
    (``benchmarks/RESULTS.md``); it stays for walks where a slow tilt, not the swing, dominates.

    gain_per_s: integral gain on the trunk's measured [pitch, roll] [1/s].
    leak_s: time constant of the integral's leak toward zero [s].
    limit_rad: bound on the correction [rad].
    """

    on: bool = False
    gain_per_s: float = 5.0
    leak_s: float = 1.0
    limit_rad: float = 0.15

    def validate(self):
        _check("gain_per_s", 0.0 <= self.gain_per_s <= 100.0, f"must lie in [0, 100] 1/s, got {self.gain_per_s}")
        _check("leak_s", 0.01 <= self.leak_s <= 100.0, f"must lie in [0.01, 100] s, got {self.leak_s}")
        _check("limit_rad", 0.0 <= self.limit_rad <= 0.5, f"must lie in [0, 0.5] rad, got {self.limit_rad}")
        return self


@dataclass(frozen=True)
class FootDampingConfig:
    """Foot damping beyond the latch (module docstring).

    gain_rad_per_nm_s: tilt rate per N m of ankle-torque error beyond the dead band [rad/(N m s)].
    return_s: time constant of the tilt's return toward the latched ground [s].
    limit_rad: bound on the added tilt [rad].
    dead_band_m: the centre-of-pressure error (torque error over the vertical force) that is
      left to Compliance [m].
    It acts only with ``terrain`` on: it turns the reference that block gives a standing foot.
    """

    on: bool = True
    gain_rad_per_nm_s: float = 0.01
    return_s: float = 1.0
    limit_rad: float = 0.25
    dead_band_m: float = 0.03

    def validate(self):
        _check("gain_rad_per_nm_s", 0.0 <= self.gain_rad_per_nm_s <= 0.1,
               f"must lie in [0, 0.1] rad/(N m s), got {self.gain_rad_per_nm_s}")
        _check("return_s", 0.01 <= self.return_s <= 100.0, f"must lie in [0.01, 100] s, got {self.return_s}")
        _check("limit_rad", 0.0 <= self.limit_rad <= 0.5, f"must lie in [0, 0.5] rad, got {self.limit_rad}")
        _check("dead_band_m", 0.0 <= self.dead_band_m <= 0.2, f"must lie in [0, 0.2] m, got {self.dead_band_m}")
        return self


# Every command delay the randomization can draw (``sim.randomize.MAX_DELAY_PERIODS``, which
# ``tests/test_stabilizer.py`` holds equal), so a robot's delay is predicted whole, never cut.
MAX_COMPENSATED_PERIODS = 10


@dataclass(frozen=True)
class DelayCompensationConfig:
    """The ankle torques' Smith predictor (module docstring).

    robot_delay: predict the robot's own command delay (the engine puts it in ``periods``).
    periods: control periods between a command and its action that the prediction covers,
      where ``robot_delay`` is false (0: none).
    stiffness_nm_per_rad: a standing sole's torque per radian of ankle pitch or roll command
      [N m/rad], one value for both axes.
    gate_n: vertical force from which a foot counts as fully loaded [N]; the prediction is
      scaled by ``min(F_z / gate_n, 1)``, so a swinging foot is not predicted.
    """

    on: bool = True
    robot_delay: bool = True
    periods: int = 0
    stiffness_nm_per_rad: float = 1000.0
    gate_n: float = 100.0

    def validate(self):
        _check("periods", 0 <= self.periods <= MAX_COMPENSATED_PERIODS,
               f"must lie in [0, {MAX_COMPENSATED_PERIODS}] control periods, got {self.periods}")
        _check("stiffness_nm_per_rad", 0.0 <= self.stiffness_nm_per_rad <= 1.0e5,
               f"must lie in [0, 1e5] N m/rad, got {self.stiffness_nm_per_rad}")
        _check("gate_n", 1.0 <= self.gate_n <= 1.0e4, f"must lie in [1, 1e4] N, got {self.gate_n}")
        return self


@dataclass(frozen=True)
class StabilizerConfig:
    """Static settings of the stabilizer (hashable; a change recompiles).

    ``on = False`` turns every loop off (the paper's hierarchy alone); each block
    has its own ``on``.  ``com_height_m`` is the pendulum height of the DCM.
    ``torque_filter_s``: time constant of the low-pass on the ankle torques the hierarchy
    reads [s] (0: none); ``torque_filter_after_latch``: only once a stance's latch window
    (``terrain.latch_s``) has passed; ``lift_mask_phase``: the share of a swing, from its
    lift-off, in which the hierarchy reads the swing foot's wrench error to F^d only beyond a
    dead band of ``lift_mask_band_n`` [N] on the force and ``lift_mask_band_nm`` [N m] on the
    torques (0: no mask; the default bands mask the whole wrench; module docstring).
    """

    on: bool = True
    terrain: TerrainConfig = field(default_factory=TerrainConfig)
    dcm: DcmConfig = field(default_factory=DcmConfig)
    force_difference: ForceDifferenceConfig = field(default_factory=ForceDifferenceConfig)
    attitude: AttitudeConfig = field(default_factory=AttitudeConfig)
    foot_damping: FootDampingConfig = field(default_factory=FootDampingConfig)
    delay_compensation: DelayCompensationConfig = field(default_factory=DelayCompensationConfig)
    com_height_m: float = 0.7
    torque_filter_s: float = 0.012
    torque_filter_after_latch: bool = True
    lift_mask_phase: float = 0.0
    lift_mask_band_n: float = 1.0e4
    lift_mask_band_nm: float = 1.0e3

    def validate(self) -> "StabilizerConfig":
        for name in ("terrain", "dcm", "force_difference", "attitude", "foot_damping", "delay_compensation"):
            try:
                getattr(self, name).validate()
            except ValueError as err:
                raise ValueError(f"{name}.{err}") from None
        _check("com_height_m", 0.2 <= self.com_height_m <= 2.0,
               f"must lie in [0.2, 2] m, got {self.com_height_m}")
        _check("torque_filter_s", 0.0 <= self.torque_filter_s <= 0.1,
               f"must lie in [0, 0.1] s, got {self.torque_filter_s}")
        _check("lift_mask_phase", 0.0 <= self.lift_mask_phase <= 0.5,
               f"must lie in [0, 0.5], got {self.lift_mask_phase}")
        _check("lift_mask_band_n", 0.0 <= self.lift_mask_band_n <= 1.0e4,
               f"must lie in [0, 1e4] N, got {self.lift_mask_band_n}")
        _check("lift_mask_band_nm", 0.0 <= self.lift_mask_band_nm <= 1.0e3,
               f"must lie in [0, 1e3] N m, got {self.lift_mask_band_nm}")
        return self

    @property
    def terrain_on(self) -> bool:
        return self.on and self.terrain.on

    @property
    def dcm_on(self) -> bool:
        return self.on and self.dcm.on

    @property
    def force_difference_on(self) -> bool:
        return self.on and self.force_difference.on

    @property
    def attitude_on(self) -> bool:
        return self.on and self.attitude.on

    @property
    def foot_damping_on(self) -> bool:
        return self.on and self.terrain.on and self.foot_damping.on

    @property
    def compensated_periods(self) -> int:
        """Control periods the torque prediction covers (0: off)."""
        dc = self.delay_compensation
        return dc.periods if self.on and dc.on else 0

    def for_robot(self, command_delay_periods: int) -> "StabilizerConfig":
        """This config with the delay compensation's ``periods`` set to the robot's command delay
        where ``robot_delay`` asks for it."""
        dc = self.delay_compensation
        if not dc.robot_delay:
            return self
        return dataclasses.replace(self, delay_compensation=dataclasses.replace(dc, periods=int(command_delay_periods)))


OFF = StabilizerConfig(on=False)


class StabilizerGains(NamedTuple):
    """Traced multipliers of the stabilizer's gains, so that sweeps and the tuner can move them.

    The values live in :class:`StabilizerConfig` (static, one source of truth); these scale
    them inside the compiled program, so a whole sweep of them is one compile and the tuner can
    differentiate through them.  All are 1 by default (the configured gains), dimensionless:

    dcm_gain_scale: times ``dcm.gain``.
    force_difference_damping_scale: times ``force_difference.damping_n_s_m`` (above 1 a slower loop).
    foot_damping_gain_scale: times ``foot_damping.gain_rad_per_nm_s``.
    foot_damping_dead_band_scale: times ``foot_damping.dead_band_m``.
    torque_filter_scale: times ``torque_filter_s`` (no effect where that is 0).
    """

    dcm_gain_scale: jnp.ndarray = jnp.asarray(1.0)
    force_difference_damping_scale: jnp.ndarray = jnp.asarray(1.0)
    foot_damping_gain_scale: jnp.ndarray = jnp.asarray(1.0)
    foot_damping_dead_band_scale: jnp.ndarray = jnp.asarray(1.0)
    torque_filter_scale: jnp.ndarray = jnp.asarray(1.0)


def default_stabilizer_gains() -> StabilizerGains:
    one = jnp.asarray(1.0, jnp.result_type(float))
    return StabilizerGains(one, one, one, one, one)


class StabilizerState(NamedTuple):
    contact: jnp.ndarray  # (2,) 1.0 while the foot is on the ground
    contact_s: jnp.ndarray  # (2,) time since the stance's first touchdown (0 in the air) [s]
    ground_z_m: jnp.ndarray  # (2,) height of the ground under each foot (latched)
    ground_tilt_rad: jnp.ndarray  # (2, 2) [pitch, roll] of that ground (latched)
    liftoff_tilt_rad: jnp.ndarray  # (2, 2) the foot's tilt reference when it lifted off
    seek_m: jnp.ndarray  # (2,) touchdown seeking below the predicted ground (<= 0)
    base_m: jnp.ndarray  # (2,) the ground height each foot's reference was referred to last
    pelvis_z_m: jnp.ndarray  # () the pelvis height offset (the filter's output)
    pelvis_vz_m_s: jnp.ndarray  # () its rate
    pelvis_target_m: jnp.ndarray  # () the filter's last target
    swing_imu_weight: jnp.ndarray  # (2,) weight of the trunk attitude in each leg's IK
    com_error_m: jnp.ndarray  # (2,) last CoM error
    com_rate_m_s: jnp.ndarray  # (2,) its low-passed rate
    foot_error_m: jnp.ndarray  # (2, 2) last CoM error against each foot
    force_difference_m: jnp.ndarray  # () dz
    offset_m: jnp.ndarray  # (2,) each ankle's ground offset last period
    load_share: jnp.ndarray  # (2,) low-passed share of the vertical load on each foot
    attitude_rad: jnp.ndarray  # (2,) the trunk attitude correction c, [pitch, roll]
    torque_nm: jnp.ndarray  # (2, 2) the low-passed ankle torques [tau_y, tau_x] the hierarchy reads
    damping_tilt_rad: jnp.ndarray  # (2, 2) the foot damping's added [pitch, roll] of each foot
    # (MAX_COMPENSATED_PERIODS + 1, 2, 2) the hierarchy's [pitch, roll] adjustments of the last
    # periods, newest first (:func:`record_adjustment`)
    adjustment_rad: jnp.ndarray


def stabilizer_init(dtype=jnp.float32) -> StabilizerState:
    z2, z22 = jnp.zeros((N_LEGS,), dtype), jnp.zeros((N_LEGS, 2), dtype)
    return StabilizerState(
        contact=jnp.ones((N_LEGS,), dtype), contact_s=jnp.ones((N_LEGS,), dtype),
        ground_z_m=z2, ground_tilt_rad=z22, liftoff_tilt_rad=z22, seek_m=z2, base_m=z2,
        pelvis_z_m=jnp.zeros((), dtype), pelvis_vz_m_s=jnp.zeros((), dtype),
        pelvis_target_m=jnp.zeros((), dtype),
        swing_imu_weight=z2, com_error_m=jnp.zeros((2,), dtype), com_rate_m_s=jnp.zeros((2,), dtype),
        foot_error_m=z22,
        force_difference_m=jnp.zeros((), dtype), offset_m=z2, load_share=jnp.full((N_LEGS,), 0.5, dtype),
        attitude_rad=jnp.zeros((2,), dtype), torque_nm=z22, damping_tilt_rad=z22,
        adjustment_rad=jnp.zeros((MAX_COMPENSATED_PERIODS + 1, N_LEGS, 2), dtype),
    )


class Correction(NamedTuple):
    """What the stabilizer changes in one control period (per world).

    wrench_des (2, 3): F^d for the hierarchy, from the DCM-corrected ZMP.
    ankle_offset_m (2,): added to each planned ankle height (ground, seeking, force difference).
    ground_offset_m (2,): the ground part of it (the VSA's planned sole heights).
    foot_tilt_rad (2, 2): [pitch, roll] of each foot's reference before the adjustments.
    pelvis_offset_m (3,): added to the planned pelvis position.
    ik_tilt_rad (2, 2): trunk [pitch, roll] that each leg's inverse kinematics takes.
    zmp_shift_m (2,): the DCM's move of the desired ZMP.
    wrench (2, 3): the measured generalized wrench as the hierarchy reads it (torques low-passed).
    """

    wrench_des: jnp.ndarray
    ankle_offset_m: jnp.ndarray
    ground_offset_m: jnp.ndarray
    foot_tilt_rad: jnp.ndarray
    pelvis_offset_m: jnp.ndarray
    ik_tilt_rad: jnp.ndarray
    zmp_shift_m: jnp.ndarray
    wrench: jnp.ndarray


def no_correction(obs: Obs) -> Correction:
    dtype = obs.wrench.dtype
    z2, z22 = jnp.zeros((N_LEGS,), dtype), jnp.zeros((N_LEGS, 2), dtype)
    return Correction(obs.wrench_des, z2, z2, z22, jnp.zeros((3,), dtype), z22, jnp.zeros((2,), dtype), obs.wrench)


def levelled_kinematics(body_quat, joint_pos_rad):
    """Ankle points, sole points and foot [pitch, roll] of both legs in the pelvis frame levelled
    by the IMU (its yaw removed): ``(ankle (2, 3), sole (2, 3), tilt (2, 2), trunk [pitch, roll])``."""
    return _levelled(body_quat, joint_pos_rad)[:4]


def _levelled(body_quat, joint_pos_rad):
    """:func:`levelled_kinematics` and, from the same forward kinematics, the height (2,) of each
    foot's lowest sole corner in that frame."""
    q = body_quat / jnp.linalg.norm(body_quat)
    rot = kin.quat_to_rot(q)
    level = kin.rot_z(-kin.quat_yaw_rad(q)) @ rot
    trunk_rpy = kin.rot_to_rpy(level)
    ankles, soles, tilts, lowest = [], [], [], []
    for leg in range(N_LEGS):
        a, f = kin.leg_fk(joint_pos_rad[leg], leg)
        a_w, f_w = level @ a, level @ f
        ankles.append(a_w)
        soles.append(a_w - f_w[:, 2] * rc.ANKLE_TO_SOLE_M)
        rpy = kin.rot_to_rpy(f_w)
        tilts.append(jnp.stack([rpy[1], rpy[0]]))
        corners = a + jnp.asarray(rc.SOLE_CORNERS_FOOT[leg], a.dtype) @ f.T  # kin.sole_corners_fk
        lowest.append(jnp.min((corners @ level.T)[:, 2]))
    return (jnp.stack(ankles), jnp.stack(soles), jnp.stack(tilts), jnp.stack([trunk_rpy[1], trunk_rpy[0]]),
            jnp.stack(lowest))


def _ground_height_at(z_m, tilt_rad, dx_m, dy_m):
    """Height of the plane through ``z_m`` with [pitch, roll] ``tilt_rad`` at (dx, dy) from it:
    a positive pitch turns the toe down, so the ground falls ahead; a positive roll raises +y."""
    return z_m - jnp.tan(tilt_rad[..., 0]) * dx_m + jnp.tan(tilt_rad[..., 1]) * dy_m


def stabilizer_step(cfg: StabilizerConfig, state: StabilizerState, obs: Obs, plan_t, dt_s,
                    gains: StabilizerGains | None = None):
    """One control period -> ``(Correction, state)`` (module docstring).

    ``plan_t`` is the plan's sample (:class:`bhr6p_jax.planning.Plan` fields at one
    instant): the planned ZMP, pelvis, ankles and swing phase.  ``gains`` scale the
    configured gains (:class:`StabilizerGains`; ``None``: all 1).
    """
    dtype = state.ground_z_m.dtype
    if not cfg.on:
        return no_correction(obs), state
    if gains is None:
        gains = default_stabilizer_gains()
    gains = StabilizerGains(*(jnp.asarray(g, dtype) for g in gains))
    fz = obs.wrench[:, 0].astype(dtype)
    support = jnp.asarray(obs.support_planned, dtype)
    phase = jnp.asarray(plan_t.swing_phase, dtype)
    lift_h = jnp.asarray(plan_t.ankle_height_m, dtype)
    ankle_plan = jnp.asarray(plan_t.ankle_pos_m, dtype)
    ankle_w, sole_w, foot_tilt, trunk_tilt, low = _levelled(
        obs.body_quat.astype(dtype), obs.joint_pos_rad.astype(dtype))

    # ---- contact flags -----------------------------------------------------------------
    tcfg = cfg.terrain
    early_swing = (support < 0.5) & (phase < 0.25)  # planned lift-off: the foot is released
    on = fz > tcfg.touchdown_force_n
    off = fz < tcfg.release_force_n
    was = state.contact > 0.5
    now = (~early_swing) & (on | (was & ~off))
    touchdown = now & ~was
    contact = now.astype(dtype)
    # The stance clock starts at the first touchdown after a lift-off and runs on through the
    # bounces of a landing (a foot that lands hard leaves the ground for a few periods): the
    # ground is measured once per stance, not again at every bounce.
    first = touchdown & (state.contact_s <= 0.0)
    contact_s = jnp.where(early_swing, 0.0, jnp.where((state.contact_s > 0.0) | first, state.contact_s + dt_s, 0.0))

    # A foot has landed from its stance's first touchdown on, through the bounces of the landing:
    # its reference stays on the ground it met.  Re-aiming it at the swing's target at every
    # bounce moved the reference by the height of a step each period, a limit cycle at half the
    # control rate that pounded the foot onto the step (``benchmarks/RESULTS.md``).
    landed = contact_s > 0.0
    ground_z, ground_tilt, seek = state.ground_z_m, state.ground_tilt_rad, state.seek_m
    # A foot leaves with its reference as it stood (with the foot damping's tilt on it).
    liftoff_tilt = jnp.where((was & ~now)[:, None], ground_tilt + state.damping_tilt_rad, state.liftoff_tilt_rad)
    if cfg.terrain_on:
        # The other foot is the height anchor, only while it stands on a ground measured in its
        # own stance: a foot still landing would pass its own reading's error on.
        other = jnp.array([1, 0])
        anchored = now[other] & (contact_s[other] > tcfg.latch_s)
        # Heights are read at the feet's lowest sole corners, which are on the ground whether a
        # foot stands flat, peels off at the end of its stance or rocks on a stair's edge; the
        # sole centres are not (a rear foot on its toe, or a front foot on an edge, read the next
        # foot's step centimetres off, and the error passed on from foot to foot).  A heel-first
        # landing reads its ground a little below the sole's centre; the press-speed limit below
        # keeps that from becoming a stiff landing.
        est_z = ground_z[other] + low - low[other]
        est_z = jnp.clip(est_z, ground_z[other] - tcfg.max_step_m, ground_z[other] + tcfg.max_step_m)
        est_tilt = jnp.clip(foot_tilt, -tcfg.max_tilt_rad, tcfg.max_tilt_rad)
        measuring = now & (contact_s <= tcfg.latch_s) & anchored
        a = 1.0 - math.exp(-dt_s / tcfg.filter_s)
        ground_z = jnp.where(first & anchored, est_z, ground_z)
        ground_z = jnp.where(measuring, ground_z + a * (est_z - ground_z), ground_z)
        ground_tilt = jnp.where(measuring[:, None], ground_tilt + a * (est_tilt - ground_tilt), ground_tilt)
        # A swinging foot aims at the standing foot's ground extended to where it is planned.
        d_xy = ankle_plan[:, :2] - ankle_plan[other, :2]
        if tcfg.predict_slope:
            target = _ground_height_at(ground_z[other], ground_tilt[other], d_xy[:, 0], d_xy[:, 1])
        else:
            target = ground_z[other]
        # Touchdown seeking: past the planned footfall without ground, or in the swing's last
        # tenth where the ground is expected lower than the foot left (downhill, a step down:
        # there the prediction errs short).  Seeking in that last tenth on level or rising
        # ground pressed the foot below it before it got there and raised the impact peaks.
        descending = target < ground_z - 0.005
        seeking = (~landed) & ((support > 0.5) | ((phase > 0.9) & descending))
        seek = jnp.where(landed, 0.0, jnp.where(seeking, jnp.maximum(seek - tcfg.seek_speed_m_s * dt_s,
                                                                    -tcfg.seek_limit_m), seek))
        s_up = swing_blend(jnp.clip(phase / 0.3, 0.0, 1.0))
        # Lower ground is followed as the foot travels (the planner's default travel profile),
        # so the foot keeps its lift above the predicted slope and its descent onto it is the
        # planned one; lowering it late added the slope's drop to the swing's own descent and
        # landed the foot downhill much faster (``benchmarks/RESULTS.md``).
        s_down = swing_blend(phase)
        blend = jnp.where(target > ground_z, s_up, s_down)
        swing_base = ground_z + (target - ground_z) * blend
        # Off the ground where the plan has the foot down (past the footfall, or a standing
        # foot unloaded for a moment): the last reference holds; only a planned swing aims anew.
        swing_base = jnp.where(support > 0.5, state.base_m, swing_base)
        base = jnp.where(landed, ground_z, swing_base)
        # A foot on the ground drops what is left of its planned lift.
        ankle_offset = jnp.where(landed, ground_z - lift_h, swing_base + seek)
        # A landed foot's reference goes down into the ground it met no faster than
        # ``press_speed_m_s`` (up, away from it, at once): a touchdown's reading a few millimetres
        # below the foot, put in at once, made a stiff landing of a foot still rolling flat.
        ankle_offset = jnp.where(landed, jnp.maximum(ankle_offset, state.offset_m - tcfg.press_speed_m_s * dt_s),
                                 ankle_offset)
        offset_now = ankle_offset
        tilt_target = ground_tilt[other]
        tilt_ref = jnp.where(landed[:, None], ground_tilt,
                             liftoff_tilt + (tilt_target - liftoff_tilt) * swing_blend(jnp.clip(phase / 0.8, 0.0, 1.0))[:, None])
        # The pelvis rides at the mean of the two feet's grounds, the swinging foot's counted
        # where it is heading, in proportion to its swing phase: stepping down, the pelvis is
        # already lower when the foot lands, so the landing leg need not reach; stepping up,
        # neither leg takes the whole rise.  A critically damped second-order filter
        # (``pelvis_filter_s``) smooths it: the swing's own blend, or a landing that corrects the
        # prediction by a few centimetres, moved directly into the pelvis would accelerate the
        # whole body by a good part of g (uphill stance forces, ``benchmarks/RESULTS.md``).
        # The filter's acceleration on a jump of the target goes as the inverse square of its
        # time constant: with a fast one, a foot landing on a stair (the target jumps by half the
        # stair's height) throws the whole body up onto the standing foot, Fig. 10's peak
        # (RESULTS, "Blind walking, tenth pass"); the slow default keeps that off the standing
        # foot.  The slow filter also lags flat ground's small latched moves, so the fed-forward
        # rate (``pelvis_rate_limit_m_s``) and the acceleration (``pelvis_accel_limit_m_s2``) can
        # be bounded instead, with a fast filter: a jump becomes a ramp and a ramp is still
        # followed without lag.  The bounds' defaults leave the slow filter as it is; RESULTS
        # ("eleventh pass") says why the fast, bounded one is not the default.
        heading_to = jnp.where(support > 0.5, state.base_m, ground_z + (target - ground_z) * phase)
        pelvis_target = jnp.mean(jnp.where(landed, ground_z, heading_to))
        w_p = 1.0 / tcfg.pelvis_filter_s
        rate_max, acc_max = tcfg.pelvis_rate_limit_m_s, tcfg.pelvis_accel_limit_m_s2
        target_rate = jnp.clip((pelvis_target - state.pelvis_target_m) / dt_s, -rate_max, rate_max)
        acc_p = jnp.clip(w_p * w_p * (pelvis_target - state.pelvis_z_m)
                         + 2.0 * w_p * (target_rate - state.pelvis_vz_m_s), -acc_max, acc_max)
        pelvis_vz = state.pelvis_vz_m_s + dt_s * acc_p
        pelvis_z = state.pelvis_z_m + dt_s * pelvis_vz
        w_target = 1.0 - contact if tcfg.swing_imu else jnp.zeros_like(contact)
        w_imu = state.swing_imu_weight + (1.0 - math.exp(-dt_s / 0.02)) * (w_target - state.swing_imu_weight)
    else:
        base = jnp.zeros((N_LEGS,), dtype)
        ankle_offset = base
        offset_now = state.offset_m
        tilt_ref = jnp.zeros((N_LEGS, 2), dtype)
        pelvis_z, pelvis_vz = state.pelvis_z_m, state.pelvis_vz_m_s
        pelvis_target = state.pelvis_target_m
        w_imu = state.swing_imu_weight

    # ---- capture-point feedback ----------------------------------------------------------
    wrench_des = obs.wrench_des
    zmp_shift = jnp.zeros((2,), dtype)
    com_err, com_rate, foot_err = state.com_error_m, state.com_rate_m_s, state.foot_error_m
    if cfg.dcm_on:
        dc = cfg.dcm
        load = jnp.maximum(fz, 0.0)
        # The CoM error is read against each foot in proportion to its load, and its rate is the
        # same mix of the rates against each foot.  A landing foot is rarely where it was
        # planned, so the error against it differs from the error against the standing foot by
        # its placement error; the shares jump with its bounces, and the rate of the mixed error
        # took each jump for a motion of the CoM: the desired ZMP swung by its full limit at half
        # the control rate (``benchmarks/RESULTS.md``).
        loaded = jnp.sum(load) > tcfg.touchdown_force_n
        share_now = load / jnp.maximum(jnp.sum(load), 1e-6)
        share = jnp.where(loaded,
                          state.load_share + (1.0 - math.exp(-dt_s / dc.load_filter_s)) * (share_now - state.load_share),
                          state.load_share)
        w_load = share / jnp.maximum(jnp.sum(share), 1e-6)
        pelvis_plan = jnp.asarray(plan_t.pelvis_pos_m, dtype)
        rel_meas = -ankle_w[:, :2]
        rel_plan = pelvis_plan[None, :2] - ankle_plan[:, :2]
        foot_err = rel_meas - rel_plan
        foot_rate = jnp.clip((foot_err - state.foot_error_m) / dt_s, -1.0, 1.0)
        err = jnp.where(loaded, jnp.sum(w_load[:, None] * foot_err, axis=0), com_err)
        rate = jnp.where(loaded, jnp.sum(w_load[:, None] * foot_rate, axis=0), com_rate)
        com_rate = com_rate + (1.0 - math.exp(-dt_s / dc.velocity_filter_s)) * (rate - com_rate)
        com_err = err
        omega = math.sqrt(GRAVITY_M_S2 / cfg.com_height_m)
        xi = com_err + com_rate / omega
        lim = jnp.array([dc.limit_x_m, dc.limit_y_m], dtype)
        zmp_shift = jnp.clip(dc.gain * gains.dcm_gain_scale * xi, -lim, lim)
        total_fz = jnp.sum(obs.wrench_des[:, 0]).astype(dtype)
        zmp_des = jnp.asarray(plan_t.zmp_plan_m, dtype) + zmp_shift
        # with ``GaitConfig.shear_torque`` the plan's horizontal force keeps its moment at the soles
        force_xy = jnp.asarray(plan_t.force_xy_n, dtype)  # zeros without it
        wrench_des = desired_wrench(zmp_des, ankle_plan[:, :2], support, total_fz, force_xy).astype(obs.wrench_des.dtype)
    else:
        share = state.load_share

    # ---- foot-force difference -------------------------------------------------------------
    fdiff = state.force_difference_m
    if cfg.force_difference_on:
        fc = cfg.force_difference
        both = (fz[0] > fc.min_force_n) & (fz[1] > fc.min_force_n) & (support[0] > 0.5) & (support[1] > 0.5)
        d_f = (fz[0] - fz[1]) - (wrench_des[0, 0] - wrench_des[1, 0]).astype(dtype)
        rate = jnp.where(both, d_f / (fc.damping_n_s_m * gains.force_difference_damping_scale), 0.0) - fdiff / fc.relax_s
        fdiff = jnp.clip(fdiff + dt_s * rate, -fc.limit_m, fc.limit_m)
        ankle_offset = ankle_offset + jnp.stack([0.5 * fdiff, -0.5 * fdiff])

    # ---- trunk attitude ---------------------------------------------------------------------
    attitude = state.attitude_rad
    if cfg.attitude_on:
        ac = cfg.attitude
        rate = ac.gain_per_s * trunk_tilt - attitude / ac.leak_s
        attitude = jnp.clip(attitude + dt_s * rate, -ac.limit_rad, ac.limit_rad)

    # ---- the ankle torques the hierarchy reads ---------------------------------------------
    raw = obs.wrench[:, 1:].astype(dtype)
    torque = raw
    read = raw
    if cfg.torque_filter_s > 0.0:
        # 1 - exp(-dt / (tau s)), written so that s = 1 gives the configured filter's constant
        # exactly (the two traced exponentials are then one computation and cancel) and the
        # derivative in s is that of the exponential.
        c = -dt_s / cfg.torque_filter_s
        alpha = (1.0 - math.exp(c)) - (jnp.exp(c / gains.torque_filter_scale) - jnp.exp(jnp.asarray(c, dtype)))
        torque = state.torque_nm + alpha * (raw - state.torque_nm)
        read = torque
        if cfg.torque_filter_after_latch:
            read = jnp.where((contact_s > tcfg.latch_s)[:, None], torque, raw)
    wrench_read = jnp.concatenate([obs.wrench[:, :1], read.astype(obs.wrench.dtype)], axis=-1)
    if cfg.lift_mask_phase > 0.0:  # the lift's inertia is not the ground (module docstring)
        lifting = ((support < 0.5) & (phase < cfg.lift_mask_phase))[:, None]
        des = wrench_des.astype(wrench_read.dtype)
        band = jnp.asarray([cfg.lift_mask_band_n, cfg.lift_mask_band_nm, cfg.lift_mask_band_nm], wrench_read.dtype)
        err = wrench_read - des
        wrench_read = jnp.where(lifting, des + _beyond_dead_band(err, band), wrench_read)

    # ---- the command delay predicted (module docstring) -------------------------------------
    d_comp = cfg.compensated_periods
    if d_comp > 0:
        dc = cfg.delay_compensation
        unseen = state.adjustment_rad[0] - state.adjustment_rad[d_comp]
        loaded = jnp.clip(fz / dc.gate_n, 0.0, 1.0)[:, None]
        predicted = wrench_read[:, 1:] - (loaded * dc.stiffness_nm_per_rad * unseen).astype(wrench_read.dtype)
        wrench_read = jnp.concatenate([wrench_read[:, :1], predicted], axis=-1)

    # ---- foot damping beyond the latch -------------------------------------------------------
    damping_tilt = state.damping_tilt_rad
    if cfg.foot_damping_on:
        fd = cfg.foot_damping
        err = torque - wrench_des[:, 1:].astype(dtype)
        band = fd.dead_band_m * gains.foot_damping_dead_band_scale * jnp.maximum(fz, 0.0)[:, None]
        err = _beyond_dead_band(err, band)
        active = (now & (contact_s > tcfg.latch_s))[:, None]
        rate = jnp.where(active, fd.gain_rad_per_nm_s * gains.foot_damping_gain_scale * err, 0.0) - damping_tilt / fd.return_s
        damping_tilt = jnp.clip(damping_tilt + dt_s * rate, -fd.limit_rad, fd.limit_rad)
        damping_tilt = jnp.where(landed[:, None], damping_tilt, 0.0)
        tilt_ref = tilt_ref + damping_tilt

    w = w_imu[:, None]
    corr = Correction(
        wrench_des=wrench_des,
        ankle_offset_m=ankle_offset,
        ground_offset_m=base,
        foot_tilt_rad=tilt_ref,
        pelvis_offset_m=jnp.stack([jnp.zeros((), dtype), jnp.zeros((), dtype), pelvis_z]),
        ik_tilt_rad=w * trunk_tilt[None, :] - (1.0 - w) * attitude[None, :],
        zmp_shift_m=zmp_shift,
        wrench=wrench_read,
    )
    new_state = StabilizerState(
        contact=contact, contact_s=contact_s, ground_z_m=ground_z, ground_tilt_rad=ground_tilt,
        liftoff_tilt_rad=liftoff_tilt, seek_m=seek, base_m=base, pelvis_z_m=pelvis_z,
        pelvis_vz_m_s=pelvis_vz, pelvis_target_m=pelvis_target, swing_imu_weight=w_imu,
        com_error_m=com_err, com_rate_m_s=com_rate, foot_error_m=foot_err, force_difference_m=fdiff,
        offset_m=offset_now,
        load_share=share, attitude_rad=attitude, torque_nm=torque, damping_tilt_rad=damping_tilt,
        adjustment_rad=state.adjustment_rad,
    )
    return corr, new_state


def record_adjustment(cfg: StabilizerConfig, state: StabilizerState, adjustment) -> StabilizerState:
    """Put the hierarchy's adjustment (2, 3) of this period, ``[dz, dpitch, droll]``, in the
    history the torque prediction reads (a no-op where it is off)."""
    if cfg.compensated_periods == 0:
        return state
    hist = state.adjustment_rad
    newest = jnp.asarray(adjustment, hist.dtype)[None, :, 1:]
    return state._replace(adjustment_rad=jnp.concatenate([newest, hist[:-1]], axis=0))
