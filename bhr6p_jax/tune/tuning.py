"""The tuning file: its sections, :class:`Tune`, its validation, and the bounded parameter map.

The format and the method are described in :mod:`bhr6p_jax.tune.gradient`.  :func:`parse`
validates a loaded file into a :class:`Tune` (one-line errors naming the key); :func:`values`
maps unconstrained coordinates ``z`` to parameter values within each axis' range, so that
every iterate of the tuner (and of its CMA-ES baseline) is a valid parameter set.

JAX, the terrains and the simulator are imported inside the functions that use them: reading
a tuning file should not load them before it is known to be valid.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from bhr6p_jax import config as config_lib
from bhr6p_jax.errors import ConfigError
from bhr6p_jax.tune.space import (SORTED_PREFIX, Axis, config_sections, format_g, integer, number, parse_axes,
                                  terrain_field, tunable_leaves)
from bhr6p_jax.tune.table import Objective, parse_objective, replay_config


KEYS = (
    "parameters", "terrain", "speed_kmh", "iterations", "train", "heldout", "heldout_every",
    "gradient", "optimizer", "loss", "objective", "random_search", "cmaes", "out", "randomize", "gait", "engine",
)
MODES = ("forward", "reverse")
OPTIMIZERS = ("adam", "sgd")
SCHEDULES = ("constant", "cosine")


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
    axes: tuple[Axis, ...]
    terrain: str
    speed_kmh: float
    iterations: int
    train: Worlds
    heldout: Worlds
    heldout_every: int
    gradient: Gradient
    optimizer: Optimizer
    loss: Loss
    objective: Objective
    random_search: RandomSearch
    out: str
    cmaes: CmaEs = CmaEs()
    controller: str = "hierarchical"
    randomize: str = "none"  # a preset name or a .yaml file (bhr6p_jax.sim.randomize)
    # the ``gait`` and ``engine`` sections of a rollout config, as given (space.config_sections)
    gait: Mapping[str, Any] = dataclasses.field(default_factory=dict, hash=False)
    engine: Mapping[str, Any] = dataclasses.field(default_factory=dict, hash=False)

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
            **{k: dict(getattr(self, k)) for k in ("gait", "engine") if getattr(self, k)},
        }

    def run_config(self, worlds: Worlds, seed: int | None = None, engine: Mapping[str, Any] | None = None):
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
        return config_lib.build({"gait": dict(self.gait), "engine": dict(self.engine)}, over)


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
            out[k] = integer(v, full, 0, 10_000_000)
        elif t in ("float", float):
            out[k] = number(v, full)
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
        raise ConfigError(f"{key}.seconds: {format_g(w.seconds)} is outside (0, 600]")
    return w


def parse(data: Mapping[str, Any], name: str = "tune", out: str | Path | None = None,
          base: str | Path | None = None, randomize: str | None = None) -> Tune:
    """Validate a loaded tuning file; one-line :class:`ConfigError` naming the key otherwise.

    ``base`` is the file's folder: a terrain file it names is taken from there.
    """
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
    axes = parse_axes(data["parameters"], tunable_leaves(controller), "random", controller)
    for a in axes:
        if a.values is not None:
            raise ConfigError(f"parameters.{a.name}: gradient tuning needs a range {{low, high, scale}}, not a list")
        if a.low == a.high:
            raise ConfigError(f"parameters.{a.name}: an empty range (low = high) leaves nothing to tune")
    terrain = terrain_field(data.get("terrain", "flat"), base)
    speed = number(data.get("speed_kmh", 4.09), "speed_kmh")
    iterations = integer(data.get("iterations", 20), "iterations", 1, 100_000)
    train = _worlds(data, "train", 8, 3.0, 100)
    heldout = _worlds(data, "heldout", 32, 6.0, 9000)
    if heldout.seed == train.seed:
        raise ConfigError("heldout.seed: must differ from train.seed (held-out worlds are never trained on)")
    every = integer(data.get("heldout_every", 5), "heldout_every", 1, 100_000)
    grad = _section(data, "gradient", Gradient)
    if not grad.world_clip >= 0.0:
        raise ConfigError(f"gradient.world_clip: expected >= 0 (0 = off), got {format_g(grad.world_clip)}")
    if grad.mode not in MODES:
        raise ConfigError(f"gradient.mode: unknown mode {grad.mode!r} (known: {', '.join(MODES)})")
    opt = _section(data, "optimizer", Optimizer)
    if opt.name not in OPTIMIZERS:
        raise ConfigError(f"optimizer.name: unknown optimizer {opt.name!r} (known: {', '.join(OPTIMIZERS)})")
    if opt.schedule not in SCHEDULES:
        raise ConfigError(f"optimizer.schedule: unknown schedule {opt.schedule!r} (known: {', '.join(SCHEDULES)})")
    if not opt.learning_rate > 0.0:
        raise ConfigError(f"optimizer.learning_rate: expected > 0, got {format_g(opt.learning_rate)}")
    if opt.clip_norm < 0.0:
        raise ConfigError(f"optimizer.clip_norm: expected >= 0 (0 = no clipping), got {format_g(opt.clip_norm)}")
    loss = _section(data, "loss", Loss)
    for n in Loss.weight_names():
        if getattr(loss, n) < 0.0:
            raise ConfigError(f"loss.{n}: expected >= 0, got {format_g(getattr(loss, n))}")
    if not 0.0 < loss.tail_fraction <= 1.0:
        raise ConfigError(f"loss.tail_fraction: expected in (0, 1] (1 = all worlds), got {format_g(loss.tail_fraction)}")
    if not np.any(loss.weights() > 0.0):
        raise ConfigError("loss: every weight is 0")
    objective = parse_objective(data.get("objective") or {})
    rs = _section(data, "random_search", RandomSearch)
    es = _section(data, "cmaes", CmaEs)
    if es.enabled and not 2 <= es.population <= 4096:
        raise ConfigError(f"cmaes.population: {es.population} is outside [2, 4096]")
    if es.enabled and not es.sigma > 0.0:
        raise ConfigError(f"cmaes.sigma: expected > 0, got {format_g(es.sigma)}")
    out_dir = out if out is not None else data.get("out", f"results/tune/{name}")
    if not isinstance(out_dir, (str, Path)):
        raise ConfigError(f"out: expected a folder, got {out_dir!r}")
    from bhr6p_jax.sim import randomize as randomize_lib

    rz = randomize_lib.setting(randomize, None, "--randomize") if randomize is not None else \
        randomize_lib.setting(data.get("randomize"), base)
    sections = config_sections(data)
    tune = Tune(tuple(axes), terrain, speed, iterations, train, heldout, every, grad, opt, loss, objective, rs,
                str(out_dir), es, randomize=rz, gait=sections["gait"], engine=sections["engine"])
    try:
        tune.run_config(train)
    except ConfigError as err:
        msg = str(err)
        raise ConfigError(msg.replace("gait.speed_kmh", "speed_kmh") if "speed_kmh" in msg else msg) from None
    return tune


def load(path: str | Path, out: str | Path | None = None, randomize: str | None = None) -> Tune:
    """Read and validate a tuning file (``randomize``, as ``--randomize``, overrides its own)."""
    p = Path(path)
    return parse(config_lib.load_yaml(p, "tuning file"), name=p.stem, out=out, base=p.parent, randomize=randomize)


# -- the parameter map -----------------------------------------------------------------------


def _unit(axis: Axis, value: float) -> float:
    if axis.scale == "log":
        lo, hi = math.log(axis.low), math.log(axis.high)
        v = math.log(value)
    else:
        lo, hi, v = axis.low, axis.high, value
    return (v - lo) / (hi - lo)


def initial_z(tune: Tune) -> np.ndarray:
    """Unconstrained coordinates of the controller's defaults (clipped just inside the ranges)."""
    defaults = tunable_leaves(tune.controller)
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
        return tunable_leaves(controller)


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
        if name.startswith(SORTED_PREFIX) and jnp.ndim(leaves[name]):
            leaves[name] = jnp.sort(leaves[name])
    return leaves


def numpy_values(tune: Tune, z) -> dict[str, np.ndarray]:
    return {k: np.asarray(v, np.float64) for k, v in values(tune, np.asarray(z, np.float32)).items()}


def tuned_config(tune: Tune, leaves: Mapping[str, np.ndarray]) -> dict:
    """A config for ``bhr6p rollout --config``: the parameter set ``leaves`` (the gradient's
    result, CMA-ES's final mean) on the held-out worlds, with the file's gait, engine and robots."""
    return replay_config(leaves, controller=tune.controller, terrain=tune.terrain, worlds=tune.heldout.worlds,
                         seconds=tune.heldout.seconds, seed=tune.heldout.seed, speed_kmh=tune.speed_kmh,
                         randomize=tune.randomize, gait=tune.gait, engine=tune.engine)
