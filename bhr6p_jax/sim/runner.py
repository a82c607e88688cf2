"""From a validated :class:`~bhr6p_jax.config.RunConfig` to metrics: the library API.

``run(cfg)`` builds the model, the plan, the controller and the per-world
initial states, compiles the batched rollout ahead of time (so compile and
run are timed apart) and returns NumPy metrics per world.  The worlds are split
over every local device (:mod:`bhr6p_jax.sim.sharding`); a batch whose compiled
program needs more memory than a device's budget runs in chunks of the largest
batch that fits, with the same results as one batch.  Over several devices the
results agree with one device's only to float roundoff grown by the walk (the
program of a mesh rounds differently; ``tests/test_sharding.py`` states how far).
"""
from __future__ import annotations

import copy
import dataclasses
import functools
import json
import math
import time
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bhr6p_jax import progress
from bhr6p_jax.config import ENGINE_NOT_IN_FILES, RunConfig
from bhr6p_jax.errors import ConfigError
from bhr6p_jax.sim import engine, sharding

DEFAULT_TRACE_EVERY = 5  # 20 ms between trace samples at the 4 ms control period


class Result(NamedTuple):
    metrics: dict  # name -> np.ndarray with a leading world axis
    traces: dict  # name -> np.ndarray (worlds, samples, ...)
    compile_s: float
    run_s: float
    config: RunConfig
    terrain: dict  # name -> np.ndarray per world: what each world's terrain was
    memory: dict | None = None  # sharding.MemoryPlan.as_dict() of the batch, plus the chunks run


def with_trace_every(cfg: RunConfig, every: int) -> RunConfig:
    return dataclasses.replace(cfg, engine=dataclasses.replace(cfg.engine, trace_every=every))


@functools.lru_cache(maxsize=None)
def terrain_model(spec):
    """Robot plus the terrain structure of ``spec`` (shared by every world of a batch)."""
    from bhr6p_jax import terrain

    return terrain.build_model(spec)


def terrain_spec(name_or_path: str):
    from bhr6p_jax import terrain

    return terrain.load_spec(name_or_path)


def controller_and_params(name: str, overrides: dict[str, Any]):
    """The controller named ``name``, its parameters (with dotted overrides), its info function."""
    from bhr6p_jax.control import params as params_lib
    from bhr6p_jax.control import registry

    controller, params, info_fn = registry.make(name)
    if overrides:
        if name not in registry.HIERARCHY_NAMES:
            raise ConfigError(
                f"controller parameters ({next(iter(overrides))}, ...) belong to the hierarchy "
                f"({' or '.join(registry.HIERARCHY_NAMES)}), not to '{name}'"
            )
        params = params_lib.replace_dotted(params, overrides)
    return controller, params, info_fn


def world_inits(mj_model, plan, batch: int, seed: int, terrain_info=(), robot=()) -> engine.WorldInit:
    qpos0 = engine.initial_qpos(mj_model, plan)
    keys = jax.random.split(jax.random.fold_in(jax.random.PRNGKey(seed), 1), batch)
    info = jax.tree.map(jnp.asarray, terrain_info)
    robot = jax.tree.map(jnp.asarray, robot) if robot else ()
    return engine.WorldInit(qpos=jnp.broadcast_to(qpos0, (batch,) + qpos0.shape), key=keys, terrain=info,
                            robot=robot)


def batched_model_fields(cfg: RunConfig) -> tuple[str, ...]:
    """The model fields that carry a world axis in ``cfg``'s rollout: the terrain's and the
    randomized robot's."""
    from bhr6p_jax import terrain
    from bhr6p_jax.sim import randomize

    return tuple(terrain.batched_fields(terrain_spec(cfg.run.terrain))) + randomize.model_fields(randomize_config(cfg))


def randomize_config(cfg: RunConfig):
    """The run's randomization (none when the config has no ``randomize`` section)."""
    from bhr6p_jax.sim import randomize

    return cfg.randomize if cfg.randomize is not None else randomize.OFF


def terrain_key(seed: int):
    """The key that draws the terrain of every world (kept apart from the worlds' own keys)."""
    return jax.random.fold_in(jax.random.PRNGKey(seed), 0)


_ROLLOUTS: dict = {}  # (spec, controller, engine config, info, mesh) -> (model, rollout), least recent first
MAX_CACHED_ROLLOUTS = 8


def prepare(cfg: RunConfig, info: bool = True, mesh=None, solver_iterations: int | None = None):
    """Everything a rollout needs, without running it: ``(fn, args, terrain_info)``.

    With a ``mesh`` (:func:`bhr6p_jax.sim.sharding.local_mesh`), ``fn`` splits the worlds
    over its devices and needs a batch that is a multiple of ``mesh.size``.
    ``solver_iterations`` overrides the model's constraint-solver iterations; reverse-mode
    gradients through ``mjx.step`` need 1 (more iterations run in a ``while_loop``).
    """
    fn, args, world_info, _ = prepare_sharded(cfg, info, mesh, solver_iterations)
    return fn, args, world_info


@functools.lru_cache(maxsize=None)
def _model_with_iterations(spec, iterations: int):
    mj_model = copy.deepcopy(terrain_model(spec))
    mj_model.opt.iterations = iterations
    return mj_model


def prepare_sharded(cfg: RunConfig, info: bool = True, mesh=None, solver_iterations: int | None = None):
    """:func:`prepare` plus the world axis of each argument (``sharding.rollout_axes``)."""
    from mujoco import mjx

    from bhr6p_jax import terrain
    from bhr6p_jax.planning import make_plan
    from bhr6p_jax.sim import randomize

    spec = terrain_spec(cfg.run.terrain)
    mj_model = terrain_model(spec)
    if solver_iterations is not None and solver_iterations != mj_model.opt.iterations:
        mj_model = _model_with_iterations(spec, solver_iterations)
    gait = cfg.gait
    plan = make_plan(gait, cfg.run.seconds)
    controller, params, info_fn = controller_and_params(cfg.run.controller, cfg.controller)
    ecfg = dataclasses.replace(cfg.engine, control_dt_s=gait.control_dt_s, walk_start_s=walk_start_s(gait))
    ecfg = engine.for_controller(ecfg, cfg.run.controller)
    rz = randomize_config(cfg)
    ecfg = dataclasses.replace(ecfg, randomize=rz)
    batch = cfg.run.batch
    m_batched, in_axes, world_info = terrain.sample_worlds(
        spec, mj_model, mjx.put_model(mj_model, device=jax.local_devices()[0]), terrain_key(cfg.run.seed), batch
    )
    m_batched, in_axes, robot = randomize.sample(rz, mj_model, m_batched, in_axes, cfg.run.seed, batch)
    # One function per static setting, so that rollouts of the same shapes in one process are
    # traced and compiled once (jit caches by function).  Without traces the info function is
    # never called, so the program is the same with or without it.  The function is reused for
    # the very model object it was built from only (terrain_model returns one per spec).
    info = info and ecfg.trace_every > 0
    key = (spec, cfg.run.controller, ecfg, info, mesh, int(mj_model.opt.iterations))
    built_for, fn = _ROLLOUTS.pop(key, (None, None))
    if built_for is not mj_model:
        mocap_fn = functools.partial(terrain.platform_motion, spec) if mj_model.nmocap else None
        fn = engine.make_rollout(
            mj_model,
            controller,
            ecfg,
            model_in_axes=in_axes,
            step_with_info=info_fn if info else None,
            mocap_fn=mocap_fn,
            mesh=mesh,
        )
    _ROLLOUTS[key] = (mj_model, fn)
    while len(_ROLLOUTS) > MAX_CACHED_ROLLOUTS:
        _ROLLOUTS.pop(next(iter(_ROLLOUTS)))
    # NumPy leaves are never weakly typed, so a rollout and a sweep's chunk of the same size
    # are one compiled program.
    params_b = jax.tree.map(lambda x: np.asarray(jnp.broadcast_to(x, (batch,) + jnp.shape(x))), params)
    inits = world_inits(mj_model, plan, batch, cfg.run.seed, world_info, robot)
    return fn, (m_batched, plan, params_b, inits), world_info, sharding.rollout_axes(in_axes)


def walk_start_s(gait) -> float:
    """When steady walking begins: after the stand and the ramp-up steps."""
    return float(gait.stand_s + gait.ramp_steps * gait.step_period_s)


def run(cfg: RunConfig, show_progress: bool = True, mesh=None, memory_budget_bytes: int | None = None) -> Result:
    """Simulate ``cfg.run.batch`` worlds over the devices of ``mesh`` (default: all local ones).

    The batch (padded to a multiple of the device count by repeating its last world) is
    compiled once; if that program needs more than ``memory_budget_bytes`` per device
    (default :func:`~bhr6p_jax.sim.sharding.memory_budget_bytes`), the worlds run in chunks
    of the largest batch that fits, each by one program compiled for that size.  Above
    :data:`~bhr6p_jax.sim.sharding.PROBE_WORLDS_PER_DEVICE` worlds per device the whole batch
    is not compiled: a program of that many worlds is, and its memory per world extrapolated
    to choose the chunk (whose own program is then measured too).  Padding is dropped from
    the results, which depend on the chunking only through float32 roundoff (XLA rounds
    programs of different batch sizes differently; README, "Multiple devices and hosts").

    Raises:
      ConfigError: not even one world per device fits the budget.
    """
    mesh = sharding.local_mesh() if mesh is None else mesh
    fn, args, world_info, axes = prepare_sharded(cfg, info=True, mesh=mesh)
    batch, secs, n_dev = cfg.run.batch, cfg.run.seconds, mesh.size
    budget = sharding.memory_budget_bytes(mesh) if memory_budget_bytes is None else memory_budget_bytes
    chunk = sharding.padded(batch, n_dev)
    label = f"rollout ({batch} worlds x {secs:g} s" + (f" on {n_dev} devices)" if n_dev > 1 else ")")
    compile_s = 0.0

    def compile_for(size: int, text: str):
        nonlocal compile_s
        example = sharding.place(sharding.select(args, axes, sharding.padded_index(batch, size)), axes, mesh)
        with progress.compiling(text, show_progress) as c:
            program = fn.lower(*example).compile()
        compile_s += c["seconds"]
        return program, sharding.measure(program, example, axes, mesh, budget)

    def smaller_chunk(measured: sharding.MemoryPlan, size: int, margin: float = 0.0) -> int:
        smaller = min(sharding.less_margin(measured.largest_batch(), n_dev, margin), size - n_dev)
        if smaller < n_dev:
            raise ConfigError(
                f"memory: one world per device needs about {measured.per_world_bytes / 2**20:.1f} MiB "
                f"besides {measured.replicated_bytes / 2**20:.1f} MiB shared, over the budget of "
                f"{budget / 2**20:.1f} MiB per device ({sharding.BUDGET_ENV} sets it)")
        return smaller

    probe = sharding.PROBE_WORLDS_PER_DEVICE * n_dev
    estimated_from = None
    if chunk > probe:
        probe_program, probe_plan = compile_for(probe, f"rollout ({probe} worlds x {secs:g} s) "
                                                       f"to measure its memory")
        whole = probe_plan.scaled(chunk)
        estimated_from = probe
        if not whole.fits:
            chunk = smaller_chunk(whole, chunk, sharding.EXTRAPOLATION_MARGIN)
        if chunk == probe:
            compiled, measured = probe_program, probe_plan
        else:
            del probe_program
            compiled, measured = compile_for(chunk, label if whole.fits else
                                             f"rollout in chunks of {chunk} worlds")
    else:
        compiled, whole = compile_for(chunk, label)
        measured = whole
    while not measured.fits:
        chunk = smaller_chunk(measured, chunk)
        compiled, measured = compile_for(chunk, f"rollout in chunks of {chunk} worlds")
    starts = range(0, batch, chunk)
    parts = []
    with progress.phase("simulating" + (f" ({len(starts)} chunks of {chunk} worlds)" if len(starts) > 1 else ""),
                        show_progress) as r:
        for start in starts:
            worlds = sharding.select(args, axes, sharding.padded_index(batch, chunk, start))
            out = compiled(*sharding.place(worlds, axes, mesh))
            n = min(chunk, batch - start)
            parts.append(jax.tree.map(lambda v: np.asarray(v)[:n], (out.metrics._asdict(), out.traces)))
    metrics = {k: np.concatenate([p[0][k] for p in parts]) for k in parts[0][0]}
    traces = {k: np.concatenate([p[1][k] for p in parts]) for k in parts[0][1]}
    terrain_info = {k: np.asarray(v) for k, v in world_info.items() if not k.startswith("piece_")}
    memory = {**whole.as_dict(), "chunk_worlds": chunk, "chunks": len(starts), "estimated_from_worlds": estimated_from}
    return Result(metrics, traces, compile_s, r["seconds"], cfg, terrain_info, memory)


def _stats(x: np.ndarray) -> dict:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"median": None, "p95": None, "max": None}
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "max": float(np.max(x))}


def summarize(result: Result) -> dict:
    m = result.metrics
    ok = ~m["diverged"]
    n = int(m["fallen"].shape[0])
    fallen = m["fallen"] & ok
    fall_times = m["fall_time_s"][fallen]
    mean = lambda v: float(np.mean(v[ok])) if ok.any() else None
    return {
        "fall_rate": float(np.mean(fallen)) if n else 0.0,
        "falls": int(fallen.sum()),
        "fall_time_s": _stats(fall_times) if fall_times.size else None,
        "impact_peak_n": _stats(m["impact_peak_n"][ok]),
        "impact_peak_body_weights": _stats(m["impact_peak_n"][ok] / weight_n()),
        "speed_kmh": mean(m["speed_kmh"]),
        "distance_m": mean(m["distance_m"]),
        # sizes, whichever the side: the signed per-world values are in metrics.json
        "lateral_drift_m": _stats(np.abs(m["lateral_drift_m"][ok])),
        "heading_error_rad": _stats(np.abs(m["heading_error_rad"][ok])),
        "zmp_rms_m": mean(m["zmp_rms_m"]),
        "force_rms_n": mean(m["force_rms_n"]),
        "diverged": int(m["diverged"].sum()),
        "worlds": n,
        "seconds": result.config.run.seconds,
        "controller": result.config.run.controller,
        "terrain": result.config.run.terrain,
        "randomize": randomize_config(result.config).name,
        "commanded_speed_kmh": result.config.gait.speed_kmh,
        "compile_s": result.compile_s,
        "run_s": result.run_s,
        "wall_s": result.compile_s + result.run_s,
        "devices": result.memory["devices"] if result.memory else 1,
        "chunks": result.memory["chunks"] if result.memory else 1,
        "chunk_worlds": result.memory["chunk_worlds"] if result.memory else n,
    }


def weight_n() -> float:
    from bhr6p_jax.robot import constants

    return float(constants.ROBOT_WEIGHT_N)


def _deg(rad):
    return None if rad is None else math.degrees(rad)


def format_summary(s: dict) -> str:
    def f(v, fmt):
        return "-" if v is None else format(v, fmt)

    ip = s["impact_peak_n"]
    rows = [
        ("controller / terrain", f"{s['controller']} / {s['terrain']}"
         + (f" / randomize {s['randomize']}" if s.get("randomize", "none") != "none" else "")),
        ("worlds x seconds", f"{s['worlds']} x {s['seconds']:g} s"),
        ("commanded speed", f"{s['commanded_speed_kmh']:.2f} km/h"),
        ("fall rate", f"{s['fall_rate']:.3f} ({s['falls']} of {s['worlds']})"),
        ("time of fall (median)", f(s["fall_time_s"]["median"], ".2f") + " s" if s["fall_time_s"] else "-"),
        ("impact peak median / p95 / max", f"{f(ip['median'], '.0f')} / {f(ip['p95'], '.0f')} / {f(ip['max'], '.0f')} N"),
        ("impact peak p95 (body weights)", f(s["impact_peak_body_weights"]["p95"], ".2f")),
        ("mean forward speed", f(s["speed_kmh"], ".2f") + " km/h"),
        ("distance (steady walk)", f(s["distance_m"], ".2f") + " m"),
        ("sideways drift, median / max", f(s["lateral_drift_m"]["median"], ".2f") + " / "
         + f(s["lateral_drift_m"]["max"], ".2f") + " m"),
        ("heading error, median / max", f(_deg(s["heading_error_rad"]["median"]), ".1f") + " / "
         + f(_deg(s["heading_error_rad"]["max"]), ".1f") + " deg"),
        ("ZMP tracking RMS", f(s["zmp_rms_m"] * 1000 if s["zmp_rms_m"] is not None else None, ".1f") + " mm"),
        ("foot force tracking RMS", f(s["force_rms_n"], ".0f") + " N"),
        ("diverged worlds", str(s["diverged"])),
        ("devices / chunks", f"{s['devices']} / {s['chunks']} of {s['chunk_worlds']} worlds"),
        ("compile / run", f"{s['compile_s']:.1f} s / {s['run_s']:.1f} s"),
    ]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


def is_rollout_folder(path: Path) -> bool:
    """Whether ``path`` holds what :func:`save` writes (its ``result.json`` says so)."""
    try:
        return json.loads((Path(path) / "result.json").read_text()).get("kind") == "rollout"
    except (OSError, ValueError, AttributeError):
        return False


def check_out(out: Path, overwrite: bool = False) -> None:
    """Refuse an ``--out`` that :func:`save` would fail on or that would lose files, before any work.

    A non-empty folder is replaced only with ``overwrite`` and only if it is a rollout's.
    """
    from bhr6p_jax._io import check_out_dir

    check_out_dir(out, overwrite, "--out", replaceable=is_rollout_folder, what="a rollout")


def save(result: Result, summary: dict, cfg: RunConfig, out: Path):
    """Write the rollout folder ``out``: every file, or (interrupted) none, over what was there."""
    import io

    import yaml

    from bhr6p_jax._io import jsonable, write_folder

    # Nested lists, a non-finite number (the fall time of a world that never fell: inf) as null;
    # np.asarray first, so that a JAX array or a plain number takes the same path as NumPy's.
    metrics = {k: jsonable(np.asarray(v)) for k, v in result.metrics.items()}
    metrics.update({f"terrain.{k}": jsonable(np.asarray(v)) for k, v in result.terrain.items()})
    resolved = {
        "run": dataclasses.asdict(cfg.run),
        "gait": dataclasses.asdict(cfg.gait),
        "engine": {k: v for k, v in dataclasses.asdict(cfg.engine).items() if k not in ENGINE_NOT_IN_FILES},
        "controller": dict(cfg.controller),
    }
    rz = randomize_config(cfg)
    if rz.on:
        from bhr6p_jax.sim import randomize

        # a preset by its name (a report then labels its worlds so), anything else spelled out
        named = rz.name in randomize.presets() and randomize.load(rz.name) == rz
        resolved["randomize"] = rz.name if named else randomize.to_mapping(rz)
    files = {
        "metrics.json": json.dumps(metrics).encode(),
        "summary.json": json.dumps(summary, indent=2).encode(),
        "config.yaml": yaml.safe_dump(resolved, sort_keys=False).encode(),
    }
    if result.traces:
        buf = io.BytesIO()
        np.savez_compressed(buf, **result.traces)
        files["traces.npz"] = buf.getvalue()
    # result.json last: it marks the folder as a rollout's (check_out replaces only such a folder)
    files["result.json"] = json.dumps({"kind": "rollout", "time": time.strftime("%Y-%m-%dT%H:%M:%S")}).encode()
    write_folder(out, files)
