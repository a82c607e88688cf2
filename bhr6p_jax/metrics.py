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
- ZMP tracking RMS: measured ZMP (from both feet's force/torque sensors) against
  the planned one placed on the real feet (the desired per-foot wrenches F^d
  applied at the feet's actual poses), while the feet carry at least a tenth of
  the weight; a robot that drifts sideways is judged on balance, not heading.
- foot force tracking RMS: measured Fz against the planned F^d, per foot.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp


@dataclass(frozen=True)
class FallCriteria:
    fall_height_m: float = 0.45  # pelvis above the mean ankle point
    fall_tilt_rad: float = 0.6  # trunk tilt from vertical (about 34 deg)


class Accum(NamedTuple):
    fallen: jnp.ndarray  # bool
    fall_time_s: jnp.ndarray
    diverged: jnp.ndarray  # bool
    peak_fz_n: jnp.ndarray  # (2,)
    zmp_sq_sum: jnp.ndarray
    zmp_count: jnp.ndarray
    fz_sq_sum: jnp.ndarray
    fz_count: jnp.ndarray
    x_walk_start_m: jnp.ndarray
    x_last_m: jnp.ndarray
    t_last_s: jnp.ndarray


class Metrics(NamedTuple):
    fallen: jnp.ndarray
    fall_time_s: jnp.ndarray  # inf where the world did not fall
    diverged: jnp.ndarray
    impact_peak_n: jnp.ndarray  # max over both feet
    peak_fz_n: jnp.ndarray  # (2,) per foot
    speed_kmh: jnp.ndarray
    distance_m: jnp.ndarray
    zmp_rms_m: jnp.ndarray
    force_rms_n: jnp.ndarray


def init_accum(x0_m) -> Accum:
    z = jnp.zeros((), jnp.float32)
    return Accum(
        fallen=jnp.array(False),
        fall_time_s=jnp.array(jnp.inf, jnp.float32),
        diverged=jnp.array(False),
        peak_fz_n=jnp.zeros((2,), jnp.float32),
        zmp_sq_sum=z,
        zmp_count=z,
        fz_sq_sum=z,
        fz_count=z,
        x_walk_start_m=jnp.asarray(x0_m, jnp.float32),
        x_last_m=jnp.asarray(x0_m, jnp.float32),
        t_last_s=z,
    )


def trunk_tilt_rad(quat):
    """Angle between the trunk's z axis and the world vertical."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    zz = 1.0 - 2.0 * (x * x + y * y)  # R[2, 2]
    return jnp.arccos(jnp.clip(zz / jnp.maximum(w * w + x * x + y * y + z * z, 1e-12), -1.0, 1.0))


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
) -> Accum:
    """One control step's contribution; frozen once fallen or diverged."""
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
    loaded = upd & (jnp.sum(fz_n) > 0.1 * weight_n)
    zmp_err2 = jnp.sum((zmp_m - zmp_ref_m) ** 2)
    zmp_sq = acc.zmp_sq_sum + jnp.where(loaded, zmp_err2, 0.0)
    zmp_n = acc.zmp_count + loaded.astype(jnp.float32)
    fz_sq = acc.fz_sq_sum + safe(jnp.sum((fz_n - fz_des_n) ** 2))
    fz_n_count = acc.fz_count + 2.0 * upd.astype(jnp.float32)
    before_walk = time_s <= walk_start_s
    x_start = jnp.where(upd & before_walk, pelvis_pos_m[0], acc.x_walk_start_m)
    x_last = jnp.where(upd, pelvis_pos_m[0], acc.x_last_m)
    t_last = jnp.where(upd, time_s, acc.t_last_s)
    return Accum(fallen, fall_time, diverged, peak, zmp_sq, zmp_n, fz_sq, fz_n_count, x_start, x_last, t_last)


def finalize(acc: Accum, walk_start_s: float) -> Metrics:
    walked_s = jnp.maximum(acc.t_last_s - walk_start_s, 1e-6)
    distance = acc.x_last_m - acc.x_walk_start_m
    speed = jnp.where(acc.t_last_s > walk_start_s, distance / walked_s * 3.6, 0.0)
    return Metrics(
        fallen=acc.fallen,
        fall_time_s=acc.fall_time_s,
        diverged=acc.diverged,
        impact_peak_n=jnp.max(acc.peak_fz_n),
        peak_fz_n=acc.peak_fz_n,
        speed_kmh=speed,
        distance_m=distance,
        zmp_rms_m=jnp.sqrt(acc.zmp_sq_sum / jnp.maximum(acc.zmp_count, 1.0)),
        force_rms_n=jnp.sqrt(acc.fz_sq_sum / jnp.maximum(acc.fz_count, 1.0)),
    )
