"""Gait configuration and the static timeline of a walk.

Timeline (all durations rounded to whole control periods ``control_dt_s``):

    [ stand ] [ DS | SS ] [ DS | SS ] ...
                step 1      step 2

* stand: ``stand_s`` of double support, both feet side by side at x = 0.
* step k = 1, 2, ...: a double-support phase of ``(1 - single_support_ratio) *
  step_period_s`` in which the ZMP moves onto the step's support foot, then a
  single-support phase of ``single_support_ratio * step_period_s`` in which
  the other foot swings.  Step 1 swings the right foot (left support); the
  legs alternate after that.

The timeline depends only on static fields, so it is computed with NumPy and
enters compiled programs as constants; everything that depends on the walking
speed is computed in JAX from it (see :mod:`bhr6p_jax.planning.footsteps`).
"""
from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import numpy as np

from bhr6p_jax.robot import constants as _rc

LEFT = 0
RIGHT = 1
FIRST_SWING_LEG = RIGHT

# Leg geometry used to bound the gait, read from the robot model.
HIP_BELOW_PELVIS_M = float(-_rc.HIP_OFFSET_PELVIS[0, 2])
ANKLE_HEIGHT_M = _rc.ANKLE_TO_SOLE_M  # ankle point above the sole; stance ankle z on flat ground
LEG_REACH_M = _rc.LEG_LENGTH_M

MAX_SPEED_KMH = 6.0
MAX_STEP_LENGTH_M = 0.6
SWING_SHAPES = ("box", "bell")


@dataclasses.dataclass(frozen=True)
class GaitConfig:
    """Static walking-pattern configuration (hashable; never traced).

    Attributes:
      speed_kmh: commanded forward walking speed [km/h].  Step length =
        speed * step period (4.09 km/h at 0.4 s gives 0.454 m).
      step_period_s: duration of one step (double + single support) [s].
      single_support_ratio: fraction of the step period in single support.
      step_width_m: lateral distance between the two ankle points [m]; 0.15
        puts each foot under its hip (hips at +-0.075 m).
      foot_lift_m: peak swing ankle height above its stance height [m].
      com_height_m: constant CoM height z_c of the cart-table model [m].
        The default is the robot model's whole-body CoM height with the
        pelvis at ``pelvis_height_m`` and the feet side by side (0.70 m: the
        knees are bent; with straight legs the CoM is at 0.80 m).
      com_ahead_of_pelvis_m: whole-body CoM ahead of the pelvis frame in that
        pose [m]; the pelvis is planned this far behind the CoM so that the
        robot's real CoM, not its pelvis, follows the preview trajectory.
      pelvis_height_m: pelvis-frame height above flat ground [m].  With the
        hip 0.127 m below (and 0.032 m ahead of) the pelvis and the ankle
        0.112 m above the sole, 0.78 m leaves 0.541 m hip-to-ankle height for
        a 0.66 m leg.  The longest reach is the rear leg at the end of double
        support: at 4.09 km/h (0.454 m steps) the planned hip-to-ankle
        distance peaks at 0.650 m (knee flexed ~20 deg); 0.80 m would need
        0.666 m there, more than the leg.
      control_dt_s: control (and plan sampling) period [s].
      preview_s: preview horizon of the ZMP preview controller [s].
      preview_q: weight Q of the ZMP error in the preview cost.
      preview_r: weight R of the CoM jerk increment in the preview cost.
      stand_s: standing double support before the first step [s].
      ramp_steps: number of shortened steps at the start; step k (1-based)
        has length min(1, k / (ramp_steps + 1)) * full step length.
      swing_shape: "box" (lift, travel, descend vertically) or "bell" (the
        first planner's: travel while rising and falling); see
        :mod:`bhr6p_jax.planning.swing`.
      swing_rise_share, swing_descent_share: shares of the swing phase spent
        rising and descending with the box shape.
      swing_travel_start, swing_travel_end: the part of the swing phase in
        which the box shape's horizontal travel happens.
      multibody_passes: passes of the preview servo's second stage on the gap
        between the cart-table and the multibody ZMP of the planned motion
        (:mod:`bhr6p_jax.planning.multibody`); 0 plans on the cart table alone.
      shear_torque: F^d's ankle torques include the moment, at the sole 0.112 m below
        the ankle, of the planned motion's horizontal ground force (the bodies'
        momentum rate, the swing leg's included): ``tau_y -= h F_x``, ``tau_x += h F_y``
        (:func:`bhr6p_jax.planning.wrench.desired_wrench`).  Without it the ankle
        torque that puts the centre of pressure on the planned ZMP is that of a force
        at ankle height.  Off by default: it lowered the flat walk's peaks but not its
        ZMP error, and raised Fig. 10's (``benchmarks/RESULTS.md``).
    """

    speed_kmh: float = 3.0
    step_period_s: float = 0.4
    single_support_ratio: float = 0.8
    step_width_m: float = 0.15
    foot_lift_m: float = 0.05
    com_height_m: float = 0.70
    com_ahead_of_pelvis_m: float = 0.044
    pelvis_height_m: float = 0.78
    control_dt_s: float = 0.004
    preview_s: float = 1.6
    preview_q: float = 1.0
    preview_r: float = 1e-6
    stand_s: float = 0.6
    ramp_steps: int = 2
    swing_shape: str = "box"
    swing_rise_share: float = 0.3
    swing_descent_share: float = 0.3
    swing_travel_start: float = 0.0
    swing_travel_end: float = 1.0
    multibody_passes: int = 0
    shear_torque: bool = False

    # -- derived static quantities (Python numbers) --------------------------
    @property
    def speed_m_s(self) -> float:
        return self.speed_kmh / 3.6

    @property
    def n_step(self) -> int:
        """Control periods per step."""
        return int(round(self.step_period_s / self.control_dt_s))

    @property
    def n_double(self) -> int:
        """Control periods of double support per step."""
        return int(round((1.0 - self.single_support_ratio) * self.step_period_s / self.control_dt_s))

    @property
    def n_single(self) -> int:
        """Control periods of single support per step."""
        return self.n_step - self.n_double

    @property
    def n_stand(self) -> int:
        return int(round(self.stand_s / self.control_dt_s))

    @property
    def n_preview(self) -> int:
        return int(round(self.preview_s / self.control_dt_s))

    @property
    def realized_step_period_s(self) -> float:
        """Step period after rounding to whole control periods [s]."""
        return self.n_step * self.control_dt_s

    def step_length_m(self, speed_m_s=None):
        """Full step length = speed * realized step period [m] (traceable in speed)."""
        speed = self.speed_m_s if speed_m_s is None else speed_m_s
        return speed * self.realized_step_period_s

    def n_samples(self, duration_s: float) -> int:
        """Number of control steps T covering [0, duration_s)."""
        return int(math.ceil(duration_s / self.control_dt_s - 1e-9))

    # -- validation ----------------------------------------------------------
    def validate(self) -> "GaitConfig":
        """Raise ValueError naming the offending field; return self if valid."""
        if self.swing_shape not in SWING_SHAPES:
            raise ValueError(f"GaitConfig.swing_shape = {self.swing_shape!r}: must be one of "
                             f"{', '.join(SWING_SHAPES)}")
        for field in dataclasses.fields(self):
            value = getattr(self, field.name)
            if field.name == "swing_shape":
                continue
            if field.type in (bool, "bool"):
                if not isinstance(value, bool):
                    raise ValueError(f"GaitConfig.{field.name} must be true or false, got {value!r}")
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"GaitConfig.{field.name} must be a finite number, got {value!r}")

        def check(name, ok, what):
            if not ok:
                raise ValueError(f"GaitConfig.{name} = {getattr(self, name)!r}: {what}")

        check("control_dt_s", 0.0 < self.control_dt_s <= 0.05, "must lie in (0, 0.05] s")
        check("speed_kmh", 0.0 <= self.speed_kmh <= MAX_SPEED_KMH, f"must lie in [0, {MAX_SPEED_KMH}] km/h")
        check("step_period_s", 0.1 <= self.step_period_s <= 5.0, "must lie in [0.1, 5] s")
        check("single_support_ratio", 0.0 < self.single_support_ratio < 1.0, "must lie in (0, 1)")
        check("single_support_ratio", self.n_double >= 1 and self.n_single >= 2,
              "leaves less than one control period of double support or two of single support")
        check("speed_kmh", self.step_length_m() <= MAX_STEP_LENGTH_M,
              f"gives a step length speed * step_period_s of {self.step_length_m():.3f} m "
              f"> {MAX_STEP_LENGTH_M} m")
        check("step_width_m", 0.0 < self.step_width_m <= 0.5, "must lie in (0, 0.5] m")
        check("foot_lift_m", 0.0 <= self.foot_lift_m <= 0.3, "must lie in [0, 0.3] m")
        check("multibody_passes", self.multibody_passes in (0, 1, 2, 3), "must be 0, 1, 2 or 3")
        for name in ("swing_rise_share", "swing_descent_share"):
            check(name, 0.05 <= getattr(self, name) <= 0.45, "must lie in [0.05, 0.45]")
        check("swing_travel_start", 0.0 <= self.swing_travel_start < self.swing_travel_end,
              "must lie in [0, swing_travel_end)")
        check("swing_travel_end", self.swing_travel_end <= 1.0, "must be <= 1")
        check("com_height_m", 0.2 <= self.com_height_m <= 2.0, "must lie in [0.2, 2] m")
        hip_to_ankle_m = self.pelvis_height_m - HIP_BELOW_PELVIS_M - ANKLE_HEIGHT_M
        check("pelvis_height_m", 0.5 * LEG_REACH_M <= hip_to_ankle_m < LEG_REACH_M,
              f"puts the hip {hip_to_ankle_m:.3f} m above the ankle; must lie in "
              f"[{0.5 * LEG_REACH_M:.3f}, {LEG_REACH_M:.3f}) m (leg {LEG_REACH_M} m)")
        check("preview_s", self.n_preview >= 1 and self.preview_s <= 10.0,
              "must cover at least one control period and at most 10 s")
        check("preview_q", self.preview_q > 0.0, "must be > 0")
        check("preview_r", self.preview_r > 0.0, "must be > 0")
        check("stand_s", 0.0 <= self.stand_s <= 60.0, "must lie in [0, 60] s")
        check("ramp_steps", int(self.ramp_steps) == self.ramp_steps and 0 <= self.ramp_steps <= 100,
              "must be an integer in [0, 100]")
        return self


class Timeline(NamedTuple):
    """Static per-sample phase of the walk (NumPy arrays, length M).

    step: 0 during the initial stand, k >= 1 during step k.
    single: True in single support.
    blend: ZMP transfer progress in [0, 1) during double support (0 in the
      stand and in single support).
    phase: swing phase in [0, 1) during single support (0 otherwise).
    """

    step: np.ndarray
    single: np.ndarray
    blend: np.ndarray
    phase: np.ndarray


def timeline(gait: GaitConfig, n_samples: int) -> Timeline:
    """Phase of each control sample i (time i * control_dt_s)."""
    i = np.arange(n_samples) - gait.n_stand
    walking = i >= 0
    i_walk = np.maximum(i, 0)
    step = np.where(walking, i_walk // gait.n_step + 1, 0)
    u = i_walk % gait.n_step
    single = walking & (u >= gait.n_double)
    blend = np.where(walking & ~single, u / gait.n_double, 0.0)
    phase = np.where(single, (u - gait.n_double) / gait.n_single, 0.0)
    return Timeline(step.astype(np.int32), single, blend, phase)


def swing_leg_of_step(step):
    """Swing leg of step k >= 1 (array-friendly): right for odd k, left for even."""
    return np.where(np.asarray(step) % 2 == 1, FIRST_SWING_LEG, 1 - FIRST_SWING_LEG)
