"""Gradient tuning of controller parameters through the batched closed loop and MJX, with optax.

A tuning file is YAML::

    parameters:                    # as in a sweep file: ranges (within BOUNDS) of dotted names
      holding.z.k1: {}             #   {} = the BOUNDS range; scale log or linear
      compliance.z.k1: {low: 1.0e+7, high: 8.0e+7}
    terrain: flat                  # a name or a file, as `bhr6p rollout --terrain`
    speed_kmh: 4.09
    iterations: 30
    train:   {worlds: 8, seconds: 3.0, seed: 100}    # fresh worlds each iteration (seed + i)
    heldout: {worlds: 32, seconds: 6.0, seed: 9000}  # never seen by the tuner
    heldout_every: 5               # true held-out metrics every N iterations (and first, last)
    gradient: {mode: forward, window_steps: 0, world_clip: 3.0}
    optimizer: {name: adam, learning_rate: 0.05, clip_norm: 1.0, schedule: cosine}
    loss: {impact_weight: 1.0, fall_weight: 20.0, zmp_margin_weight: 20.0,
           force_tracking_weight: 0.0, zmp_tracking_weight: 0.0, tail_fraction: 1.0}
    objective: {impact_p95_weight: 1.0, fall_rate_weight: 10.0}   # true score, as in a sweep
    random_search: {enabled: true}  # candidates drawn with train.seed
    cmaes: {enabled: false, population: 8, sigma: 1.0}
    out: results/tune/NAME
    randomize: realistic           # optional, as in a rollout config (default none)
    gait: {foot_lift_m: 0.06}      # optional: a rollout config's gait section (not its speed)
    engine: {heading: {gain_per_s: 3.0}}   # optional: its engine section

**Loss** (per world, averaged over the worlds whose gradient is finite, or with
``tail_fraction: a < 1`` over the worst ``a`` of them: a tail mean, CVaR), of the smooth
surrogates of :mod:`bhr6p_jax.metrics`: ``impact_weight * softmax_t(Fz) / (m g)
+ fall_weight * fall margin / 0.1 m + zmp_margin_weight * ZMP margin / 0.01 m
+ force_tracking_weight * RMS(Fz - F^d) / (m g) + zmp_tracking_weight * RMS(ZMP error) / 0.05 m``.
Reported numbers are always the true metrics (falls, impact peaks) of rollouts on the
shipped model.

**Parameters** are optimized unconstrained: ``value = low + sigmoid(z) (high - low)``, on
``log(value)`` for log scales, so every iterate lies within its bounds; fuzzy breakpoint
vectors are sorted after the map (their per-element BOUNDS boxes already keep them ordered).

**Gradients.**  ``mode: forward`` (the default) takes the per-world Jacobian of the loss with
``jax.jacfwd``: one pass that carries a tangent per parameter through the controller and
``mjx.step`` of the shipped model (its constraint solver's two iterations run in a
``while_loop``, which forward mode differentiates).  Its memory does not grow with the horizon.
``mode: reverse`` uses ``jax.grad`` with ``jax.checkpoint`` on each control step; reverse mode
cannot pass MJX's solver ``while_loop``, so it runs the solver with one iteration, a slightly
different simulation whose loss is only piecewise smooth in the gains (a scan of one spring
constant jumps between neighbouring points where two iterations change smoothly:
``benchmarks/RESULTS.md``), so its gradients are noisier.  Either way ``window_steps`` truncates
backpropagation: the carried state's derivative is cut between windows of that many control
steps (the controller gains keep their direct path).  A world whose gradient is not finite is
dropped from that update and counted.  Through seconds of contact a few worlds' gradients are
far larger than the rest (``benchmarks/RESULTS.md``), and they would set the mean's direction
alone; ``world_clip: c`` scales every world's gradient down to at most ``c`` times the median
norm of that iteration's worlds before the mean (those worlds keep their direction and are
counted as clipped).

**Validation.**  Before the first and after the last iteration, the true metrics on the held-out
worlds; and, with ``random_search``, the same number of simulated physics steps (primal
rollouts; forward mode's tangents ride along in the same pass) spent on a random-search sweep
over the same ranges and training worlds, whose best candidate is then scored on the held-out
worlds too.  With ``cmaes``, a CMA-ES (:mod:`bhr6p_jax.tune.cmaes`) in the same unconstrained
coordinates gets the same budget too: ``iterations`` generations of ``population`` candidates on
``train.worlds // population`` fresh training worlds each, ranked by the true objective; its final
mean is scored on the held-out worlds.

**Output** (in ``out``): ``learning_curve.csv`` (per iteration: loss, gradient norm, dropped
worlds, learning rate, parameter values, and the held-out true metrics where evaluated),
``learning_curve.png``, ``checkpoint.json`` (rewritten atomically each iteration; ``resume``
continues from it), ``tune.yaml`` (resolved file), ``tuned.yaml`` (a config for
``bhr6p rollout --config``), ``summary.json``, ``random_search/`` (a sweep results folder, its
best candidate in ``best.yaml``) and ``cmaes/best.yaml`` (CMA-ES's final mean as a config).
"""
from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

import numpy as np

from bhr6p_jax._io import atomic_write, jsonable
from bhr6p_jax.errors import ConfigError
from bhr6p_jax.sim import batch as batch_lib
from bhr6p_jax.tune import search
from bhr6p_jax.tune.space import column_values, tunable_leaves
from bhr6p_jax.tune.table import (
    candidate_metrics,
    diff_key,
    format_cell,
    paired_p95_difference,
    true_metrics,
    versions,
)
from bhr6p_jax.tune.tuning import Optimizer, Tune, Worlds, initial_z, load, numpy_values, parse, tuned_config, values

# Besides its own, the names that the CLI, benchmarks and tests read from here (the tuning file
# and its parameter map live in bhr6p_jax.tune.tuning, the true metrics in bhr6p_jax.tune.table).
__all__ = [
    "CHECKPOINT", "CURVE_CSV", "CURVE_FIXED", "CURVE_HELDOUT", "FALL_SCALE_M", "ZMP_MARGIN_SCALE_M",
    "ZMP_TRACKING_SCALE_M", "Tuner", "TunerState", "TuneResult", "format_summary", "make_loss_and_jacobian",
    "make_tuner", "per_world_loss", "print_iteration",
    "reduce_worlds", "run", "summary", "tuned_config",
    "Tune", "Worlds", "initial_z", "load", "numpy_values", "parse", "values", "paired_p95_difference",
    "true_metrics",
]

# JAX, optax, YAML and the simulator are imported inside the functions that use them: importing
# this module (the CLI does, to validate a tuning file) should not load them.


# Scales that make the loss terms comparable (see the module docstring).
FALL_SCALE_M = 0.1
ZMP_MARGIN_SCALE_M = 0.01
ZMP_TRACKING_SCALE_M = 0.05
CHECKPOINT = "checkpoint.json"
CURVE_CSV = "learning_curve.csv"


# -- the loss --------------------------------------------------------------------------------


def per_world_loss(met, weights, weight_n: float):
    """(B,) loss of the smooth surrogates, from the rollout's metrics and the loss weights (5,)."""
    import jax.numpy as jnp

    terms = jnp.stack([
        met.soft_impact_peak_n / weight_n,
        met.fall_margin_loss_m / FALL_SCALE_M,
        met.zmp_margin_loss_m / ZMP_MARGIN_SCALE_M,
        met.force_rms_n / weight_n,
        met.zmp_rms_m / ZMP_TRACKING_SCALE_M,
    ], axis=-1)
    return terms @ weights


def make_loss_and_jacobian(tune: Tune, fn, mode: str):
    """``f(z, weights, m, plan, params_b, inits) -> (loss (B,), d loss / d z (B, P))``, jitted."""
    import jax
    import jax.numpy as jnp

    from bhr6p_jax.control import params as params_lib
    from bhr6p_jax.sim.runner import weight_n

    w_n = weight_n()

    def per_world(z, weights, m, plan, params_b, inits):
        batch = jax.tree.leaves(inits)[0].shape[0]
        upd = {k: jnp.broadcast_to(v, (batch,) + jnp.shape(v)) for k, v in values(tune, z).items()}
        met = fn(m, plan, params_lib.replace_dotted(params_b, upd), inits).metrics
        return per_world_loss(met, weights, w_n)

    if mode == "forward":
        def f(z, weights, m, plan, params_b, inits):
            loss = per_world(z, weights, m, plan, params_b, inits)
            jac = jax.jacfwd(per_world)(z, weights, m, plan, params_b, inits)
            return loss, jac
        # jacfwd re-runs the primal beside the tangents; XLA shares the work where it can.
        return jax.jit(f)

    def g(z, weights, m, plan, params_b, inits):
        # Per-world gradients from one reverse pass: each world gets its own copy of z.
        batch = jax.tree.leaves(inits)[0].shape[0]
        zb = jnp.broadcast_to(z, (batch,) + z.shape)

        def total(zb):
            upd = jax.vmap(lambda zw: values(tune, zw))(zb)
            met = fn(m, plan, params_lib.replace_dotted(params_b, upd), inits).metrics
            loss = per_world_loss(met, weights, w_n)
            return jnp.sum(loss), loss

        (_, loss), jac = jax.value_and_grad(total, has_aux=True)(zb)
        return loss, jac

    return jax.jit(g)


def reduce_worlds(loss_w: np.ndarray, jac: np.ndarray, world_clip: float = 0.0,
                  counts: dict | None = None, tail_fraction: float = 1.0) -> tuple[float, np.ndarray, int]:
    """Mean loss and gradient over the worlds whose loss and gradient are finite, and their count.

    A world with any non-finite entry is dropped whole; with none left the gradient is zero
    (the update is skipped) and the loss NaN.  With ``tail_fraction = a < 1`` the mean is over
    the ``ceil(a n)`` finite worlds of largest loss only: the conditional value at risk of the
    loss at level ``1 - a``, whose gradient (almost everywhere) is the mean gradient of those
    worlds.  With ``world_clip > 0`` each of the averaged worlds' gradients is first scaled to a
    norm of at most ``world_clip`` times their median norm.  ``counts`` (when given) gets
    ``"clipped"`` and ``"tail"`` (how many worlds were clipped and averaged).
    """
    finite = np.isfinite(loss_w) & np.all(np.isfinite(jac), axis=1)
    n_ok = int(finite.sum())
    if counts is not None:
        counts["clipped"], counts["tail"] = 0, 0
    if not n_ok:
        return math.nan, np.zeros(jac.shape[1], np.float32), 0
    lw = np.asarray(loss_w, np.float64)[finite]
    g = np.asarray(jac[finite], np.float64)
    if tail_fraction < 1.0:
        k = max(1, math.ceil(tail_fraction * n_ok - 1e-9))
        worst = np.argsort(-lw, kind="stable")[:k]
        lw, g = lw[worst], g[worst]
    if counts is not None:
        counts["tail"] = int(lw.size)
    if world_clip > 0.0:
        norms = np.linalg.norm(g, axis=1)
        cap = world_clip * float(np.median(norms))
        over = norms > cap
        if cap > 0.0 and over.any():
            g[over] *= (cap / norms[over])[:, None]
        if counts is not None:
            counts["clipped"] = int(over.sum()) if cap > 0.0 else 0
    return float(lw.mean()), g.mean(axis=0).astype(np.float32), n_ok


# -- running ---------------------------------------------------------------------------------


def _optimizer(opt: Optimizer, iterations: int):
    import optax

    if opt.schedule == "cosine":
        lr = optax.warmup_cosine_decay_schedule(
            0.0 if opt.warmup_iterations else opt.learning_rate, opt.learning_rate,
            max(opt.warmup_iterations, 1) if opt.warmup_iterations else 1, max(iterations, 2),
            end_value=0.1 * opt.learning_rate,
        ) if opt.warmup_iterations else optax.cosine_decay_schedule(opt.learning_rate, max(iterations, 1), alpha=0.1)
    else:
        lr = optax.constant_schedule(opt.learning_rate)
    base = optax.adam(lr) if opt.name == "adam" else optax.sgd(lr)
    chain = [optax.clip_by_global_norm(opt.clip_norm)] if opt.clip_norm > 0.0 else []
    return optax.chain(*chain, base), lr


def _tree_to_json(tree):
    import jax

    leaves, _ = jax.tree.flatten(tree)
    return [np.asarray(x).tolist() for x in leaves]


def _tree_from_json(like, data):
    import jax

    leaves, treedef = jax.tree.flatten(like)
    if len(leaves) != len(data):
        raise ConfigError(f"--resume: {CHECKPOINT} does not match this optimizer's state")
    return jax.tree.unflatten(treedef, [np.asarray(d, np.asarray(x).dtype).reshape(np.shape(x))
                                        for d, x in zip(data, leaves)])


@dataclass
class TuneResult:
    heldout_before: dict
    heldout_after: dict
    random_search: dict | None
    impact_p95_change_bw: dict
    iterations: int
    config: Path
    curve: Path
    wall_s: float
    gradient_wall_s: float
    random_search_wall_s: float | None
    simulated_steps: int
    dropped_worlds: int
    peak_device_bytes: int | None
    cmaes: dict | None = None
    cmaes_wall_s: float | None = None


CURVE_FIXED = ("iteration", "loss", "grad_norm", "finite_worlds", "dropped_worlds", "clipped_worlds", "tail_worlds",
               "learning_rate", "iteration_s", "peak_device_bytes")
CURVE_HELDOUT = ("heldout_fall_rate", "heldout_impact_peak_bw_p95", "heldout_score")


def _curve_header(tune: Tune) -> list[str]:
    return [*CURVE_FIXED, *tune.columns, *CURVE_HELDOUT]


def _peak_bytes() -> int | None:
    import jax

    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:  # noqa: BLE001 - backends without memory statistics (CPU)
        return None
    return int(stats["peak_bytes_in_use"]) if stats and "peak_bytes_in_use" in stats else None


class TunerState(NamedTuple):
    """What one gradient iteration hands the next, and a checkpoint keeps."""
    iteration: int  # iterations done
    z: Any  # (parameters,) unconstrained coordinates (module docstring, **Parameters**)
    opt_state: Any  # optax's state
    dropped_worlds: int  # worlds dropped so far for a gradient that was not finite


@dataclass(frozen=True)
class Tuner:
    """The gradient loop of one tuning file as a step on :class:`TunerState`, in the shape of
    brax's training states: :meth:`init` gives the first state, :meth:`step` one iteration (fresh
    training worlds, the loss and its Jacobian, the update) and its row of the learning curve.
    :func:`run` drives it and adds what is not the optimizer's: held-out scores, timings,
    checkpoints and progress.  :func:`make_tuner` builds it."""
    tune: Tune
    program: Any  # the compiled per-world loss and Jacobian
    optimizer: Any  # an optax GradientTransformation
    learning_rate: Callable[[int], Any]  # the schedule, by iteration
    weights: Any  # the loss terms' weights
    engine_overrides: Mapping[str, Any]  # the training rollouts' engine settings
    reverse: bool  # reverse mode: its rollouts run the solver with one iteration

    def init(self) -> TunerState:
        import jax.numpy as jnp

        z = jnp.asarray(initial_z(self.tune))
        return TunerState(0, z, self.optimizer.init(z), 0)

    def step(self, state: TunerState) -> tuple[TunerState, dict]:
        """One iteration, on the training worlds of seed ``train.seed + state.iteration``."""
        import jax.numpy as jnp
        import optax

        from bhr6p_jax.sim import runner

        tune, it = self.tune, state.iteration
        cfg = tune.run_config(tune.train, seed=tune.train.seed + it, engine=dict(self.engine_overrides))
        _, args, _ = runner.prepare(cfg, info=False, solver_iterations=1 if self.reverse else None)
        loss_w, jac = self.program(state.z, self.weights, *args)
        counts = {}
        loss, grad, n_ok = reduce_worlds(np.asarray(loss_w), np.asarray(jac), tune.gradient.world_clip, counts,
                                         tune.loss.tail_fraction)
        dropped = int(len(loss_w) - n_ok)
        z, opt_state = state.z, state.opt_state
        if n_ok:
            updates, opt_state = self.optimizer.update(jnp.asarray(grad), opt_state, z)
            z = optax.apply_updates(z, updates)
        row = {"iteration": it + 1, "loss": loss, "grad_norm": float(np.linalg.norm(grad)), "finite_worlds": n_ok,
               "dropped_worlds": dropped, "clipped_worlds": counts["clipped"], "tail_worlds": counts["tail"],
               "learning_rate": float(self.learning_rate(it))}
        row.update(dict(zip(tune.columns, column_values(tune.axes, numpy_values(tune, z)))))
        return TunerState(it + 1, z, opt_state, state.dropped_worlds + dropped), row


def make_tuner(tune: Tune, show_progress: bool = True) -> Tuner:
    """The :class:`Tuner` of ``tune``, its gradient compiled (or taken from the program cache)."""
    import jax.numpy as jnp

    from bhr6p_jax.sim import runner

    reverse = tune.gradient.mode == "reverse"
    engine_over = {"window_steps": tune.gradient.window_steps, "checkpoint_steps": reverse}
    train_cfg = tune.run_config(tune.train, engine=engine_over)
    fn, args0, _ = runner.prepare(train_cfg, info=False, solver_iterations=1 if reverse else None)
    f = make_loss_and_jacobian(tune, fn, tune.gradient.mode)
    weights = jnp.asarray(tune.loss.weights())
    optimizer, lr_fn = _optimizer(tune.optimizer, tune.iterations)
    key = ("gradient", tune.axes, tune.terrain, tune.randomize, tune.speed_kmh, tune.train.worlds, tune.train.seconds,
           tune.gradient, json.dumps([tune.gait, tune.engine], sort_keys=True, default=str))
    program = batch_lib.compiled(key, f, (jnp.asarray(initial_z(tune)), weights, *args0), show_progress,
                                 f"{tune.gradient.mode}-mode gradient ({tune.train.worlds} worlds x "
                                 f"{tune.train.seconds:g} s, {len(tune.axes)} parameters)")
    return Tuner(tune, program, optimizer, lr_fn, weights, engine_over, reverse)


def print_iteration(tune: Tune, row: dict, n_worlds: int):
    """The default progress line of one iteration, on stderr."""
    hd = f", held-out p95 {row['heldout_impact_peak_bw_p95']:.3f} bw, falls {row['heldout_fall_rate']:.2f}" \
        if "heldout_score" in row else ""
    sys.stderr.write(f"iteration {row['iteration']}/{tune.iterations}: loss {row['loss']:.4f}, "
                     f"|g| {row['grad_norm']:.3g}, {row['finite_worlds']}/{n_worlds} worlds{hd} "
                     f"({row['iteration_s']:.1f} s)\n")


def run(tune: Tune, resume: bool = False, overwrite: bool = False, show_progress: bool = True,
        stop_after: int | None = None,
        on_iteration: Callable[[dict], None] | None = None) -> TuneResult | None:
    """Tune, validate, compare with random search; write the results folder.

    ``stop_after`` returns ``None`` after that many iterations of this call, as an
    interruption would leave it (to test resuming).  ``on_iteration`` receives each iteration's
    row of the learning curve once it is written (by default, with ``show_progress``, a line on
    stderr).
    """
    import jax.numpy as jnp
    import yaml

    from bhr6p_jax import plotting
    from bhr6p_jax.sim import runner

    t_start = time.perf_counter()
    out = Path(tune.out)
    ckpt_path = out / CHECKPOINT
    if not resume and (ckpt_path.exists() or (out / CURVE_CSV).exists()) and not overwrite:
        raise ConfigError(f"out: {out} holds a tuning run (pass --resume to continue or --overwrite to start over)")
    if resume and (out / "tune.yaml").is_file():
        old = yaml.safe_load((out / "tune.yaml").read_text()) or {}
        new = yaml.safe_load(yaml.safe_dump(tune.resolved(), sort_keys=False))
        old.pop("out", None)
        new.pop("out", None)
        key = diff_key(new, old)
        if key is not None:
            raise ConfigError(f"--resume: the tuning file differs from {out / 'tune.yaml'} (at '{key}')")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "tune.yaml", yaml.safe_dump(tune.resolved(), sort_keys=False).encode())
    atomic_write(out / "versions.json", json.dumps(versions(), indent=2).encode())

    tuner = make_tuner(tune, show_progress)
    state = tuner.init()
    start, rows, heldout_before = 0, [], None
    if resume and ckpt_path.is_file():
        try:
            ck = json.loads(ckpt_path.read_text())
            z = jnp.asarray(np.asarray(ck["z"], np.float32))
            opt_state = _tree_from_json(state.opt_state, ck["opt_state"])
            start, rows = int(ck["iteration"]), list(ck["rows"])
            state = TunerState(start, z, opt_state, int(ck["dropped_worlds"]))
            heldout_before = ck.get("heldout_before")
        except (KeyError, ValueError, TypeError, json.JSONDecodeError):
            raise ConfigError(f"--resume: {ckpt_path} is not a checkpoint of this tool") from None
        if state.z.shape != (len(tune.axes),):
            raise ConfigError(f"--resume: {ckpt_path} has {state.z.shape[0]} parameters, the file {len(tune.axes)}")

    hkey = ("heldout", tune.terrain, tune.randomize, tune.speed_kmh, tune.heldout)
    heldout = batch_lib.cached(hkey, lambda: batch_lib.Evaluator(
        tune.run_config(tune.heldout), show_progress,
        f"held-out rollout ({tune.heldout.worlds} worlds x {tune.heldout.seconds:g} s)"))
    defaults = {a.leaf: tunable_leaves(tune.controller)[a.leaf] for a in tune.axes}
    if heldout_before is None:
        heldout_before = {"metrics": {k: v.tolist() for k, v in heldout(defaults).items()}}
    before_m = {k: np.asarray(v) for k, v in heldout_before["metrics"].items()}
    if start == 0 and not rows:
        tm = candidate_metrics(before_m, tune.objective)
        rows.append({"iteration": 0, **dict(zip(tune.columns, column_values(tune.axes, numpy_values(tune, state.z)))),
                     "heldout_fall_rate": tm["fall_rate"] + tm["diverged"],
                     "heldout_impact_peak_bw_p95": tm["impact_peak_bw_p95"], "heldout_score": tm["score"]})

    control_dt_s = tune.run_config(tune.train).gait.control_dt_s
    steps_per_rollout = int(round(tune.train.seconds / control_dt_s))
    substeps = int(round(control_dt_s / runner.terrain_model(runner.terrain_spec(tune.terrain)).opt.timestep))
    if on_iteration is None and show_progress:
        on_iteration = lambda row: print_iteration(tune, row, tune.train.worlds)  # noqa: E731
    head = _curve_header(tune)

    def write_curve():
        lines = [",".join(head)] + [",".join(format_cell(r.get(k, math.nan)) if r.get(k) is not None
                                             else "nan" for k in head) for r in rows]
        atomic_write(out / CURVE_CSV, ("\n".join(lines) + "\n").encode())

    def heldout_row(leaves):
        met = heldout(leaves)
        tm = candidate_metrics(met, tune.objective)
        return met, {"heldout_fall_rate": tm["fall_rate"] + tm["diverged"],
                     "heldout_impact_peak_bw_p95": tm["impact_peak_bw_p95"], "heldout_score": tm["score"]}

    t_grad = time.perf_counter()
    done_here = 0
    last_met = None
    for it in range(start, tune.iterations):
        t_it = time.perf_counter()
        state, row = tuner.step(state)
        leaves = numpy_values(tune, state.z)
        last = it + 1 == tune.iterations
        if (it + 1) % tune.heldout_every == 0 or last:
            last_met, h = heldout_row(leaves)
            row.update(h)
        row["iteration_s"] = time.perf_counter() - t_it
        row["peak_device_bytes"] = _peak_bytes()  # None (nan in the curve) where the device reports none
        rows.append(row)
        write_curve()
        ck = {"iteration": it + 1, "z": np.asarray(state.z).tolist(), "opt_state": _tree_to_json(state.opt_state),
              "rows": rows, "dropped_worlds": state.dropped_worlds, "heldout_before": heldout_before}
        atomic_write(ckpt_path, json.dumps(ck).encode())
        if on_iteration is not None:
            on_iteration(row)
        done_here += 1
        if stop_after is not None and done_here >= stop_after and not last:
            return None
    gradient_wall = time.perf_counter() - t_grad
    leaves = numpy_values(tune, state.z)
    if last_met is None:
        last_met, _ = heldout_row(leaves)
    after = true_metrics(last_met, tune.objective)
    before = true_metrics(before_m, tune.objective)
    from bhr6p_jax.sim.runner import weight_n

    ok = ~(np.asarray(before_m["diverged"], bool) | np.asarray(last_met["diverged"], bool))
    change = paired_p95_difference(np.asarray(before_m["impact_peak_n"], np.float64)[ok] / weight_n(),
                                   np.asarray(last_met["impact_peak_n"], np.float64)[ok] / weight_n())
    simulated = tune.iterations * tune.train.worlds * steps_per_rollout * substeps

    # The tuned config is written before the searches run, so that it survives one that fails.
    cfg_path = out / "tuned.yaml"
    note = (f"# Tuned by gradient ({tune.gradient.mode} mode, {tune.iterations} iterations); "
            f"`bhr6p rollout --config tuned.yaml` replays it on the held-out worlds.\n")
    atomic_write(cfg_path, (note + yaml.safe_dump(tuned_config(tune, leaves), sort_keys=False)).encode())

    rs_result, rs_wall = None, None
    if tune.random_search.enabled:
        t_rs = time.perf_counter()
        rs_result = search.random_search(tune, heldout, defaults, overwrite, show_progress)
        rs_wall = time.perf_counter() - t_rs

    es_result, es_wall = None, None
    if tune.cmaes.enabled:
        t_es = time.perf_counter()
        es_result = search.cmaes_search(tune, heldout, show_progress)
        es_wall = time.perf_counter() - t_es

    plotting.learning_curve(out / CURVE_CSV, out / "learning_curve.png")
    result = TuneResult(
        heldout_before=before, heldout_after=after, random_search=rs_result, impact_p95_change_bw=change,
        iterations=tune.iterations, config=cfg_path, curve=out / CURVE_CSV, wall_s=time.perf_counter() - t_start,
        gradient_wall_s=gradient_wall, random_search_wall_s=rs_wall, simulated_steps=simulated,
        dropped_worlds=state.dropped_worlds, peak_device_bytes=_peak_bytes(), cmaes=es_result, cmaes_wall_s=es_wall,
    )
    atomic_write(out / "summary.json", json.dumps(summary(result), indent=2).encode())
    stamp = {"kind": "tune", "time": time.strftime("%Y-%m-%dT%H:%M:%S")}
    atomic_write(out / "result.json", json.dumps(stamp).encode())
    return result


def summary(r: TuneResult) -> dict:
    return jsonable({
        "heldout_before": r.heldout_before,
        "heldout_after": r.heldout_after,
        "random_search": r.random_search,
        "cmaes": r.cmaes,
        "cmaes_wall_s": r.cmaes_wall_s,
        "impact_p95_change_bw": r.impact_p95_change_bw,
        "iterations": r.iterations,
        "config": str(r.config),
        "learning_curve": str(r.curve),
        "wall_s": r.wall_s,
        "gradient_wall_s": r.gradient_wall_s,
        "random_search_wall_s": r.random_search_wall_s,
        "simulated_steps": r.simulated_steps,
        "dropped_worlds": r.dropped_worlds,
        "peak_device_bytes": r.peak_device_bytes,
    })


def format_summary(r: TuneResult) -> str:
    def f(v, fmt=".3f"):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt)

    def line(name, m):
        if m is None:
            return f"{name:<22}  -"
        return (f"{name:<22}  {f(m['fall_rate'] + m['diverged'], '.3f')} [{f(m['fall_rate_lo'], '.2f')}, "
                f"{f(m['fall_rate_hi'], '.2f')}]   {f(m['impact_peak_bw_p95'])} [{f(m['impact_peak_bw_p95_lo'])}, "
                f"{f(m['impact_peak_bw_p95_hi'])}]   {f(m['score'], '.4g')}")

    c = r.impact_p95_change_bw
    rows = [
        f"{'held-out':<22}  fall rate [95 % CI]   impact p95 [95 % CI] (body weights)   score",
        line("paper parameters", r.heldout_before),
        line("gradient-tuned", r.heldout_after),
        line("random search (same steps)", r.random_search) if r.random_search is not None else "",
        line("CMA-ES (same steps)", r.cmaes) if r.cmaes is not None else "",
        f"impact p95 change: {f(c['value'], '+.3f')} body weights [95 % CI {f(c['lo'], '+.3f')}, {f(c['hi'], '+.3f')}]",
        f"{r.iterations} iterations, {r.dropped_worlds} world gradients dropped as non-finite, "
        f"{r.wall_s:.0f} s wall ({r.gradient_wall_s:.0f} s tuning"
        + (f", {r.random_search_wall_s:.0f} s random search" if r.random_search_wall_s is not None else "") + ")",
        f"tuned config: {r.config}",
    ]
    return "\n".join(x for x in rows if x)
