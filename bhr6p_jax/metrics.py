"""Per-world rollout metrics, accumulated step by step inside the scan.

Only pure reductions live here: the engine calls :func:`update` once per
control step and :func:`finalize` once at the end.  Nothing is stored per time
step, so a 10 s rollout of thousands of worlds costs no trajectory memory.

Definitions (SPEC section 7):
- fall: pelvis height above the mean ankle height below ``fall_height_m`` or
  trunk tilt above ``fall_tilt_rad``; the time of the first such step.
- diverged: any non-finite physics state; the world's metrics freeze at the
  last finite step and the world is flagged.
- peak vertical foot force: max over time of each foot's measured Fz.
- speed and distance: pelvis x travelled from ``walk_start_s`` to the end (or
  to the fall), divided by that time.
- lateral drift and heading error: the pelvis's y (the plan walks along y = 0)
  and the trunk's yaw at the end (or at the fall), signed (left and
  anticlockwise positive); the drift includes the gait's sideways sway, a few
  centimetres.
- ZMP tracking RMS: measured ZMP (from both feet's force/torque sensors) against
  the planned one placed on the real feet (the desired per-foot wrenches F^d
  applied at the feet's actual poses), while the feet carry at least a tenth of
  the weight; a robot that drifts sideways is judged on balance, not heading.
- foot force tracking RMS: measured Fz against the planned F^d, per foot.

Smooth surrogates for gradient tuning (:class:`SurrogateConfig`), never reported as
results: the soft maximum of Fz over time and feet, ``T log sum exp(Fz / T)`` (an upper
bound of the peak within ``T log(steps)``); a soft fall margin, the mean over steps of
``s softplus((h_safe - h) / s)`` for the pelvis height and likewise for the trunk tilt, with
``h_safe`` a margin above the fall threshold, so a robot sinking towards a fall pays before
it falls and keeps paying after; a ZMP margin, the same softplus of how far each loaded
foot's centre of pressure is inside its sole rectangle, short of ``zmp_margin_m``, weighted
by the foot's share of the weight.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from bhr6p_jax.robot.kinematics import quat_yaw_rad


@dataclass(frozen=True)
class FallCriteria:
    fall_height_m: float = 0.45  # pelvis above the mean ankle point
    fall_tilt_rad: float = 0.6  # trunk tilt from vertical (about 34 deg)


@dataclass(frozen=True)
class SurrogateConfig:
    """Shapes of the smooth surrogates (static)."""

    impact_temperature_n: float = 20.0  # T of the soft maximum of Fz
    fall_height_margin_m: float = 0.15  # h_safe = fall_height_m + this
    fall_tilt_margin_rad: float = 0.3  # tilt_safe = fall_tilt_rad - this
    zmp_margin_m: float = 0.02  # centre of pressure wanted at least this far inside the sole
    softness_m: float = 0.01  # s of the softplus for heights and distances
    softness_rad: float = 0.05  # s of the softplus for the tilt


_LSE_EMPTY = -1e30  # log sum exp of nothing (finite, so gradients stay finite)


class Accum(NamedTuple):
    fallen: jnp.ndarray  # bool
    fall_time_s: jnp.ndarray
    diverged: jnp.ndarray  # bool
    peak_fz_n: jnp.ndarray  # (2,)
    window_peak_fz_n: jnp.ndarray  # (2,) per foot, within the peak window
    zmp_sq_sum: jnp.ndarray
    zmp_count: jnp.ndarray
    fz_sq_sum: jnp.ndarray
    fz_count: jnp.ndarray
    x_walk_start_m: jnp.ndarray
    x_last_m: jnp.ndarray
    y_last_m: jnp.ndarray
    yaw_last_rad: jnp.ndarray
    t_last_s: jnp.ndarray
    soft_peak_lse: jnp.ndarray  # log sum exp of Fz / T
    fall_pen_sum_m: jnp.ndarray
    zmp_pen_sum_m: jnp.ndarray
    steps: jnp.ndarray


class Metrics(NamedTuple):
    fallen: jnp.ndarray
    fall_time_s: jnp.ndarray  # inf where the world did not fall
    diverged: jnp.ndarray
    impact_peak_n: jnp.ndarray  # max over both feet
    peak_fz_n: jnp.ndarray  # (2,) per foot
    window_peak_fz_n: jnp.ndarray  # (2,) per foot within ``peak_window_s`` (the whole run by default)
    speed_kmh: jnp.ndarray
    distance_m: jnp.ndarray
    lateral_drift_m: jnp.ndarray  # pelvis y at the end (or the fall)
    heading_error_rad: jnp.ndarray  # trunk yaw at the end (or the fall)
    zmp_rms_m: jnp.ndarray
    force_rms_n: jnp.ndarray
    soft_impact_peak_n: jnp.ndarray  # surrogate: soft maximum of Fz (>= impact_peak_n)
    fall_margin_loss_m: jnp.ndarray  # surrogate: mean soft shortfall of height and tilt margins
    zmp_margin_loss_m: jnp.ndarray  # surrogate: mean soft shortfall of the centre of pressure margin


def init_accum(x0_m) -> Accum:
    z = jnp.zeros((), jnp.float32)
    return Accum(
        fallen=jnp.array(False),
        fall_time_s=jnp.array(jnp.inf, jnp.float32),
        diverged=jnp.array(False),
        peak_fz_n=jnp.zeros((2,), jnp.float32),
        window_peak_fz_n=jnp.zeros((2,), jnp.float32),
        zmp_sq_sum=z,
        zmp_count=z,
        fz_sq_sum=z,
        fz_count=z,
        x_walk_start_m=jnp.asarray(x0_m, jnp.float32),
        x_last_m=jnp.asarray(x0_m, jnp.float32),
        y_last_m=z,
        yaw_last_rad=z,
        t_last_s=z,
        soft_peak_lse=jnp.asarray(_LSE_EMPTY, jnp.float32),
        fall_pen_sum_m=z,
        zmp_pen_sum_m=z,
        steps=z,
    )


def _soft_shortfall(short, s):
    """``s softplus(short / s)``: smooth ``max(short, 0)``."""
    return s * jax.nn.softplus(short / s)


def cop_inside_margin_m(wrench):
    """(2,) How far each foot's centre of pressure lies inside its sole rectangle (negative outside).

    ``wrench`` rows are generalized foot forces ``[fz_n, tau_y_nm, tau_x_nm]`` about the ankle
    point in the foot frame, so the centre of pressure is ``(-tau_y / fz, tau_x / fz)`` (the
    horizontal forces' moment arm, the ankle height, is neglected).
    """
    from bhr6p_jax.robot import constants as rc

    fz = jnp.maximum(wrench[:, 0], 1.0)
    x = -wrench[:, 1] / fz
    y = wrench[:, 2] / fz
    a, c = jnp.asarray(rc.SOLE_A_M), jnp.asarray(rc.SOLE_C_M)
    b, d = jnp.asarray(rc.SOLE_B_M), jnp.asarray(rc.SOLE_D_M)
    return jnp.minimum(jnp.minimum(a - x, x + c), jnp.minimum(d - y, y + b))


def trunk_tilt_rad(quat):
    """Angle between the trunk's z axis and the world vertical.

    ``2 asin(sqrt(x^2 + y^2))`` of the normalized quaternion, with 1e-12 under the root so the
    derivative is finite upright (the arccos form has an infinite one there), at a bias of 1e-6 rad.
    """
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    s2 = (x * x + y * y) / jnp.maximum(w * w + x * x + y * y + z * z, 1e-12)
    return 2.0 * jnp.arcsin(jnp.clip(jnp.sqrt(s2 + 1e-12), 0.0, 1.0))


def update(
    acc: Accum,
    *,
    crit: FallCriteria,
    finite,
    time_s,
    walk_start_s: float,
    pelvis_pos_m,
    pelvis_quat,
    ankle_z_m,
    fz_n,
    fz_des_n,
    zmp_m,
    zmp_ref_m,
    weight_n,
    wrench=None,
    sur: SurrogateConfig | None = None,
    peak_window_s: tuple[float, float] = (0.0, float("inf")),
) -> Accum:
    """One control step's contribution; frozen once fallen or diverged.

    The surrogates' fall and ZMP penalties keep accumulating after a fall (frozen only on
    divergence), so that falling never lowers the loss; ``wrench`` (2, 3) feeds the ZMP margin.
    """
    sur = sur or SurrogateConfig()
    diverged = acc.diverged | ~finite
    live = ~(acc.fallen | diverged)
    height = pelvis_pos_m[2] - jnp.mean(ankle_z_m)
    falls_now = (height < crit.fall_height_m) | (trunk_tilt_rad(pelvis_quat) > crit.fall_tilt_rad)
    falls_now = live & falls_now
    fallen = acc.fallen | falls_now
    fall_time = jnp.where(falls_now, time_s, acc.fall_time_s)

    upd = live & ~falls_now
    safe = lambda v: jnp.where(upd, v, 0.0)
    peak = jnp.where(upd, jnp.maximum(acc.peak_fz_n, fz_n), acc.peak_fz_n)
    in_window = upd & (time_s >= peak_window_s[0]) & (time_s < peak_window_s[1])
    window_peak = jnp.where(in_window, jnp.maximum(acc.window_peak_fz_n, fz_n), acc.window_peak_fz_n)
    loaded = upd & (jnp.sum(fz_n) > 0.1 * weight_n)
    zmp_err2 = jnp.sum((zmp_m - zmp_ref_m) ** 2)
    zmp_sq = acc.zmp_sq_sum + jnp.where(loaded, zmp_err2, 0.0)
    zmp_n = acc.zmp_count + loaded.astype(jnp.float32)
    fz_sq = acc.fz_sq_sum + safe(jnp.sum((fz_n - fz_des_n) ** 2))
    fz_n_count = acc.fz_count + 2.0 * upd.astype(jnp.float32)
    before_walk = time_s <= walk_start_s
    x_start = jnp.where(upd & before_walk, pelvis_pos_m[0], acc.x_walk_start_m)
    x_last = jnp.where(upd, pelvis_pos_m[0], acc.x_last_m)
    y_last = jnp.where(upd, pelvis_pos_m[1], acc.y_last_m)
    yaw_last = jnp.where(upd, quat_yaw_rad(pelvis_quat), acc.yaw_last_rad)
    t_last = jnp.where(upd, time_s, acc.t_last_s)

    t = sur.impact_temperature_n
    step_lse = jax.nn.logsumexp(fz_n / t)
    lse = jnp.where(upd, jnp.logaddexp(acc.soft_peak_lse, step_lse), acc.soft_peak_lse)
    counted = ~diverged
    h_short = crit.fall_height_m + sur.fall_height_margin_m - height
    tilt_short = trunk_tilt_rad(pelvis_quat) - (crit.fall_tilt_rad - sur.fall_tilt_margin_rad)
    # The tilt's shortfall is turned into metres at the pelvis height's scale (1 rad ~ 1 m).
    fall_pen = _soft_shortfall(h_short, sur.softness_m) + _soft_shortfall(tilt_short, sur.softness_rad)
    fall_sum = acc.fall_pen_sum_m + jnp.where(counted, fall_pen, 0.0)
    zmp_sum = acc.zmp_pen_sum_m
    if wrench is not None:
        share = jnp.clip(wrench[:, 0] / weight_n, 0.0, 1.0)
        short = sur.zmp_margin_m - cop_inside_margin_m(wrench)
        zmp_pen = jnp.sum(share * _soft_shortfall(short, sur.softness_m))
        zmp_sum = zmp_sum + jnp.where(counted, zmp_pen, 0.0)
    steps = acc.steps + counted.astype(jnp.float32)
    return Accum(fallen, fall_time, diverged, peak, window_peak, zmp_sq, zmp_n, fz_sq, fz_n_count, x_start, x_last, y_last,
                 yaw_last, t_last, lse, fall_sum, zmp_sum, steps)


def finalize(acc: Accum, walk_start_s: float, sur: SurrogateConfig | None = None) -> Metrics:
    sur = sur or SurrogateConfig()
    n = jnp.maximum(acc.steps, 1.0)
    walked_s = jnp.maximum(acc.t_last_s - walk_start_s, 1e-6)
    distance = acc.x_last_m - acc.x_walk_start_m
    speed = jnp.where(acc.t_last_s > walk_start_s, distance / walked_s * 3.6, 0.0)
    return Metrics(
        fallen=acc.fallen,
        fall_time_s=acc.fall_time_s,
        diverged=acc.diverged,
        impact_peak_n=jnp.max(acc.peak_fz_n),
        peak_fz_n=acc.peak_fz_n,
        window_peak_fz_n=acc.window_peak_fz_n,
        speed_kmh=speed,
        distance_m=distance,
        lateral_drift_m=acc.y_last_m,
        heading_error_rad=acc.yaw_last_rad,
        zmp_rms_m=jnp.sqrt(acc.zmp_sq_sum / jnp.maximum(acc.zmp_count, 1.0)),
        force_rms_n=jnp.sqrt(acc.fz_sq_sum / jnp.maximum(acc.fz_count, 1.0)),
        soft_impact_peak_n=sur.impact_temperature_n * acc.soft_peak_lse,
        fall_margin_loss_m=acc.fall_pen_sum_m / n,
        zmp_margin_loss_m=acc.zmp_pen_sum_m / n,
    )
