"""Per-world terrain draws: ``(spec, model, key) -> (batched model, in_axes, world info)``."""
from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from bhr6p_jax.terrain import build, course, rough
from bhr6p_jax.terrain.spec import TerrainSpec

_COURSES = {"stairs": course.stairs, "slope": course.slope, "mixed": course.mixed}


COURSE_FIELDS = ("geom_pos", "geom_quat", "geom_size", "geom_rbound", "geom_aabb")
"""Model fields a course sets (per world where they vary, shared by all worlds where not)."""


def batched_fields(spec: TerrainSpec) -> tuple[str, ...]:
    """The model fields that vary across the worlds of ``spec`` (a static function of the spec)."""
    p = spec.params
    if spec.kind == "rough":
        return ("hfield_data",)
    if spec.kind == "stairs":
        resized = (not p.tread_m.fixed and p.steps > 1) or (
            not p.length_m.fixed and p.profile == "up_down")
        moved = resized or not (p.height_m.fixed and p.start_x_m.fixed)
        turned = False
    elif spec.kind == "slope":
        turned = not (p.alpha_deg.fixed and p.beta_deg.fixed)
        resized = turned or not p.length_m.fixed
        moved = resized or not p.start_x_m.fixed
    elif spec.kind == "mixed":  # which slot is a plate is drawn per world
        moved = turned = resized = True
    else:
        return ()
    fields = (["geom_pos"] if moved else []) + (["geom_quat"] if turned else [])
    if resized:
        fields += ["geom_size", "geom_rbound", "geom_aabb"]
    return tuple(fields)


def _geom_ids(mj_model: mujoco.MjModel, names) -> np.ndarray:
    ids = [mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names]
    missing = [n for n, i in zip(names, ids) if i < 0]
    if missing:
        raise ValueError(f"the model has no geom '{missing[0]}': build it with build_model(spec)")
    return np.asarray(ids, np.int64)


def _tile(base: np.ndarray, n: int) -> np.ndarray:
    return np.broadcast_to(base, (n, *base.shape)).copy()


def sample_worlds(spec: TerrainSpec, mj_model: mujoco.MjModel, mjx_model: mjx.Model, key,
                  n_worlds: int) -> tuple[mjx.Model, Any, dict]:
    """Draw each world's concrete terrain from ``key``.

    Args:
      spec: the terrain spec; ``mj_model`` must be ``build_model(spec)`` (or a copy).
      mj_model: the compiled model, read for the base values of the batched fields.
      mjx_model: ``mjx.put_model(mj_model)``; its unbatched fields are shared by all worlds.
      key: a JAX PRNG key.  The same key gives the same worlds (draws are a pure function of it).
      n_worlds: batch size.

    Returns:
      ``(mjx_model_batched, in_axes, world_info)``: the model with the fields of
      :func:`batched_fields` given a leading world axis; an ``mjx.Model``-shaped tree that is
      ``None`` everywhere except those fields (``0``), for ``jax.vmap``; and a dict of per-world
      NumPy arrays (leading axis ``n_worlds``) describing the terrain for reports,
      :func:`terrain_height` and :func:`platform_motion`.
    """
    p = spec.params
    draws = course.Draws(key, n_worlds)
    updates: dict[str, np.ndarray] = {}
    if spec.kind in _COURSES:
        pieces, info = _COURSES[spec.kind](p, draws)
        pos, quat, size = course.boxes(pieces)
        ids = _geom_ids(mj_model, build.piece_geom_names(spec))
        values = {"geom_pos": pos, "geom_quat": quat, "geom_size": size}
        values["geom_rbound"], values["geom_aabb"] = course.box_rbound_aabb(size)
        batched = batched_fields(spec)
        for name in COURSE_FIELDS:
            arr = _tile(np.asarray(getattr(mj_model, name)), n_worlds)
            arr[:, ids] = values[name]
            # A field the spec does not vary is the same in every world: shared, not batched.
            updates[name] = arr if name in batched else arr[0]
        info.update(piece_xi0=pieces.xi0, piece_xi1=pieces.xi1, piece_z0=pieces.z0,
                    piece_z1=pieces.z1, piece_active=pieces.active, tan_skew=pieces.tan_skew)
    elif spec.kind == "rough":
        elevation, info = rough.sample(p, draws)
        hid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_HFIELD, build.HFIELD)
        if hid < 0:
            raise ValueError(f"the model has no hfield '{build.HFIELD}': build it with build_model(spec)")
        if elevation.shape[1] == mj_model.hfield_data.size:
            updates["hfield_data"] = elevation
        else:  # other heightfields in the model keep their data
            adr = int(mj_model.hfield_adr[hid])
            data = _tile(np.asarray(mj_model.hfield_data), n_worlds)
            data[:, adr:adr + elevation.shape[1]] = elevation
            updates["hfield_data"] = data
    elif spec.kind == "platform":
        info = {
            "rate_deg_s": draws.range(p.rate_deg_s),
            "delay_s": draws.range(p.delay_s),
            "segment_s": draws.range(p.segment_s),
            "max_angle_deg": draws.range(p.max_angle_deg),
            "pivot_x_m": draws.range(p.pivot_x_m),
        }
        flip = draws.uniform() < 0.5
        if p.mirror == "alternate":
            flip = np.arange(n_worlds) % 2 == 1
        info["sign"] = np.where(flip & (p.mirror != "none"), -1.0, 1.0)
    else:
        info = {}

    batched = batched_fields(spec)
    in_axes = jax.tree.map(lambda _: None, mjx_model)
    if batched:
        in_axes = in_axes.tree_replace({name: 0 for name in batched})
    if updates:
        mjx_model = mjx_model.tree_replace(
            {name: jnp.asarray(v, dtype=getattr(mjx_model, name).dtype) for name, v in updates.items()})
    world_info = {k: np.asarray(v, np.float32 if np.asarray(v).dtype.kind == "f" else None)
                  for k, v in info.items()}
    return mjx_model, in_axes, world_info


def set_world(spec: TerrainSpec, mj_model: mujoco.MjModel, mjx_model_batched: mjx.Model,
              index: int) -> mujoco.MjModel:
    """Write world ``index``'s terrain into ``mj_model`` (in place; returns it).

    ``mj_model`` is ``build_model(spec)`` or ``compile_spec`` of ``build_spec(spec)`` with bodies
    added (geoms are matched by name).  For C MuJoCo checks, rendering or reports of one world of
    a batch.
    """
    names = build.piece_geom_names(spec)
    ids = _geom_ids(mj_model, names)
    src = np.asarray([mjx.name2id(mjx_model_batched, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names], np.int64)
    build.allow_moving_geoms(mj_model, spec)
    batched = batched_fields(spec)
    fields = COURSE_FIELDS if spec.kind in build.COURSE_KINDS else batched
    for name in fields:
        value = np.asarray(getattr(mjx_model_batched, name))
        if name in batched:
            value = value[index]
        if name == "hfield_data":
            mj_model.hfield_data[:] = value
        else:
            getattr(mj_model, name)[ids] = value[src]
    return mj_model
