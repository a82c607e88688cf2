"""Pure JAX functions of one world's terrain (vmap them over the world axis of ``world_info``)."""
from __future__ import annotations

import jax.numpy as jnp

from bhr6p_jax.terrain import build, rough
from bhr6p_jax.terrain.spec import TerrainSpec


def platform_angle_deg(spec: TerrainSpec, world_info: dict, time_s):
    """Tilt of the platform at ``time_s`` (deg; sign convention of :class:`PlatformParams`).

    ``angle = sign * rate * sum_k directions[k] * (time spent in segment k)``, segments starting
    after the delay, clamped to +-max_angle.
    """
    p = spec.params
    w = world_info
    s = jnp.maximum(jnp.asarray(time_s, jnp.float32) - w["delay_s"], 0.0)
    seg = w["segment_s"]
    travel = 0.0
    last = len(p.directions) - 1
    for k, direction in enumerate(p.directions):
        spent = s - k * seg
        spent = jnp.maximum(spent, 0.0) if k == last else jnp.clip(spent, 0.0, seg)
        travel = travel + direction * spent
    angle = w["sign"] * w["rate_deg_s"] * travel
    return jnp.clip(angle, -w["max_angle_deg"], w["max_angle_deg"])


def platform_motion(spec: TerrainSpec, world_info: dict, time_s):
    """Pose of the kind's mocap bodies at ``time_s``: ``(mocap_pos (nmocap, 3), mocap_quat (nmocap, 4))``.

    For ``platform`` (nmocap = 1) the plate turns about the axis through ``(pivot_x_m, 0, 0)``; for
    every other kind nmocap = 0 and both arrays are empty.  Write them into ``mjx.Data`` before
    each physics step (e.g. once per control step).
    """
    if spec.kind != "platform":
        return jnp.zeros((0, 3), jnp.float32), jnp.zeros((0, 4), jnp.float32)
    half = 0.5 * jnp.deg2rad(platform_angle_deg(spec, world_info, time_s))
    c, s = jnp.cos(half), jnp.sin(half)
    zero = jnp.zeros_like(c)
    if spec.params.axis == "y":  # rising along +x is a negative turn about +y
        quat = jnp.stack([c, zero, -s, zero])
    else:  # rising along +y is a positive turn about +x
        quat = jnp.stack([c, s, zero, zero])
    pos = jnp.stack([jnp.asarray(world_info["pivot_x_m"], jnp.float32), 0.0 * c, 0.0 * c])
    return pos[None], quat[None]


def terrain_height(spec: TerrainSpec, world_info: dict, x, y, time_s=0.0):
    """Height of the terrain surface below ``(x, y)`` for one world (m); broadcasts over x, y.

    Courses: exact (piecewise planar).  Rough: the continuous wave field the heightfield samples
    (MuJoCo interpolates it linearly between grid points).  Platform: the tilted plate at
    ``time_s``.  Flat: 0.
    """
    x = jnp.asarray(x, jnp.float32)
    y = jnp.asarray(y, jnp.float32)
    w = world_info
    if spec.kind in build.COURSE_KINDS:
        xi = (x + y * w["tan_skew"])[..., None]
        xi0, xi1, z0, z1 = w["piece_xi0"], w["piece_xi1"], w["piece_z0"], w["piece_z1"]
        inside = w["piece_active"] & (xi >= xi0) & (xi < xi1)
        frac = (xi - xi0) / jnp.maximum(xi1 - xi0, 1e-9)
        z = jnp.sum(jnp.where(inside, z0 + frac * (z1 - z0), 0.0), axis=-1)
        beyond = jnp.where(xi[..., 0] < xi0[0], z0[0], z1[-1])
        return jnp.where(jnp.any(inside, axis=-1), z, beyond)
    if spec.kind == "rough":
        p = spec.params
        arg = x[..., None] * w["wave_kx"] + y[..., None] * w["wave_ky"] + w["wave_phase"]
        raw = jnp.sum(jnp.cos(arg), axis=-1)
        t = jnp.clip((x - w["start_x_m"]) / w["wavelength_m"], 0.0, 1.0)
        env = t * t * (3.0 - 2.0 * t)
        z = jnp.clip(raw * env * w["wave_norm"], -1.0, 1.0) * w["amplitude_m"]
        x_lo = -rough.BACK_M
        on = (x >= x_lo) & (x <= x_lo + p.length_m) & (jnp.abs(y) <= 0.5 * p.width_m)
        return jnp.where(on, z, build.floor_height(spec))
    if spec.kind == "platform":
        slope = jnp.tan(jnp.deg2rad(platform_angle_deg(spec, w, time_s)))
        lever = (x - w["pivot_x_m"]) if spec.params.axis == "y" else y
        return lever * slope
    return jnp.zeros(jnp.broadcast_shapes(x.shape, y.shape), jnp.float32)
