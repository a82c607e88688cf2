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
``bhr6p rollout --config``), ``summary.json``, and ``random_search/`` (a sweep results folder).
"""
from __future__ import annotations

import dataclasses
import difflib
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from bhr6p_jax._io import atomic_write, jsonable
from bhr6p_jax.errors import ConfigError
from bhr6p_jax.tune import sweep as sweep_lib

KEYS = (
    "parameters", "terrain", "speed_kmh", "iterations", "train", "heldout", "heldout_every",
    "gradient", "optimizer", "loss", "objective", "random_search", "cmaes", "out", "randomize",
)
MODES = ("forward", "reverse")
OPTIMIZERS = ("adam", "sgd")
SCHEDULES = ("constant", "cosine")
# Scales that make the loss terms comparable (see the module docstring).
FALL_SCALE_M = 0.1
ZMP_MARGIN_SCALE_M = 0.01
ZMP_TRACKING_SCALE_M = 0.05
BOOTSTRAP_RESAMPLES = 2000
CHECKPOINT = "checkpoint.json"
CURVE_CSV = "learning_curve.csv"


@dataclass(frozen=True)
class Worlds:
    worlds: int
    seconds: float
    seed: int


@dataclass(frozen=True)
class Gradient:
    mode: str = "forward"
    window_steps: int = 0
    world_clip: float = 0.0  # cap each world's gradient norm at this many times the median; 0 = off


@dataclass(frozen=True)
class Optimizer:
    name: str = "adam"
    learning_rate: float = 0.05
    clip_norm: float = 1.0
    schedule: str = "cosine"
    warmup_iterations: int = 0


@dataclass(frozen=True)
class Loss:
    impact_weight: float = 1.0
    fall_weight: float = 20.0
    zmp_margin_weight: float = 20.0
    force_tracking_weight: float = 0.0
    zmp_tracking_weight: float = 0.0
    # Share of the worlds the loss averages over, the worst first: 1 = the mean over all worlds;
    # a < 1 = the mean over the worst a of them (the conditional value at risk), a surrogate of
    # the p95 over worlds that the true objective scores.
    tail_fraction: float = 1.0

    def weights(self) -> np.ndarray:
        """The term weights, in the order of the loss vector (every field named ``*_weight``)."""
        return np.asarray([getattr(self, n) for n in self.weight_names()], np.float32)

    @classmethod
    def weight_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls) if f.name.endswith("_weight"))


@dataclass(frozen=True)
class RandomSearch:
    enabled: bool = True


@dataclass(frozen=True)
class CmaEs:
    enabled: bool = False
    population: int = 8
    sigma: float = 1.0  # initial step in the unconstrained coordinates


@dataclass(frozen=True)
class Tune:
    axes: tuple[sweep_lib.Axis, ...]
    terrain: str
    speed_kmh: float
    iterations: int
    train: Worlds
    heldout: Worlds
    heldout_every: int
    gradient: Gradient
    optimizer: Optimizer
    loss: Loss
    objective: sweep_lib.Objective
    random_search: RandomSearch
    out: str
    cmaes: CmaEs = CmaEs()
    controller: str = "hierarchical"
    randomize: str = "none"  # a preset name or a .yaml file (bhr6p_jax.sim.randomize)

    @property
    def columns(self) -> list[str]:
        return [c for a in self.axes for c in a.columns]

    def resolved(self) -> dict:
        return {
            "parameters": {a.name: a.resolved() for a in self.axes},
            "terrain": self.terrain,
            "speed_kmh": self.speed_kmh,
            "iterations": self.iterations,
            "train": dataclasses.asdict(self.train),
            "heldout": dataclasses.asdict(self.heldout),
            "heldout_every": self.heldout_every,
            "gradient": dataclasses.asdict(self.gradient),
            "optimizer": dataclasses.asdict(self.optimizer),
            "loss": dataclasses.asdict(self.loss),
            "objective": dataclasses.asdict(self.objective),
            "random_search": dataclasses.asdict(self.random_search),
            "cmaes": dataclasses.asdict(self.cmaes),
            "out": self.out,
            # absent when none: the files of earlier runs still match
            **({"randomize": self.randomize} if self.randomize != "none" else {}),
        }

    def run_config(self, worlds: Worlds, seed: int | None = None, engine: Mapping[str, Any] | None = None):
        from bhr6p_jax import config as config_lib

        over = {
            "run.batch": worlds.worlds,
            "run.seconds": worlds.seconds,
            "run.seed": worlds.seed if seed is None else seed,
            "run.terrain": self.terrain,
            "run.controller": self.controller,
            "gait.speed_kmh": self.speed_kmh,
            "randomize": self.randomize,
        }
        over.update({f"engine.{k}": v for k, v in (engine or {}).items()})
        return config_lib.build({}, over)


# -- parsing ---------------------------------------------------------------------------------


def _section(data: Mapping, key: str, cls, defaults: Mapping[str, Any] | None = None):
    raw = data.get(key)
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise ConfigError(f"{key}: expected a mapping, got {raw!r}")
    names = [f.name for f in dataclasses.fields(cls)]
    kw = dict(defaults or {})
    for k, v in raw.items():
        if k not in names:
            close = difflib.get_close_matches(str(k), names, n=1)
            hint = f"did you mean {close[0]}? " if close else ""
            raise ConfigError(f"unknown key '{key}.{k}' ({hint}known: {', '.join(names)})")
        kw[k] = v
    types = {f.name: f.type for f in dataclasses.fields(cls)}
    out = {}
    for k, v in kw.items():
        full = f"{key}.{k}"
        t = types[k]
        if t in ("int", int):
            out[k] = sweep_lib._integer(v, full, 0, 10_000_000)
        elif t in ("float", float):
            out[k] = sweep_lib._number(v, full)
        elif t in ("bool", bool):
            if not isinstance(v, bool):
                raise ConfigError(f"{full}: expected true or false, got {v!r}")
            out[k] = v
        else:
            if not isinstance(v, str):
                raise ConfigError(f"{full}: expected a string, got {v!r}")
            out[k] = v
    try:
        return cls(**out)
    except TypeError as err:
        raise ConfigError(f"{key}: {err}") from None


def _worlds(data, key, default_worlds, default_seconds, default_seed) -> Worlds:
    w = _section(data, key, Worlds, {"worlds": default_worlds, "seconds": default_seconds, "seed": default_seed})
    if not 1 <= w.worlds <= 1_000_000:
        raise ConfigError(f"{key}.worlds: {w.worlds} is outside [1, 1000000]")
    if not 0.0 < w.seconds <= 600.0:
        raise ConfigError(f"{key}.seconds: {sweep_lib._g(w.seconds)} is outside (0, 600]")
    return w


def parse(data: Mapping[str, Any], name: str = "tune", out: str | Path | None = None,
          base: str | Path | None = None, randomize: str | None = None) -> Tune:
    """Validate a loaded tuning file; one-line :class:`ConfigError` naming the key otherwise.

    ``base`` is the file's folder: a terrain file it names is taken from there.
    """
    from bhr6p_jax import terrain as terrain_lib
    from bhr6p_jax.sim import runner

    if not isinstance(data, Mapping):
        raise ConfigError("tune: expected a mapping at the top level")
    for key in data:
        if key not in KEYS:
            close = difflib.get_close_matches(str(key), KEYS, n=1)
            hint = f"did you mean {close[0]}? " if close else ""
            raise ConfigError(f"unknown key '{key}' ({hint}known: {', '.join(KEYS)})")
    if "parameters" not in data:
        raise ConfigError("parameters: missing (a mapping of dotted parameter names to ranges)")
    controller = "hierarchical"
    axes = sweep_lib._parse_axes(data["parameters"], sweep_lib.tunable_leaves(controller), "random", controller)
    for a in axes:
        if a.values is not None:
            raise ConfigError(f"parameters.{a.name}: gradient tuning needs a range {{low, high, scale}}, not a list")
        if a.low == a.high:
            raise ConfigError(f"parameters.{a.name}: an empty range (low = high) leaves nothing to tune")
    terrain = data.get("terrain", "flat")
    if not isinstance(terrain, str):
        raise ConfigError(f"terrain: expected a name or a file, got {terrain!r}")
    terrain = terrain_lib.resolve(terrain, base)
    try:
        runner.terrain_spec(terrain)
    except ConfigError as err:
        msg = str(err)
        raise ConfigError(msg if msg.startswith("terrain") else f"terrain: {msg}") from None
    speed = sweep_lib._number(data.get("speed_kmh", 4.09), "speed_kmh")
    iterations = sweep_lib._integer(data.get("iterations", 20), "iterations", 1, 100_000)
    train = _worlds(data, "train", 8, 3.0, 100)
    heldout = _worlds(data, "heldout", 32, 6.0, 9000)
    if heldout.seed == train.seed:
        raise ConfigError("heldout.seed: must differ from train.seed (held-out worlds are never trained on)")
    every = sweep_lib._integer(data.get("heldout_every", 5), "heldout_every", 1, 100_000)
    grad = _section(data, "gradient", Gradient)
    if not grad.world_clip >= 0.0:
        raise ConfigError(f"gradient.world_clip: expected >= 0 (0 = off), got {sweep_lib._g(grad.world_clip)}")
    if grad.mode not in MODES:
        raise ConfigError(f"gradient.mode: unknown mode {grad.mode!r} (known: {', '.join(MODES)})")
    opt = _section(data, "optimizer", Optimizer)
    if opt.name not in OPTIMIZERS:
        raise ConfigError(f"optimizer.name: unknown optimizer {opt.name!r} (known: {', '.join(OPTIMIZERS)})")
    if opt.schedule not in SCHEDULES:
        raise ConfigError(f"optimizer.schedule: unknown schedule {opt.schedule!r} (known: {', '.join(SCHEDULES)})")
    if not opt.learning_rate > 0.0:
        raise ConfigError(f"optimizer.learning_rate: expected > 0, got {sweep_lib._g(opt.learning_rate)}")
    if opt.clip_norm < 0.0:
        raise ConfigError(f"optimizer.clip_norm: expected >= 0 (0 = no clipping), got {sweep_lib._g(opt.clip_norm)}")
    loss = _section(data, "loss", Loss)
    for n in Loss.weight_names():
        if getattr(loss, n) < 0.0:
            raise ConfigError(f"loss.{n}: expected >= 0, got {sweep_lib._g(getattr(loss, n))}")
    if not 0.0 < loss.tail_fraction <= 1.0:
        raise ConfigError(f"loss.tail_fraction: expected in (0, 1] (1 = all worlds), got {sweep_lib._g(loss.tail_fraction)}")
    if not np.any(loss.weights() > 0.0):
        raise ConfigError("loss: every weight is 0")
    objective = sweep_lib._parse_objective(data.get("objective") or {})
    rs = _section(data, "random_search", RandomSearch)
    es = _section(data, "cmaes", CmaEs)
    if es.enabled and not 2 <= es.population <= 4096:
        raise ConfigError(f"cmaes.population: {es.population} is outside [2, 4096]")
    if es.enabled and not es.sigma > 0.0:
        raise ConfigError(f"cmaes.sigma: expected > 0, got {sweep_lib._g(es.sigma)}")
    out_dir = out if out is not None else data.get("out", f"results/tune/{name}")
    if not isinstance(out_dir, (str, Path)):
        raise ConfigError(f"out: expected a folder, got {out_dir!r}")
    from bhr6p_jax.sim import randomize as randomize_lib

    rz = randomize_lib.setting(randomize, None, "--randomize") if randomize is not None else \
        randomize_lib.setting(data.get("randomize"), base)
    tune = Tune(tuple(axes), terrain, speed, iterations, train, heldout, every, grad, opt, loss, objective, rs,
                str(out_dir), es, randomize=rz)
    try:
        tune.run_config(train)
    except ConfigError as err:
        msg = str(err)
        raise ConfigError(msg.replace("gait.speed_kmh", "speed_kmh") if "speed_kmh" in msg else msg) from None
    return tune


def load(path: str | Path, out: str | Path | None = None, randomize: str | None = None) -> Tune:
    """Read and validate a tuning file (``randomize``, as ``--randomize``, overrides its own)."""
    from bhr6p_jax import config as config_lib

    p = Path(path)
    return parse(config_lib.load_yaml(p, "tuning file"), name=p.stem, out=out, base=p.parent, randomize=randomize)


# -- the parameter map -----------------------------------------------------------------------


def _unit(axis: sweep_lib.Axis, value: float) -> float:
    if axis.scale == "log":
        lo, hi = math.log(axis.low), math.log(axis.high)
        v = math.log(value)
    else:
        lo, hi, v = axis.low, axis.high, value
    return (v - lo) / (hi - lo)


def initial_z(tune: Tune) -> np.ndarray:
    """Unconstrained coordinates of the controller's defaults (clipped just inside the ranges)."""
    defaults = sweep_lib.tunable_leaves(tune.controller)
    z = []
    for a in tune.axes:
        leaf = defaults[a.leaf]
        v = float(leaf if a.index is None else leaf[a.index])
        u = min(max(_unit(a, min(max(v, a.low), a.high)), 1e-3), 1.0 - 1e-3)
        z.append(math.log(u / (1.0 - u)))
    return np.asarray(z, np.float32)


def _defaults(controller: str) -> dict[str, np.ndarray]:
    import jax

    with jax.ensure_compile_time_eval():  # concrete defaults even when called under a trace
        return sweep_lib.tunable_leaves(controller)


def values(tune: Tune, z):
    """``{leaf: value}`` (jnp) for unconstrained ``z`` (P,); differentiable."""
    import jax
    import jax.numpy as jnp

    defaults = _defaults(tune.controller)
    u = jax.nn.sigmoid(z)
    leaves: dict[str, Any] = {}
    for i, a in enumerate(tune.axes):
        if a.scale == "log":
            lo, hi = math.log(a.low), math.log(a.high)
            v = jnp.exp(lo + u[i] * (hi - lo))
        else:
            v = a.low + u[i] * (a.high - a.low)
        leaf = leaves.get(a.leaf)
        if leaf is None:
            leaf = jnp.asarray(defaults[a.leaf], jnp.float32)
        leaves[a.leaf] = v if a.index is None else leaf.at[a.index].set(v)
    for name in list(leaves):
        if name.startswith(sweep_lib.SORTED_PREFIX) and jnp.ndim(leaves[name]):
            leaves[name] = jnp.sort(leaves[name])
    return leaves


def numpy_values(tune: Tune, z) -> dict[str, np.ndarray]:
    return {k: np.asarray(v, np.float64) for k, v in values(tune, np.asarray(z, np.float32)).items()}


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


# -- true metrics ----------------------------------------------------------------------------


# Both bootstraps are written out rather than taken from scipy.stats.bootstrap (whose percentile
# method draws the same today): their intervals are part of summary.json, which must not change
# with scipy's version.
def _bootstrap_p95_ci(x: np.ndarray, seed: int = 0) -> tuple[float, float]:
    if x.size < 2:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, (BOOTSTRAP_RESAMPLES, x.size))
    p = np.percentile(x[idx], 95, axis=1)
    return float(np.percentile(p, 2.5)), float(np.percentile(p, 97.5))


def true_metrics(metrics: Mapping[str, np.ndarray], objective: sweep_lib.Objective) -> dict[str, Any]:
    """The sweep table's metrics plus a bootstrap 95 % interval of the impact p95 (body weights)."""
    from bhr6p_jax.sim.runner import weight_n

    row = sweep_lib.candidate_metrics(metrics, objective)
    ok = ~np.asarray(metrics["diverged"], bool)
    impact = np.asarray(metrics["impact_peak_n"], np.float64)[ok] / weight_n()
    row["impact_peak_bw_p95_lo"], row["impact_peak_bw_p95_hi"] = _bootstrap_p95_ci(impact)
    return {k: (bool(v) if isinstance(v, (bool, np.bool_)) else float(v)) for k, v in row.items()}


def paired_p95_difference(before: np.ndarray, after: np.ndarray, seed: int = 0) -> dict[str, float]:
    """p95(after) - p95(before) of impact peaks on the same worlds, with a paired bootstrap 95 % interval."""
    d = float(np.percentile(after, 95) - np.percentile(before, 95))
    if before.size < 2:
        return {"value": d, "lo": math.nan, "hi": math.nan}
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, before.size, (BOOTSTRAP_RESAMPLES, before.size))
    diffs = np.percentile(after[idx], 95, axis=1) - np.percentile(before[idx], 95, axis=1)
    return {"value": d, "lo": float(np.percentile(diffs, 2.5)), "hi": float(np.percentile(diffs, 97.5))}


class _Evaluator:
    """True metrics of one parameter set on fixed worlds (shipped model, all local devices).

    Its program is the sweep's for the same shape (:func:`bhr6p_jax.tune.sweep.compiled_rollout`),
    so a random search whose chunks have the held-out shape compiles nothing more.
    """

    def __init__(self, tune: Tune, worlds: Worlds, show: bool, label: str):
        from bhr6p_jax.tune import sweep as sweep_lib

        self.tune = tune
        self.worlds = worlds.worlds
        cfg = tune.run_config(worlds)
        self.compiled, self.args, self.axes, self.mesh = sweep_lib.compiled_rollout(
            cfg, show, f"{label} rollout ({worlds.worlds} worlds x {worlds.seconds:g} s)")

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


def tuned_config(tune: Tune, leaves: Mapping[str, np.ndarray]) -> dict:
    """A config for ``bhr6p rollout --config``: the tuned parameters on the held-out worlds."""
    return {
        "run": {"controller": tune.controller, "terrain": tune.terrain, "batch": tune.heldout.worlds,
                "seconds": tune.heldout.seconds, "seed": tune.heldout.seed},
        "gait": {"speed_kmh": tune.speed_kmh},
        "controller": sweep_lib.controller_section(leaves),
        **({"randomize": tune.randomize} if tune.randomize != "none" else {}),
    }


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


_COMPILED: dict = {}


def run(tune: Tune, resume: bool = False, overwrite: bool = False, show_progress: bool = True,
        stop_after: int | None = None) -> TuneResult | None:
    """Tune, validate, compare with random search; write the results folder.

    ``stop_after`` returns ``None`` after that many iterations of this call, as an
    interruption would leave it (to test resuming).
    """
    import jax.numpy as jnp
    import optax
    import yaml

    from bhr6p_jax import plotting, progress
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
        key = sweep_lib._diff_key(new, old)
        if key is not None:
            raise ConfigError(f"--resume: the tuning file differs from {out / 'tune.yaml'} (at '{key}')")
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / "tune.yaml", yaml.safe_dump(tune.resolved(), sort_keys=False).encode())
    atomic_write(out / "versions.json", json.dumps(sweep_lib.versions(), indent=2).encode())

    reverse = tune.gradient.mode == "reverse"
    engine_over = {"window_steps": tune.gradient.window_steps, "checkpoint_steps": reverse}
    train_cfg = tune.run_config(tune.train, engine=engine_over)
    fn, args0, _ = runner.prepare(train_cfg, info=False, solver_iterations=1 if reverse else None)
    f = make_loss_and_jacobian(tune, fn, tune.gradient.mode)
    weights = jnp.asarray(tune.loss.weights())
    optimizer, lr_fn = _optimizer(tune.optimizer, tune.iterations)

    z = jnp.asarray(initial_z(tune))
    opt_state = optimizer.init(z)
    start, rows, dropped_total, heldout_before = 0, [], 0, None
    if resume and ckpt_path.is_file():
        try:
            ck = json.loads(ckpt_path.read_text())
            z = jnp.asarray(np.asarray(ck["z"], np.float32))
            opt_state = _tree_from_json(opt_state, ck["opt_state"])
            start, rows, dropped_total = int(ck["iteration"]), list(ck["rows"]), int(ck["dropped_worlds"])
            heldout_before = ck.get("heldout_before")
        except (KeyError, ValueError, TypeError, json.JSONDecodeError):
            raise ConfigError(f"--resume: {ckpt_path} is not a checkpoint of this tool") from None
        if z.shape != (len(tune.axes),):
            raise ConfigError(f"--resume: {ckpt_path} has {z.shape[0]} parameters, the file {len(tune.axes)}")

    key = ("gradient", tune.axes, tune.terrain, tune.randomize, tune.speed_kmh, tune.train.worlds, tune.train.seconds,
           tune.gradient)
    if key not in _COMPILED:
        with progress.compiling(f"{tune.gradient.mode}-mode gradient ({tune.train.worlds} worlds x "
                            f"{tune.train.seconds:g} s, {len(tune.axes)} parameters)", show_progress):
            _COMPILED[key] = f.lower(z, weights, *args0).compile()
    compiled = _COMPILED[key]
    hkey = ("heldout", tune.terrain, tune.randomize, tune.speed_kmh, tune.heldout)
    if hkey not in _COMPILED:
        _COMPILED[hkey] = _Evaluator(tune, tune.heldout, show_progress, "held-out")
    heldout = _COMPILED[hkey]
    defaults = {a.leaf: sweep_lib.tunable_leaves(tune.controller)[a.leaf] for a in tune.axes}
    if heldout_before is None:
        heldout_before = {"metrics": {k: v.tolist() for k, v in heldout(defaults).items()}}
    before_m = {k: np.asarray(v) for k, v in heldout_before["metrics"].items()}
    if start == 0 and not rows:
        tm = sweep_lib.candidate_metrics(before_m, tune.objective)
        rows.append({"iteration": 0, **dict(zip(tune.columns, sweep_lib._column_values(tune, numpy_values(tune, z)))),
                     "heldout_fall_rate": tm["fall_rate"] + tm["diverged"],
                     "heldout_impact_peak_bw_p95": tm["impact_peak_bw_p95"], "heldout_score": tm["score"]})

    steps_per_rollout = int(round(tune.train.seconds / train_cfg.gait.control_dt_s))
    substeps = int(round(train_cfg.gait.control_dt_s / runner.terrain_model(runner.terrain_spec(tune.terrain)).opt.timestep))
    head = _curve_header(tune)

    def write_curve():
        lines = [",".join(head)] + [",".join(sweep_lib._fmt(r.get(k, math.nan)) if r.get(k) is not None
                                             else "nan" for k in head) for r in rows]
        atomic_write(out / CURVE_CSV, ("\n".join(lines) + "\n").encode())

    def heldout_row(leaves):
        met = heldout(leaves)
        tm = sweep_lib.candidate_metrics(met, tune.objective)
        return met, {"heldout_fall_rate": tm["fall_rate"] + tm["diverged"],
                     "heldout_impact_peak_bw_p95": tm["impact_peak_bw_p95"], "heldout_score": tm["score"]}

    t_grad = time.perf_counter()
    done_here = 0
    last_met = None
    for it in range(start, tune.iterations):
        t_it = time.perf_counter()
        seed = tune.train.seed + it
        _, args, _ = runner.prepare(tune.run_config(tune.train, seed=seed, engine=engine_over), info=False,
                                    solver_iterations=1 if reverse else None)
        loss_w, jac = compiled(z, weights, *args)
        counts = {}
        loss, grad, n_ok = reduce_worlds(np.asarray(loss_w), np.asarray(jac), tune.gradient.world_clip, counts,
                                         tune.loss.tail_fraction)
        dropped = int(len(loss_w) - n_ok)
        dropped_total += dropped
        lr = float(lr_fn(it))
        if n_ok:
            updates, opt_state = optimizer.update(jnp.asarray(grad), opt_state, z)
            z = optax.apply_updates(z, updates)
        leaves = numpy_values(tune, z)
        row = {"iteration": it + 1, "loss": loss, "grad_norm": float(np.linalg.norm(grad)), "finite_worlds": n_ok,
               "dropped_worlds": dropped, "clipped_worlds": counts["clipped"], "tail_worlds": counts["tail"], "learning_rate": lr}
        row.update(dict(zip(tune.columns, sweep_lib._column_values(tune, leaves))))
        last = it + 1 == tune.iterations
        if (it + 1) % tune.heldout_every == 0 or last:
            last_met, h = heldout_row(leaves)
            row.update(h)
        row["iteration_s"] = time.perf_counter() - t_it
        row["peak_device_bytes"] = _peak_bytes()  # None (nan in the curve) where the device reports none
        rows.append(row)
        write_curve()
        ck = {"iteration": it + 1, "z": np.asarray(z).tolist(), "opt_state": _tree_to_json(opt_state),
              "rows": rows, "dropped_worlds": dropped_total, "heldout_before": heldout_before}
        atomic_write(ckpt_path, json.dumps(ck).encode())
        if show_progress:
            hd = f", held-out p95 {row['heldout_impact_peak_bw_p95']:.3f} bw, falls {row['heldout_fall_rate']:.2f}" \
                if "heldout_score" in row else ""
            import sys

            sys.stderr.write(f"iteration {it + 1}/{tune.iterations}: loss {loss:.4f}, |g| {row['grad_norm']:.3g}, "
                             f"{n_ok}/{len(loss_w)} worlds{hd} ({row['iteration_s']:.1f} s)\n")
        done_here += 1
        if stop_after is not None and done_here >= stop_after and not last:
            return None
    gradient_wall = time.perf_counter() - t_grad
    leaves = numpy_values(tune, z)
    if last_met is None:
        last_met, _ = heldout_row(leaves)
    after = true_metrics(last_met, tune.objective)
    before = true_metrics(before_m, tune.objective)
    from bhr6p_jax.sim.runner import weight_n

    ok = ~(np.asarray(before_m["diverged"], bool) | np.asarray(last_met["diverged"], bool))
    change = paired_p95_difference(np.asarray(before_m["impact_peak_n"], np.float64)[ok] / weight_n(),
                                   np.asarray(last_met["impact_peak_n"], np.float64)[ok] / weight_n())
    simulated = tune.iterations * tune.train.worlds * steps_per_rollout * substeps

    rs_result, rs_wall = None, None
    if tune.random_search.enabled:
        t_rs = time.perf_counter()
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
            randomize=tune.randomize,
        )
        res = sweep_lib.run(rs, resume=not overwrite, overwrite=overwrite, show_progress=show_progress)
        best_leaves = sweep_lib.candidates(rs)[res.best["candidate"]] if res.best else defaults
        rs_met = heldout(best_leaves)
        rs_result = true_metrics(rs_met, tune.objective)
        rs_result["candidates"] = n_cand
        rs_result["parameters"] = dict(zip(tune.columns, sweep_lib._column_values(tune, best_leaves)))
        rs_wall = time.perf_counter() - t_rs

    es_result, es_wall = None, None
    if tune.cmaes.enabled:
        t_es = time.perf_counter()
        es_result = _cmaes_search(tune, heldout, show_progress)
        es_wall = time.perf_counter() - t_es

    cfg_path = out / "tuned.yaml"
    note = (f"# Tuned by gradient ({tune.gradient.mode} mode, {tune.iterations} iterations); "
            f"`bhr6p rollout --config tuned.yaml` replays it on the held-out worlds.\n")
    atomic_write(cfg_path, (note + yaml.safe_dump(tuned_config(tune, leaves), sort_keys=False)).encode())
    plotting.learning_curve(out / CURVE_CSV, out / "learning_curve.png")
    result = TuneResult(
        heldout_before=before, heldout_after=after, random_search=rs_result, impact_p95_change_bw=change,
        iterations=tune.iterations, config=cfg_path, curve=out / CURVE_CSV, wall_s=time.perf_counter() - t_start,
        gradient_wall_s=gradient_wall, random_search_wall_s=rs_wall, simulated_steps=simulated,
        dropped_worlds=dropped_total, peak_device_bytes=_peak_bytes(), cmaes=es_result, cmaes_wall_s=es_wall,
    )
    atomic_write(out / "summary.json", json.dumps(summary(result), indent=2).encode())
    stamp = {"kind": "tune", "time": time.strftime("%Y-%m-%dT%H:%M:%S")}
    atomic_write(out / "result.json", json.dumps(stamp).encode())
    return result


def _cmaes_search(tune: Tune, heldout: "_Evaluator", show_progress: bool) -> dict:
    """CMA-ES with the gradient's budget of primal rollouts; its final mean on the held-out worlds."""
    import sys

    import jax

    from bhr6p_jax.sim import runner, sharding
    from bhr6p_jax.tune.cmaes import CMAES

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
        args = sharding.place(sweep_lib._chunk_args(base, batched, cands, cand_all, world_all), axes, mesh)
        if compiled is None:
            # The sweep's program for this many worlds (the held-out one where the shapes agree).
            compiled = sweep_lib._compiled(
                sweep_lib.program_key(cfg, n, mesh), fn, args, show_progress,
                f"CMA-ES rollout ({pop} x {per} worlds x {tune.train.seconds:g} s)")
        out = compiled(*args)
        met = {k: np.asarray(v)[:pop * per] for k, v in jax.block_until_ready(out.metrics)._asdict().items()}
        scores = [sweep_lib.candidate_metrics({k: v[cand_idx == c] for k, v in met.items()}, tune.objective)["score"]
                  for c in range(pop)]
        es.tell(scores)
        if show_progress:
            sys.stderr.write(f"CMA-ES generation {g + 1}/{tune.iterations}: best score {min(scores):.4f}, "
                             f"sigma {es.sigma:.3g}\n")
    leaves = numpy_values(tune, es.mean.astype(np.float32))
    result = true_metrics(heldout(leaves), tune.objective)
    result["generations"] = tune.iterations
    result["population"] = pop
    result["worlds_per_candidate"] = per
    result["parameters"] = dict(zip(tune.columns, sweep_lib._column_values(tune, leaves)))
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
