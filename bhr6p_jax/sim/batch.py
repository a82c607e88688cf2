"""Batch evaluation: many worlds (and per-world parameter sets) through one compiled rollout.

A sweep's candidates x worlds are laid out in fixed chunks (:func:`chunk_layout`), each chunk's
arguments built from the base worlds and the candidates' parameters (:func:`chunk_args`), and
every chunk run by one program compiled for that many worlds (:func:`compiled_rollout`,
:func:`program_key`).  :class:`Evaluator` scores one parameter set on fixed worlds with the same
program, so a sweep, a tuner's held-out evaluation and its search baselines of one shape share it.

Compiled programs are kept in one cache (:func:`cached`, :func:`compiled`) that holds at most
:data:`MAX_PROGRAMS`, least recently used first out: each program holds device memory (its
executable and, on accelerators, buffers reserved for it), so a process that runs many shapes
(tests, a report of several envelopes) would otherwise keep every one alive.  :func:`clear`
empties it.

Its inputs are run configs (:class:`bhr6p_jax.config.RunConfig`), parameter pytrees and arrays.
JAX and the simulator are imported inside the functions that use them: the tuning modules
import this one when a sweep or tuning file is read, before anything is simulated.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Any, Callable, Mapping

import numpy as np

from bhr6p_jax import progress

# A few programs: a sweep's chunk program, a tuner's gradient, held-out and search programs, an
# envelope's one or two per preset.
MAX_PROGRAMS = 8

_PROGRAMS: OrderedDict = OrderedDict()  # key -> compiled program (or an object holding one), least recent first


def cached(key, build: Callable[[], Any]):
    """The cache's entry for ``key``, built with ``build()`` when it has none; the least recently
    used entries beyond :data:`MAX_PROGRAMS` are dropped (their device memory with them).

    A caller that gets several programs before it runs them keeps a reference to each (as the
    robustness envelope does for its rounds): a later ``build`` may drop an earlier one from the
    cache."""
    if key in _PROGRAMS:
        _PROGRAMS.move_to_end(key)
        return _PROGRAMS[key]
    value = build()
    _PROGRAMS[key] = value
    while len(_PROGRAMS) > MAX_PROGRAMS:
        _PROGRAMS.popitem(last=False)
    return value


def clear():
    """Drop every cached program (a later call compiles, or loads from the persistent cache, anew)."""
    _PROGRAMS.clear()


def compiled(key, fn, args, show: bool, label: str):
    """``fn`` (jitted) compiled for ``args``, cached under ``key``; compiling shows ``label``."""
    def build():
        with progress.compiling(label, show):
            return fn.lower(*args).compile()

    return cached(key, build)


def chunk_layout(n_candidates: int, worlds: int, chunk_worlds: int) -> list[tuple[np.ndarray, np.ndarray, int]]:
    """``(candidate index, world index, valid count)`` per chunk; the last is padded by repetition."""
    total = n_candidates * worlds
    flat = np.arange(-(-total // chunk_worlds) * chunk_worlds)
    valid = np.minimum(flat, total - 1)
    chunks = []
    for c in range(len(flat) // chunk_worlds):
        f = valid[c * chunk_worlds:(c + 1) * chunk_worlds]
        chunks.append((f // worlds, f % worlds, int(min(chunk_worlds, total - c * chunk_worlds))))
    return chunks


def program_key(cfg, worlds: int, mesh):
    """What a compiled rollout of ``worlds`` worlds depends on (the worlds themselves do not)."""
    from bhr6p_jax.sim import runner

    spec = runner.terrain_spec(cfg.run.terrain)
    return (spec, cfg.run.controller, float(cfg.run.seconds), cfg.gait, cfg.engine, runner.randomize_config(cfg),
            worlds, mesh)


def compiled_rollout(cfg, show: bool, label: str):
    """``(program, args, axes, mesh)``: ``cfg``'s worlds, padded to the local devices, and the
    program compiled for them (:func:`compiled`), shared with sweep chunks of that many worlds.

    ``args`` are not placed; pass them through :func:`bhr6p_jax.sim.sharding.place`.
    """
    from bhr6p_jax.sim import runner, sharding

    mesh = sharding.local_mesh()
    fn, base_args, _, axes = runner.prepare_sharded(cfg, info=False, mesh=mesh)
    n = cfg.run.batch
    size = sharding.padded(n, mesh.size)
    args = sharding.select(base_args, axes, sharding.padded_index(n, size))
    program = compiled(program_key(cfg, size, mesh), fn, sharding.place(args, axes, mesh), show, label)
    return program, args, axes, mesh


def chunk_args(base_args, batched: tuple[str, ...], cands: list[dict[str, np.ndarray]], cand_idx, world_idx):
    """The rollout's arguments for one chunk: worlds ``world_idx`` with candidates ``cand_idx``.

    ``base_args`` are :func:`bhr6p_jax.sim.runner.prepare_sharded`'s arguments of the base worlds,
    ``batched`` its per-world model fields (:func:`bhr6p_jax.sim.runner.batched_model_fields`),
    ``cands`` each candidate's leaves ``{dotted name: value}``.
    """
    import jax

    from bhr6p_jax.control import params as params_lib

    m_w, plan, params_w, inits_w = base_args
    n = len(cand_idx)
    m = m_w.tree_replace({name: getattr(m_w, name)[world_idx] for name in batched}) if batched else m_w
    inits = jax.tree.map(lambda x: x[world_idx], inits_w)
    params = jax.tree.map(lambda x: np.broadcast_to(np.asarray(x[0]), (n,) + x.shape[1:]), params_w)
    updates = {name: np.stack([cands[c][name] for c in cand_idx]) for name in cands[0]}
    params = params_lib.replace_dotted(params, updates)
    # NumPy leaves are never weakly typed: every chunk matches the compiled signature.
    params = jax.tree.map(np.asarray, params)
    return m, plan, params, inits


class Evaluator:
    """True metrics of one parameter set on fixed worlds (shipped model, all local devices).

    Its program is the sweep's for the same shape (:func:`compiled_rollout`), so a random search
    whose chunks have the held-out shape compiles nothing more.  ``cfg`` gives the worlds
    (``cfg.run.batch`` of them); ``label`` is shown while compiling.
    """

    def __init__(self, cfg, show: bool, label: str):
        self.worlds = cfg.run.batch
        self.compiled, self.args, self.axes, self.mesh = compiled_rollout(cfg, show, label)

    def _args_for(self, leaves: Mapping[str, np.ndarray]):
        import jax

        from bhr6p_jax.control import params as params_lib
        from bhr6p_jax.sim import sharding

        m, plan, params_b, inits = self.args
        batch = jax.tree.leaves(inits)[0].shape[0]
        upd = {k: np.broadcast_to(np.asarray(v, np.float32), (batch,) + np.shape(v)) for k, v in leaves.items()}
        params = params_lib.replace_dotted(params_b, upd) if upd else params_b
        return sharding.place((m, plan, jax.tree.map(np.asarray, params), inits), self.axes, self.mesh)

    def __call__(self, leaves: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        import jax

        out = self.compiled(*self._args_for(leaves))
        return {k: np.asarray(v)[:self.worlds] for k, v in jax.block_until_ready(out.metrics)._asdict().items()}

