"""The robustness envelope's terrain: one heightfield course whose data differ per world.

Stairs and plates are the courses of :mod:`bhr6p_jax.terrain.course` sampled on a 2 cm grid,
rough ground the waves of :mod:`bhr6p_jax.terrain.rough`; :func:`envelope_terrain` builds the
model, :func:`level_heights` one axis's worlds at one level and :func:`hfield_data` their
heightfield data (:mod:`bhr6p_jax.experiments.envelope` runs them).
"""
from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from bhr6p_jax import terrain
from bhr6p_jax.robot import constants as rc
from bhr6p_jax.terrain import build, course, rough

ROLL_AXIS_PITCH_DEG = 5.0
"""Pitch of the plates of the roll axis (the paper's Table II alpha)."""
SLOPE = {"kind": "slope", "start_x_m": [0.5, 0.8], "length_m": 8.0}
ROUGH = {"kind": "rough", "wavelength_m": [0.4, 0.8], "start_x_m": [0.5, 0.8], "waves": 8}
LENGTH_MARGIN_M = 3.0
"""Heightfield length beyond the distance walked at the fastest speed."""

HFIELD_RESOLUTION_M = 0.02
"""Grid of the envelope's heightfield: a stair's riser is one cell wide (a steep face)."""
HFIELD_WIDTH_M = 4.0
"""Width across the walk: without the heading hold the blind walk's heading drifts, and on a 2 m
width 8 s walks could step off its side (``benchmarks/RESULTS.md``)."""
HFIELD_BACK_M = 1.0
"""The heightfield starts this far behind x = 0 (the robot starts on its flat part)."""
HFIELD_BASE_M = 0.1
FLOOR_BELOW_M = 1.0
"""The floor plane lies this far below the heightfield's lowest point, to catch a fall."""


@dataclass(frozen=True)
class Terrain:
    """The compiled structure shared by every world: one heightfield, data per world.

    Stairs and plates are the courses of :mod:`bhr6p_jax.terrain.course`, sampled on the grid
    (exact for plates, whose faces are planes; a riser becomes a face one cell wide); rough
    ground is :mod:`bhr6p_jax.terrain.rough`'s wave field on the same grid.  One collision
    function (sphere-heightfield) serves every kind, which keeps the program small; the sole's
    edge capsules touch course boxes only, so here a foot over a riser stands on its corners.
    """

    model: Any  # mujoco.MjModel
    length_m: float
    z_low_m: float  # height of normalized elevation 0
    z_range_m: float  # height span of normalized elevation 0..1

    @property
    def shape(self) -> tuple[int, int]:
        """(rows along y, columns along x)."""
        return (int(round(HFIELD_WIDTH_M / HFIELD_RESOLUTION_M)) + 1,
                int(round(self.length_m / HFIELD_RESOLUTION_M)) + 1)

    def grid(self) -> tuple[np.ndarray, np.ndarray]:
        rows, cols = self.shape
        return (-HFIELD_BACK_M + np.linspace(0.0, self.length_m, cols),
                np.linspace(-0.5 * HFIELD_WIDTH_M, 0.5 * HFIELD_WIDTH_M, rows))


def _spec(base: dict, **fields):
    return terrain.parse_spec({**base, **fields}, where="envelope terrain")


def envelope_terrain(seconds: float, hardest: dict[str, float]) -> Terrain:
    """The robot on a heightfield long enough for ``seconds`` at the fastest speed tested.

    ``hardest``: the hardest level of each axis (``speed_kmh``, ``slope_pitch_deg``,
    ``slope_roll_deg``, ``stair_height_m``, ``rough_amplitude_m``), which set the length and the
    height span of the heightfield.
    """
    length = min(200.0, math.ceil(hardest["speed_kmh"] / 3.6 * seconds + LENGTH_MARGIN_M))
    pitch = math.radians(max(hardest["slope_pitch_deg"], ROLL_AXIS_PITCH_DEG))
    z_high = max(hardest["stair_height_m"],
                 math.tan(pitch) * length + math.tan(math.radians(hardest["slope_roll_deg"])) * HFIELD_WIDTH_M)
    z_low = -hardest["rough_amplitude_m"]
    t = Terrain(None, float(length), z_low, z_high - z_low)
    rows, cols = t.shape
    s = mujoco.MjSpec.from_file(str(rc.model_path()))
    s.geom("floor").pos = [0.0, 0.0, z_low - FLOOR_BELOW_M]
    s.add_hfield(name=build.HFIELD, size=[0.5 * length, 0.5 * HFIELD_WIDTH_M, t.z_range_m, HFIELD_BASE_M],
                 nrow=rows, ncol=cols, userdata=[0.0] * (rows * cols))
    body = s.worldbody.add_body(name=build.TERRAIN_BODY)
    body.add_geom(name=build.HFIELD, type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname=build.HFIELD,
                  pos=[-HFIELD_BACK_M + 0.5 * length, 0.0, z_low], rgba=[0.52, 0.5, 0.47, 1.0],
                  contype=0, conaffinity=1, group=0)
    n_soles = int(np.asarray(rc.SOLE_GEOM_IDS).size)
    s.add_numeric(name="max_contact_points", data=[float(n_soles * build.CONTACTS_PER_SOLE["rough"])])
    m = s.compile()
    m.hfield_data[:] = -z_low / t.z_range_m
    return dataclasses.replace(t, model=m)


def course_heights(pieces, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Heights (worlds, rows, cols) of courses of boxes on the grid ``x`` (cols,), ``y`` (rows,)."""
    xi = x[None, None, :] + y[None, :, None] * pieces.tan_skew[:, None, None]  # (w, rows, cols)
    z = np.zeros(xi.shape)
    for i in range(pieces.xi0.shape[1]):
        xi0, xi1 = pieces.xi0[:, i, None, None], pieces.xi1[:, i, None, None]
        z0, z1 = pieces.z0[:, i, None, None], pieces.z1[:, i, None, None]
        inside = pieces.active[:, i, None, None] & (xi >= xi0) & (xi < xi1)
        z = np.where(inside, z0 + (xi - xi0) / np.maximum(xi1 - xi0, 1e-9) * (z1 - z0), z)
    return z


def level_heights(t: Terrain, axis: str, level: float, n: int, key) -> np.ndarray:
    """Terrain heights (n, rows, cols) of ``n`` worlds of one axis at one level (m)."""
    draws = course.Draws(key, n)
    x, y = t.grid()
    if axis == "rough_amplitude_m":
        p = _spec(ROUGH, amplitude_m=float(level), length_m=t.length_m, width_m=HFIELD_WIDTH_M,
                  resolution_m=HFIELD_RESOLUTION_M).params
        elevation, _ = rough.sample(p, draws)
        heights = (elevation.astype(np.float64) - 0.5) * rough.elevation_scale(p)
        return heights.reshape(n, y.size, x.size)
    if axis == "stair_height_m":  # the fig10 course at this height
        # Imported here, not with the module: the experiments import the simulator, which starts
        # JAX's backend.
        from bhr6p_jax.experiments.reproduce import FIG10_TERRAIN

        pieces, _ = course.stairs(_spec(FIG10_TERRAIN, height_m=float(level)).params, draws)
    elif axis == "slope_pitch_deg":
        pieces, _ = course.slope(_spec(SLOPE, alpha_deg=float(level), beta_deg=0.0).params, draws)
    elif axis == "slope_roll_deg":
        pieces, _ = course.slope(_spec(SLOPE, alpha_deg=ROLL_AXIS_PITCH_DEG, beta_deg=float(level)).params,
                                 draws)
    else:  # speed and pushes: flat ground
        return np.zeros((n, y.size, x.size))
    return course_heights(pieces, x, y)


def hfield_data(t: Terrain, heights_m: np.ndarray) -> np.ndarray:
    """MuJoCo's normalized elevation (worlds, rows * cols) of heights (worlds, rows, cols)."""
    data = (heights_m - t.z_low_m) / t.z_range_m
    return np.clip(data, 0.0, 1.0).astype(np.float32).reshape(heights_m.shape[0], -1)


def world_model(t: Terrain, data: np.ndarray):
    """A copy of the envelope's C model with one world's heightfield (for rendering)."""
    m = copy.copy(t.model)
    m.hfield_data[:] = data
    return m
