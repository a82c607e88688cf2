"""Courses of boxes along +x: the geometry of the ``stairs``, ``slope`` and ``mixed`` kinds.

A course is a chain of *pieces*, each a box whose top face is one plane.  All piece boundaries
of one world are parallel lines, skewed from the y axis by an angle phi (0 for stairs); a
boundary is named by the x at which it crosses y = 0.  With ``xi = x + y tan(phi)`` (constant
along a boundary) piece i covers ``xi0[i] <= xi < xi1[i]`` and its top face rises linearly in xi
from ``z0[i]`` to ``z1[i]``:

* a flat piece has ``z0 == z1``; two flat pieces at different levels meet in a riser (a stair);
* a plate (``z0 != z1``) meets its neighbours at their levels along its own level lines, so the
  surface is continuous there (a crease, no lip).  A plate's pitch (rise along +x at fixed y)
  is ``(z1 - z0) / (xi1 - xi0) = tan(alpha)`` and its roll (rise along +y at fixed x) is
  ``tan(alpha) tan(phi) = tan(beta)``; hence ``tan(phi) = tan(beta) / tan(alpha)``.

The first and last pieces reach :data:`FAR_M` beyond the course, so each has a fixed size.  A
piece slot a world does not use (``active`` false, e.g. the slope slot of a mixed segment drawn
as a stair) is buried :data:`BURY_M` below the floor.  Everything here is NumPy, vectorized over
a leading world axis.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

FAR_M = 60.0
"""Horizontal length of the first and last pieces (beyond the course ends)."""
HALF_WIDTH_M = 2.0
"""Half extent of the course across its axis, measured along the boundaries."""
THICKNESS_M = 1.0
"""Thickness of every box: more than any riser, so the risers are solid."""
BURY_M = 50.0
"""Depth below the floor at which unused pieces are parked."""
CATCH_DEPTH_M = 1.0
"""The floor plane sits this far below the course's lowest possible level, to catch a fall."""


class Pieces(NamedTuple):
    """A batch of courses: arrays (worlds, pieces) unless noted."""

    xi0: np.ndarray
    xi1: np.ndarray
    z0: np.ndarray
    z1: np.ndarray
    active: np.ndarray  # bool
    tan_skew: np.ndarray  # (worlds,) tan(phi)


class Draws:
    """Uniform draws from one PRNG key: the k-th call reads its own NumPy stream, seeded by
    (key words, k), like ``jax.random.fold_in(key, k)``.

    Every call consumes one stream whatever the range, so the draws of one field never depend on
    whether another field is fixed or drawn.  NumPy, so sampling compiles nothing.
    """

    def __init__(self, key, n_worlds: int):
        self.words, self.n, self.count = key_words(key), n_worlds, 0

    def uniform(self, shape=()) -> np.ndarray:
        rng = np.random.default_rng([*self.words, self.count])
        self.count += 1
        return rng.random((self.n, *shape))

    def range(self, r, shape=()) -> np.ndarray:
        return r.lo + (r.hi - r.lo) * self.uniform(shape)

    def between(self, lo: float, hi: float, shape=()) -> np.ndarray:
        return lo + (hi - lo) * self.uniform(shape)

    def sign(self, shape=()) -> np.ndarray:
        return np.where(self.uniform(shape) < 0.5, -1.0, 1.0)


def key_words(key) -> list[int]:
    """The integers of a JAX PRNG key (raw ``uint32`` or typed) or of an ``int`` seed."""
    if isinstance(key, (int, np.integer)):
        return [int(key)]
    import jax

    if jax.dtypes.issubdtype(getattr(key, "dtype", None), jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return [int(w) for w in np.asarray(key, np.uint32).ravel()]


def _flat_chain(edges: np.ndarray, levels: np.ndarray, tan_skew: np.ndarray) -> Pieces:
    """Flat pieces between sorted edges (worlds, E) at levels (worlds, E + 1)."""
    cos = 1.0 / np.sqrt(1.0 + tan_skew**2)
    far = (FAR_M / cos)[:, None]
    xi0 = np.concatenate([edges[:, :1] - far, edges], axis=1)
    xi1 = np.concatenate([edges, edges[:, -1:] + far], axis=1)
    return Pieces(xi0, xi1, levels, levels.copy(), np.ones_like(levels, bool), tan_skew)


def n_pieces(kind: str, p) -> int:
    """Static number of box slots of a course kind."""
    if kind == "stairs":
        return 2 * p.steps + 1 if p.profile == "up_down" else p.steps + 1
    if kind == "slope":
        return 3
    if kind == "mixed":
        return 1 + 2 * p.segments
    raise ValueError(f"kind {kind!r} is not a course of boxes")


def level_bounds(kind: str, p) -> tuple[float, float]:
    """Lowest and highest level any world of this spec can reach (m)."""
    if kind == "stairs":
        ext = [p.steps * p.height_m.lo, p.steps * p.height_m.hi]
    elif kind == "slope":
        t = [np.tan(np.radians(p.alpha_deg.lo)), np.tan(np.radians(p.alpha_deg.hi))]
        ext = [p.length_m.hi * v for v in t]
    elif kind == "mixed":
        rise = max(p.h_max_m, p.slope_length_m.hi * np.tan(np.radians(p.alpha_max_deg)))
        ext = [-p.segments * rise, p.segments * rise]
    else:
        raise ValueError(f"kind {kind!r} is not a course of boxes")
    return float(min(0.0, *ext)), float(max(0.0, *ext))


def stairs(p, draws: Draws) -> tuple[Pieces, dict]:
    n, k = draws.n, p.steps
    h = draws.range(p.height_m)
    x0 = draws.range(p.start_x_m)
    length = draws.range(p.length_m)
    tread = draws.range(p.tread_m)
    up = x0[:, None] + tread[:, None] * np.arange(k)
    rise = h[:, None] * np.arange(1, k + 1)
    info = {"stair_height_m": h, "start_x_m": x0, "tread_m": tread}
    if p.profile == "up_down":
        top_end = up[:, -1] + length
        down = top_end[:, None] + tread[:, None] * np.arange(k)
        edges = np.concatenate([up, down], axis=1)
        levels = np.concatenate([np.zeros((n, 1)), rise, rise[:, -2::-1], np.zeros((n, 1))], axis=1)
        info.update(top_length_m=length, top_end_x_m=top_end)
    else:
        edges = up
        levels = np.concatenate([np.zeros((n, 1)), rise], axis=1)
    return _flat_chain(edges, levels, np.zeros(n)), info


def slope(p, draws: Draws) -> tuple[Pieces, dict]:
    n = draws.n
    alpha = np.radians(draws.range(p.alpha_deg))
    beta = np.radians(draws.range(p.beta_deg))
    x0 = draws.range(p.start_x_m)
    length = draws.range(p.length_m)
    tan_a, tan_b = np.tan(alpha), np.tan(beta)
    tan_skew = np.divide(tan_b, tan_a, out=np.zeros(n), where=tan_a != 0.0)
    top = length * tan_a
    cos = 1.0 / np.sqrt(1.0 + tan_skew**2)
    far = FAR_M / cos
    x1 = x0 + length
    xi0 = np.stack([x0 - far, x0, x1], axis=1)
    xi1 = np.stack([x0, x1, x1 + far], axis=1)
    z0 = np.stack([np.zeros(n), np.zeros(n), top], axis=1)
    z1 = np.stack([np.zeros(n), top, top], axis=1)
    pieces = Pieces(xi0, xi1, z0, z1, np.ones((n, 3), bool), tan_skew)
    info = {
        "alpha_deg": np.degrees(alpha),
        "beta_deg": np.degrees(beta),
        "start_x_m": x0,
        "ramp_length_m": length,
        "plateau_height_m": top,
        "skew_deg": np.degrees(np.arctan(tan_skew)),
    }
    return pieces, info


def mixed(p, draws: Draws) -> tuple[Pieces, dict]:
    n, s = draws.n, p.segments
    tan_skew_max = np.tan(np.radians(p.beta_max_deg)) / max(np.tan(np.radians(p.alpha_max_deg)), 1e-12)
    tan_skew = draws.between(-tan_skew_max, tan_skew_max)
    is_stair = draws.uniform((s,)) < p.stair_fraction
    rise = draws.sign((s,)) * draws.between(p.h_min_m, p.h_max_m, (s,))
    alpha = draws.sign((s,)) * np.radians(draws.between(p.alpha_min_deg, p.alpha_max_deg, (s,)))
    x0 = draws.range(p.start_x_m)
    slope_len = draws.range(p.slope_length_m, (s,))
    flat_len = draws.range(p.flat_length_m, (s,))

    rise = np.where(is_stair, rise, 0.0)
    alpha = np.where(is_stair, 0.0, alpha)
    plate_len = np.where(is_stair, 0.0, slope_len)
    plate_rise = plate_len * np.tan(alpha)
    beta = np.arctan(np.tan(alpha) * tan_skew[:, None])
    cos = 1.0 / np.sqrt(1.0 + tan_skew**2)
    far = FAR_M / cos
    flat_len[:, -1] = far  # the last flat stretch goes on

    seg_x = x0[:, None] + np.concatenate(
        [np.zeros((n, 1)), np.cumsum(plate_len + flat_len, axis=1)[:, :-1]], axis=1)
    plate_x1 = seg_x + plate_len
    seg_z = np.concatenate(
        [np.zeros((n, 1)), np.cumsum(rise + plate_rise, axis=1)[:, :-1]], axis=1)
    plate_z0 = seg_z + rise
    flat_z = plate_z0 + plate_rise

    xi0 = np.empty((n, 1 + 2 * s))
    xi1, z0, z1 = np.empty_like(xi0), np.empty_like(xi0), np.empty_like(xi0)
    active = np.ones_like(xi0, bool)
    xi0[:, 0], xi1[:, 0], z0[:, 0], z1[:, 0] = x0 - far, x0, 0.0, 0.0
    xi0[:, 1::2], xi1[:, 1::2], z0[:, 1::2], z1[:, 1::2] = seg_x, plate_x1, plate_z0, flat_z
    active[:, 1::2] = ~is_stair
    xi0[:, 2::2], xi1[:, 2::2] = plate_x1, plate_x1 + flat_len
    z0[:, 2::2], z1[:, 2::2] = flat_z, flat_z
    pieces = Pieces(xi0, xi1, z0, z1, active, tan_skew)
    info = {
        "segment_is_stair": is_stair,
        "segment_x_m": seg_x,
        "stair_height_m": rise,
        "alpha_deg": np.degrees(alpha),
        "beta_deg": np.degrees(beta),
        "segment_level_m": flat_z,
        "skew_deg": np.degrees(np.arctan(tan_skew)),
    }
    return pieces, info


def _quat_yaw_pitch(yaw, pitch):
    """Quaternion (w, x, y, z) of Rz(yaw) @ Ry(pitch)."""
    cz, sz = np.cos(yaw / 2), np.sin(yaw / 2)
    cy, sy = np.cos(pitch / 2), np.sin(pitch / 2)
    return np.stack([cz * cy, -sz * sy, cz * sy, sz * cy], axis=-1)


def boxes(pieces: Pieces):
    """Box geoms of the pieces: pos (worlds, P, 3), quat (worlds, P, 4), half size (worlds, P, 3).

    A box's local y runs along the boundaries, d = (-sin phi, cos phi, 0); its local x rises
    across them, u = cos(g) e + sin(g) z with e = (cos phi, sin phi, 0) and g the plate's
    steepest-slope angle; its top face contains both boundary lines of the piece and is centred
    where the course axis (y = 0) crosses the piece's midline.
    """
    phi = np.arctan(pieces.tan_skew)[:, None]
    cos = np.cos(phi)
    run = (pieces.xi1 - pieces.xi0) * cos  # horizontal distance between the boundaries
    dz = pieces.z1 - pieces.z0
    grade = np.arctan2(dz, run)
    quat = _quat_yaw_pitch(np.broadcast_to(phi, grade.shape), -grade)
    normal = np.stack([-np.sin(grade) * cos, -np.sin(grade) * np.sin(phi), np.cos(grade)], axis=-1)
    top = np.stack([0.5 * (pieces.xi0 + pieces.xi1), np.zeros_like(run), 0.5 * (pieces.z0 + pieces.z1)],
                   axis=-1)
    pos = top - 0.5 * THICKNESS_M * normal
    # Along a skewed piece the course axis (y = 0) drifts across the box by its length times
    # sin(phi): widen the box by that much so it covers HALF_WIDTH_M on both sides of the axis.
    half_width = HALF_WIDTH_M + 0.5 * (pieces.xi1 - pieces.xi0) * np.abs(np.sin(phi))
    size = np.stack([0.5 * np.hypot(run, dz), half_width, np.full_like(run, 0.5 * THICKNESS_M)],
                    axis=-1)
    idle = ~pieces.active
    pos = np.where(idle[..., None], np.array([0.0, 0.0, -BURY_M]), pos)
    quat = np.where(idle[..., None], np.array([1.0, 0.0, 0.0, 0.0]), quat)
    size = np.where(idle[..., None], np.array([0.5, HALF_WIDTH_M, 0.5 * THICKNESS_M]), size)
    return pos, quat, size


def box_rbound_aabb(size: np.ndarray):
    """MuJoCo's bounding radius and local AABB (centre, half extents) of boxes of half size ``size``."""
    rbound = np.linalg.norm(size, axis=-1)
    aabb = np.concatenate([np.zeros_like(size), size], axis=-1)
    return rbound, aabb
