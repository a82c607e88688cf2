"""Blind terrain for batched MJX worlds: specs as data, one compiled structure per kind.

* :func:`parse_spec` / :func:`load_spec` turn plain data (``configs/terrain/*.yaml``) into a frozen
  :class:`TerrainSpec`; numeric fields are fixed values or ``[lo, hi]`` ranges drawn per world.
* :func:`build_model` compiles the robot plus the kind's terrain structure (shared by all worlds).
* :func:`sample_worlds` is the randomizer, a pure function of (spec, model, key): it returns the
  batched ``mjx.Model``, its ``in_axes`` (``None`` except the batched fields, ``0``) and per-world
  ``world_info`` arrays.
* :func:`platform_motion` (mocap pose of the rotating platform) and :func:`terrain_height` are
  pure JAX functions of one world's ``world_info``.

Kinds: ``flat``, ``stairs``, ``slope``, ``rough``, ``mixed``, ``platform``; see the parameter
dataclasses in :mod:`bhr6p_jax.terrain.spec` and the geometry in :mod:`bhr6p_jax.terrain.course`.
Every kind is level (height 0) around the origin, where the robot starts.
"""
from bhr6p_jax.terrain.build import (
    build_model,
    build_spec,
    compile_spec,
    floor_height,
    piece_geom_names,
)
from bhr6p_jax.terrain.motion import platform_angle_deg, platform_motion, terrain_height
from bhr6p_jax.terrain.sample import batched_fields, sample_worlds, set_world
from bhr6p_jax.terrain.spec import (
    CONFIG_DIR,
    KINDS,
    FlatParams,
    MixedParams,
    PlatformParams,
    Range,
    RoughParams,
    SlopeParams,
    StairsParams,
    TerrainSpec,
    TerrainSpecError,
    load_spec,
    parse_spec,
    resolve,
)

__all__ = [
    "CONFIG_DIR",
    "KINDS",
    "FlatParams",
    "MixedParams",
    "PlatformParams",
    "Range",
    "RoughParams",
    "SlopeParams",
    "StairsParams",
    "TerrainSpec",
    "TerrainSpecError",
    "batched_fields",
    "build_model",
    "build_spec",
    "compile_spec",
    "floor_height",
    "load_spec",
    "parse_spec",
    "piece_geom_names",
    "platform_angle_deg",
    "platform_motion",
    "resolve",
    "sample_worlds",
    "set_world",
    "terrain_height",
]
