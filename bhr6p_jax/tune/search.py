"""The tuner's search baselines: random search and CMA-ES with the gradient's budget of rollouts.

Both get as many simulated physics steps (primal rollouts) as the gradient tuning spent, over the
same ranges and on training worlds (never the held-out seed), and their best parameter set is
scored on the held-out worlds by the tuner's evaluator, so that the summary compares like with
like (:mod:`bhr6p_jax.tune.gradient`).

JAX and the simulator are imported inside the functions that use them, as in the other tuning
modules: importing this one should not load them.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from bhr6p_jax.sim import batch as batch_lib
from bhr6p_jax.tune import sweep as sweep_lib
from bhr6p_jax.tune.cmaes import CMAES
from bhr6p_jax.tune.space import column_values
from bhr6p_jax.tune.table import candidate_metrics, true_metrics
from bhr6p_jax.tune.tuning import Tune, Worlds, initial_z, numpy_values, tuned_config


def random_search(tune: Tune, heldout: batch_lib.Evaluator, defaults: dict[str, np.ndarray], overwrite: bool,
                  show_progress: bool) -> dict:
    """A random-search sweep (``out/random_search``) with the gradient's budget of primal rollouts;
    its best candidate (``defaults`` where none finished) on the held-out worlds."""
    out = Path(tune.out)
    n_cand = max(1, tune.iterations)  # same primal physics steps: iterations x train worlds
    # The sweep's worlds come from train.seed (the tuner saw seeds train.seed + i): both
    # draw from the training distribution, neither from the held-out seed.  With the
    # held-out horizon, chunks of the held-out size reuse the held-out program.
    same = tune.train.seconds == tune.heldout.seconds
    rs = sweep_lib.Sweep(
        axes=tune.axes, method="random", candidates=n_cand, worlds=tune.train.worlds,
        seconds=tune.train.seconds, seed=tune.train.seed, terrain=tune.terrain,
        speed_kmh=tune.speed_kmh, controller=tune.controller, objective=tune.objective,
        chunk_worlds=tune.heldout.worlds if same else tune.train.worlds, out=str(out / "random_search"),
        randomize=tune.randomize, gait=tune.gait, engine=tune.engine,
    )
    res = sweep_lib.run(rs, resume=not overwrite, overwrite=overwrite, show_progress=show_progress)
    best_leaves = sweep_lib.candidates(rs)[res.best["candidate"]] if res.best else defaults
    rs_met = heldout(best_leaves)
    rs_result = true_metrics(rs_met, tune.objective)
    rs_result["candidates"] = n_cand
    rs_result["parameters"] = dict(zip(tune.columns, column_values(tune.axes, best_leaves)))
    return rs_result


def cmaes_search(tune: Tune, heldout: batch_lib.Evaluator, show_progress: bool) -> dict:
    """CMA-ES with the gradient's budget of primal rollouts; its final mean on the held-out worlds."""
    import jax
    import yaml

    from bhr6p_jax._io import atomic_write
    from bhr6p_jax.sim import runner, sharding

    pop = tune.cmaes.population
    per = max(1, tune.train.worlds // pop)
    es = CMAES(initial_z(tune), tune.cmaes.sigma, population=pop, seed=tune.train.seed)
    batched = runner.batched_model_fields(tune.run_config(tune.train))
    mesh = sharding.local_mesh()
    n = sharding.padded(pop * per, mesh.size)
    cand_idx = np.repeat(np.arange(pop), per)
    world_idx = np.tile(np.arange(per), pop)
    pad = sharding.padded_index(pop * per, n)  # padding repeats the last candidate's last world
    cand_all, world_all = cand_idx[pad], world_idx[pad]
    compiled = None
    for g in range(tune.iterations):
        zs = es.ask().astype(np.float32)
        cands = [numpy_values(tune, z) for z in zs]
        cfg = tune.run_config(Worlds(per, tune.train.seconds, tune.train.seed + g))
        fn, base, _, axes = runner.prepare_sharded(cfg, info=False, mesh=mesh)
        args = sharding.place(batch_lib.chunk_args(base, batched, cands, cand_all, world_all), axes, mesh)
        if compiled is None:
            # The sweep's program for this many worlds (the held-out one where the shapes agree).
            compiled = batch_lib.compiled(
                batch_lib.program_key(cfg, n, mesh), fn, args, show_progress,
                f"CMA-ES rollout ({pop} x {per} worlds x {tune.train.seconds:g} s)")
        out = compiled(*args)
        met = {k: np.asarray(v)[:pop * per] for k, v in jax.block_until_ready(out.metrics)._asdict().items()}
        scores = [candidate_metrics({k: v[cand_idx == c] for k, v in met.items()}, tune.objective)["score"]
                  for c in range(pop)]
        es.tell(scores)
        if show_progress:
            sys.stderr.write(f"CMA-ES generation {g + 1}/{tune.iterations}: best score {min(scores):.4f}, "
                             f"sigma {es.sigma:.3g}\n")
    leaves = numpy_values(tune, es.mean.astype(np.float32))
    # Its final mean as a config, as the random search's best.yaml and the gradient's tuned.yaml,
    # so that all three can be scored again on fresh worlds (benchmarks/confirm_tuning.py).
    out = Path(tune.out) / "cmaes"
    out.mkdir(parents=True, exist_ok=True)
    note = (f"# CMA-ES's final mean ({tune.iterations} generations of {pop} candidates on {per} worlds each); "
            f"`bhr6p rollout --config best.yaml` replays it on the held-out worlds.\n")
    atomic_write(out / "best.yaml", (note + yaml.safe_dump(tuned_config(tune, leaves), sort_keys=False)).encode())
    result = true_metrics(heldout(leaves), tune.objective)
    result["generations"] = tune.iterations
    result["population"] = pop
    result["worlds_per_candidate"] = per
    result["parameters"] = dict(zip(tune.columns, column_values(tune.axes, leaves)))
    return result

