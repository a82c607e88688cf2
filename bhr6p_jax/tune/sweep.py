"""Parameter sweeps: many candidate controller parameter sets, each on the same terrain worlds.

A sweep file is YAML::

    parameters:                      # dotted names as in `bhr6p params`
      holding.z.k1: {low: 5.0e+5, high: 8.0e+6, scale: log}   # a range (any key may be left out:
      compliance.z.q[0]: {}                                    #   the range defaults to BOUNDS)
      balance.pitch.t_s: [0.05, 0.1, 0.2]                      # values (a grid axis)
      fuzzy.k_breakpoints: {}        # a vector leaf: one axis per element
    method: sobol                    # grid | random | sobol | lhs
    candidates: 32                   # not for grid (its size is the product of the axes)
    worlds: 4                        # terrain worlds per candidate (the same for every candidate)
    seconds: 3.0
    seed: 0
    terrain: flat                    # a name or a file, as `bhr6p rollout --terrain`
    speed_kmh: 4.09
    controller: hierarchical         # hierarchical | paper (the same parameters) | spring_damper | position
    objective: {impact_p95_weight: 1.0, fall_rate_weight: 10.0, max_fall_rate: 0.25}
    chunk_worlds: 8                  # worlds per device batch
    out: results/sweep/NAME

**Parameters.**  A leaf's name, or one element of a vector leaf as ``name[i]``; a vector leaf
named without an index is swept element by element (columns ``name[0]``, ``name[1]``, ...), or
takes whole vectors from a list of lists.  A range ``{low, high, scale}`` lies within
:data:`~bhr6p_jax.control.params.BOUNDS` (its defaults); ``scale: log`` samples ``log(value)``
uniformly.  With ``method: grid`` every axis is a list of values or a range with ``levels: n``
(``n`` points from ``low`` to ``high`` on its scale) and the candidates are their Cartesian
product, first axis slowest; with the other methods a list is drawn from uniformly.  Random
candidates come from ``numpy.random.default_rng(seed)``; Sobol and Latin hypercube points from
``scipy.stats.qmc``, scrambled with the seed (a power of two keeps Sobol points balanced).
Each fuzzy breakpoint vector (``fuzzy.*_breakpoints``) is sorted after sampling, so that the
memberships stay ordered; the table records the sorted values, which stay within BOUNDS (its
per-element bounds are nondecreasing).

**Worlds.**  The ``worlds`` terrain worlds (and per-world joint perturbations) are those of
``bhr6p rollout --batch W --seed K``: every candidate sees the same worlds (common random
numbers), so differences between candidates are not terrain luck.  Candidates x worlds are
flattened into a fixed sequence of chunks of ``chunk_worlds`` worlds (the last one padded),
all run by one compiled program; per-world parameters enter through the params pytree's leading
world axis.

**Objective.**  ``score = impact_p95_weight * p95(impact peak) / body weight
+ fall_rate_weight * (fall_rate + diverged)`` over the candidate's worlds (a diverged world counts
as a fall; the impact peak is over the worlds that did not diverge).  Lower is better.  A
candidate whose ``fall_rate + diverged`` exceeds ``max_fall_rate`` is infeasible and ranked
after every feasible one.

**Output** (in ``out``): ``results.csv`` (one row per finished candidate: ``candidate``, each
parameter column, per metric its mean and a 95 % interval over the worlds (Wilson for the fall
and divergence rates, normal approximation for means), ``score``, ``feasible``), rewritten
atomically after each chunk; ``sweep.yaml`` (the resolved sweep, itself a valid sweep file);
``versions.json``; ``best.yaml`` at the end, a config file for ``bhr6p rollout --config``.
A rerun with ``resume=True`` skips finished candidates and reruns only the chunks that hold
unfinished ones, with the same chunk layout, so its table equals that of an uninterrupted run.
"""
from __future__ import annotations

import dataclasses
import difflib
import itertools
import json
import math
import re
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from bhr6p_jax._io import atomic_write
from bhr6p_jax.errors import ConfigError

METHODS = ("grid", "random", "sobol", "lhs")
SCALES = ("log", "linear")
KEYS = (
    "parameters", "method", "candidates", "worlds", "seconds", "seed", "terrain", "speed_kmh",
    "controller", "objective", "chunk_worlds", "out", "randomize",
)
RANGE_KEYS = ("low", "high", "scale", "levels")
SORTED_PREFIX = "fuzzy."  # leaves whose elements are ordered breakpoints
RESULTS_CSV = "results.csv"
TOP_N = 5
Z_95 = 1.96
# Live buffers per world, in copies of one ``mjx.Data``: twice what XLA's memory analysis of a
# compiled flat-ground rollout on CPU reports (benchmarks/RESULTS.md), the margin for other
# backends' temporaries.
STATE_COPIES = 4

MEAN_METRICS = ("impact_peak_n", "speed_kmh", "zmp_rms_m", "force_rms_n")
METRIC_COLUMNS = (
    "fall_rate", "fall_rate_lo", "fall_rate_hi",
    "diverged", "diverged_lo", "diverged_hi",
    "impact_peak_n_p95", "impact_peak_bw_p95",
    *(f"{m}_mean{s}" for m in MEAN_METRICS for s in ("", "_lo", "_hi")),
    "score", "feasible",
)


@dataclass(frozen=True)
class Axis:
    """One swept dimension: a scalar leaf, one element of a vector leaf, or a whole vector leaf.

    ``values`` (a tuple of floats, or of tuples for a whole vector leaf) makes a list axis;
    otherwise ``low``/``high``/``scale`` a range (``levels`` points for a grid).
    """

    name: str  # as written: "holding.z.k1", "holding.z.q[0]", "balance.pitch.q"
    leaf: str
    index: int | None
    size: int  # 1, or the leaf's length for a whole vector leaf
    low: float | None = None
    high: float | None = None
    scale: str | None = None
    levels: int | None = None
    values: tuple | None = None

    @property
    def columns(self) -> list[str]:
        if self.index is None and self.size > 1:
            return [f"{self.leaf}[{i}]" for i in range(self.size)]
        return [self.name]

    def resolved(self):
        if self.values is not None:
            return [list(v) if isinstance(v, tuple) else v for v in self.values]
        out = {"low": self.low, "high": self.high, "scale": self.scale}
        if self.levels is not None:
            out["levels"] = self.levels
        return out

    def grid(self) -> list:
        if self.values is not None:
            return list(self.values)
        return list(_levels(self.low, self.high, self.scale, self.levels))

    def draw(self, u: float):
        """The value at quantile ``u`` in [0, 1)."""
        if self.values is not None:
            return self.values[min(int(u * len(self.values)), len(self.values) - 1)]
        if self.scale == "log":
            lo, hi = math.log(self.low), math.log(self.high)
            v = math.exp(lo + u * (hi - lo))
        else:
            v = self.low + u * (self.high - self.low)
        return min(max(v, self.low), self.high)


@dataclass(frozen=True)
class Objective:
    impact_p95_weight: float = 1.0
    fall_rate_weight: float = 10.0
    max_fall_rate: float | None = None


@dataclass(frozen=True)
class Sweep:
    axes: tuple[Axis, ...]
    method: str
    candidates: int  # for grid: the grid's size
    worlds: int
    seconds: float
    seed: int
    terrain: str
    speed_kmh: float
    controller: str
    objective: Objective
    chunk_worlds: int
    out: str
    randomize: str = "none"  # a preset name or a .yaml file (bhr6p_jax.sim.randomize)

    @property
    def columns(self) -> list[str]:
        return [c for a in self.axes for c in a.columns]

    @property
    def n_chunks(self) -> int:
        return -(-self.candidates * self.worlds // self.chunk_worlds)

    def resolved(self) -> dict:
        """Plain data for ``sweep.yaml``: every default filled in; parses back to the same sweep."""
        out = {
            "parameters": {a.name: a.resolved() for a in self.axes},
            "method": self.method,
        }
        if self.method != "grid":
            out["candidates"] = self.candidates
        out.update(
            worlds=self.worlds,
            seconds=self.seconds,
            seed=self.seed,
            terrain=self.terrain,
            speed_kmh=self.speed_kmh,
            controller=self.controller,
            objective=dataclasses.asdict(self.objective),
            chunk_worlds=self.chunk_worlds,
            out=self.out,
        )
        if self.randomize != "none":  # absent when none: the files of earlier sweeps still match
            out["randomize"] = self.randomize
        return out

    def run_config(self, batch: int | None = None):
        """The rollout config of this sweep's worlds (``batch`` defaults to ``worlds``)."""
        from bhr6p_jax import config as config_lib

        return config_lib.build(
            {},
            {
                "run.batch": batch or self.worlds,
                "run.seconds": self.seconds,
                "run.seed": self.seed,
                "run.terrain": self.terrain,
                "run.controller": self.controller,
                "gait.speed_kmh": self.speed_kmh,
                "randomize": self.randomize,
            },
        )


# -- parsing ---------------------------------------------------------------------------------


def _levels(lo: float, hi: float, scale: str, n: int) -> np.ndarray:
    if n == 1:
        return np.array([lo])
    v = np.geomspace(lo, hi, n) if scale == "log" else np.linspace(lo, hi, n)
    return np.clip(v, lo, hi)


def _number(value, key: str) -> float:
    from bhr6p_jax.config import _yaml11_number

    value = _yaml11_number(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{key}: expected a finite number, got {value!r}")
    return float(value)


def _integer(value, key: str, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{key}: expected an integer, got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(f"{key}: {value} is outside [{lo}, {hi}]")
    return value


def _g(x: float) -> str:
    return f"{x:g}"


_NAME = re.compile(r"^([A-Za-z0-9_.]+?)(?:\[(\d+)\])?$")


def tunable_leaves(controller: str) -> dict[str, np.ndarray]:
    """``{dotted name: default value}`` of the controller's leaves that have BOUNDS."""
    from bhr6p_jax.control import params as params_lib
    from bhr6p_jax.control import registry

    _, params, _ = registry.make(controller)
    leaves = params_lib.flatten_dotted(params)
    return {k: np.asarray(v, np.float64) for k, v in leaves.items() if k in params_lib.BOUNDS}


def _parse_axes(spec, leaves: Mapping[str, np.ndarray], method: str, controller: str) -> list[Axis]:
    from bhr6p_jax.control.params import BOUNDS

    if not isinstance(spec, Mapping):
        raise ConfigError("parameters: expected a mapping of dotted parameter names to ranges or value lists")
    if not spec:
        raise ConfigError("parameters: empty; name at least one parameter (`bhr6p params` lists them)")
    axes: list[Axis] = []
    taken: dict[str, dict[int | None, str]] = {}  # leaf -> element -> the entry that sweeps it
    for name, item in spec.items():
        key = f"parameters.{name}"
        m = _NAME.match(str(name))
        leaf, index = (m.group(1), int(m.group(2)) if m.group(2) is not None else None) if m else (str(name), None)
        if leaf not in leaves:
            close = difflib.get_close_matches(leaf, list(leaves), n=3)
            hint = f"closest: {', '.join(close)}" if close else (
                f"controller {controller!r} has no bounded parameters" if not leaves else "see `bhr6p params`")
            raise ConfigError(f"{key}: unknown parameter ({hint})")
        default = leaves[leaf]
        size = int(default.size)
        if index is not None and (default.ndim == 0 or index >= size):
            raise ConfigError(f"{key}: index out of range ({leaf} has {'no elements' if default.ndim == 0 else size})")
        elements = [index] if index is not None else (list(range(size)) if default.ndim else [None])
        used = taken.setdefault(leaf, {})
        clash = next((used[e] for e in elements if e in used), None)
        if clash is not None:
            raise ConfigError(f"{key}: overlaps parameters.{clash}")
        used.update({e: str(name) for e in elements})
        lo_all, hi_all, scale_default = BOUNDS[leaf]
        lo_all = np.broadcast_to(np.asarray(lo_all, np.float64), default.shape)
        hi_all = np.broadcast_to(np.asarray(hi_all, np.float64), default.shape)

        def bounds_of(e):
            return (float(lo_all[e]), float(hi_all[e])) if e is not None else (float(lo_all), float(hi_all))

        if isinstance(item, (list, tuple)):
            axes.append(_list_axis(key, str(name), leaf, index, default, item, bounds_of))
            continue
        if item is None:
            item = {}
        if not isinstance(item, Mapping):
            raise ConfigError(f"{key}: expected {{low, high, scale}} or a list of values, got {item!r}")
        for k in item:
            if k not in RANGE_KEYS:
                raise ConfigError(f"unknown key '{key}.{k}' (known: {', '.join(RANGE_KEYS)})")
        scale = item.get("scale", scale_default)
        if scale not in SCALES:
            raise ConfigError(f"{key}.scale: expected log or linear, got {scale!r}")
        levels = item.get("levels")
        if levels is not None:
            levels = _integer(levels, f"{key}.levels", 1, 100_000)
            if method != "grid":
                raise ConfigError(f"{key}.levels: only for method grid")
        elif method == "grid":
            raise ConfigError(f"{key}: method grid needs a list of values or levels: N")
        vector = default.ndim > 0 and index is None
        for e in elements:
            col = f"{leaf}[{e}]" if vector else str(name)
            b_lo, b_hi = bounds_of(e)
            lo = _bound(item, "low", b_lo, e if vector else None, size, key)
            hi = _bound(item, "high", b_hi, e if vector else None, size, key)
            where = f"{key}[{e}]" if vector else key
            if lo > hi:
                raise ConfigError(f"{where}.low: reversed bounds (low {_g(lo)} > high {_g(hi)})")
            for which, v in (("low", lo), ("high", hi)):
                if not b_lo <= v <= b_hi:
                    raise ConfigError(f"{where}.{which}: {_g(v)} is outside the bounds [{_g(b_lo)}, {_g(b_hi)}]")
            if scale == "log" and lo <= 0.0:
                raise ConfigError(f"{where}.low: scale log needs low > 0, got {_g(lo)}")
            axes.append(Axis(col, leaf, e, 1, lo, hi, scale, levels))
    return axes


def _bound(item: Mapping, which: str, default: float, element: int | None, size: int, key: str) -> float:
    if which not in item:
        return default
    v = item[which]
    if isinstance(v, (list, tuple)):
        if element is None or len(v) != size:
            raise ConfigError(f"{key}.{which}: expected {'one number' if element is None else f'{size} numbers'}, got {v!r}")
        v = v[element]
    return _number(v, f"{key}.{which}")


def _list_axis(key, name, leaf, index, default, item, bounds_of) -> Axis:
    if not item:
        raise ConfigError(f"{key}: the list of values is empty")
    vector = default.ndim > 0 and index is None
    values = []
    for i, v in enumerate(item):
        if vector:
            if not isinstance(v, (list, tuple)) or len(v) != default.size:
                raise ConfigError(f"{key}[{i}]: expected a list of {default.size} numbers, got {v!r}")
            vec = tuple(_number(x, f"{key}[{i}]") for x in v)
            for e, x in enumerate(vec):
                b_lo, b_hi = bounds_of(e)
                if not b_lo <= x <= b_hi:
                    raise ConfigError(f"{key}[{i}]: {_g(x)} is outside the bounds [{_g(b_lo)}, {_g(b_hi)}] of element {e}")
            values.append(vec)
        else:
            x = _number(v, f"{key}[{i}]")
            b_lo, b_hi = bounds_of(index) if default.ndim else bounds_of(None)
            if not b_lo <= x <= b_hi:
                raise ConfigError(f"{key}[{i}]: {_g(x)} is outside the bounds [{_g(b_lo)}, {_g(b_hi)}]")
            values.append(x)
    return Axis(name, leaf, index, int(default.size) if vector else 1, values=tuple(values))


def parse(data: Mapping[str, Any], name: str = "sweep", out: str | Path | None = None,
          base: str | Path | None = None, randomize: str | None = None) -> Sweep:
    """Validate a loaded sweep file.  ``name`` names the default ``out`` folder; ``out`` overrides it.
    ``base`` is the file's folder: a terrain file it names is taken from there.

    Raises:
      ConfigError: one line naming the key, for an unknown key or parameter name (with the
        closest names), reversed bounds, bounds outside BOUNDS, an unknown method, a bad value.
    """
    from bhr6p_jax import terrain as terrain_lib
    from bhr6p_jax.control.registry import NAMES as CONTROLLERS
    from bhr6p_jax.sim import runner

    if not isinstance(data, Mapping):
        raise ConfigError("sweep: expected a mapping at the top level")
    for key in data:
        if key not in KEYS:
            close = difflib.get_close_matches(str(key), KEYS, n=1)
            hint = f"did you mean {close[0]}? " if close else ""
            raise ConfigError(f"unknown key '{key}' ({hint}known: {', '.join(KEYS)})")
    method = data.get("method", "random")
    if method not in METHODS:
        raise ConfigError(f"method: unknown method {method!r} (known: {', '.join(METHODS)})")
    controller = data.get("controller", "hierarchical")
    if controller not in CONTROLLERS:
        raise ConfigError(f"controller: unknown controller {controller!r} (known: {', '.join(CONTROLLERS)})")
    if "parameters" not in data:
        raise ConfigError("parameters: missing (a mapping of dotted parameter names to ranges or value lists)")
    axes = _parse_axes(data["parameters"], tunable_leaves(controller), method, controller)
    if method == "grid":
        if "candidates" in data:
            raise ConfigError("candidates: not used with method grid (its size is the product of the axes)")
        candidates = math.prod(len(a.grid()) for a in axes)
        if candidates > 10_000_000:
            raise ConfigError(f"parameters: the grid has {candidates} candidates (at most 10000000)")
    else:
        candidates = _integer(data.get("candidates", 16), "candidates", 1, 10_000_000)
    worlds = _integer(data.get("worlds", 4), "worlds", 1, 1_000_000)
    seconds = _number(data.get("seconds", 3.0), "seconds")
    if not 0.0 < seconds <= 600.0:
        raise ConfigError(f"seconds: {_g(seconds)} is outside (0, 600]")
    seed = _integer(data.get("seed", 0), "seed", 0, 2**31 - 1)
    terrain = data.get("terrain", "flat")
    if not isinstance(terrain, str):
        raise ConfigError(f"terrain: expected a name or a file, got {terrain!r}")
    terrain = terrain_lib.resolve(terrain, base)
    try:
        runner.terrain_spec(terrain)
    except ConfigError as err:
        msg = str(err)
        raise ConfigError(msg if msg.startswith("terrain") else f"terrain: {msg}") from None
    speed = _number(data.get("speed_kmh", 4.09), "speed_kmh")
    objective = _parse_objective(data.get("objective") or {})
    chunk = _integer(data.get("chunk_worlds", 8), "chunk_worlds", 1, 1_000_000)
    out_dir = out if out is not None else data.get("out", f"results/sweep/{name}")
    if not isinstance(out_dir, (str, Path)):
        raise ConfigError(f"out: expected a folder, got {out_dir!r}")
    from bhr6p_jax.sim import randomize as randomize_lib

    rz = randomize_lib.setting(randomize, None, "--randomize") if randomize is not None else \
        randomize_lib.setting(data.get("randomize"), base)
    sweep = Sweep(tuple(axes), method, candidates, worlds, seconds, seed, terrain, speed, controller,
                  objective, chunk, str(out_dir), rz)
    try:
        sweep.run_config()
    except ConfigError as err:  # the gait's own checks, e.g. the speed's range
        msg = str(err)
        raise ConfigError(msg.replace("gait.speed_kmh", "speed_kmh") if "speed_kmh" in msg else msg) from None
    return sweep


def _parse_objective(obj) -> Objective:
    if not isinstance(obj, Mapping):
        raise ConfigError(f"objective: expected a mapping, got {obj!r}")
    names = [f.name for f in dataclasses.fields(Objective)]
    kw = {}
    for k, v in obj.items():
        if k not in names:
            raise ConfigError(f"unknown key 'objective.{k}' (known: {', '.join(names)})")
        if k == "max_fall_rate" and v is None:
            kw[k] = None
            continue
        kw[k] = _number(v, f"objective.{k}")
        if kw[k] < 0.0 or (k == "max_fall_rate" and kw[k] > 1.0):
            raise ConfigError(f"objective.{k}: {_g(kw[k])} is outside [0, {'1' if k == 'max_fall_rate' else 'inf'})")
    return Objective(**kw)


def load(path: str | Path, out: str | Path | None = None, randomize: str | None = None) -> Sweep:
    """Read and validate a sweep file (``randomize``, as ``--randomize``, overrides its own)."""
    from bhr6p_jax import config as config_lib

    p = Path(path)
    return parse(config_lib.load_yaml(p, "sweep file"), name=p.stem, out=out, base=p.parent, randomize=randomize)


# -- candidates ------------------------------------------------------------------------------


def _unit_points(method: str, n: int, d: int, seed: int) -> np.ndarray:
    if method == "random":
        return np.random.default_rng(seed).random((n, d))
    try:
        from scipy.stats import qmc
    except ImportError:
        raise ConfigError(f"method: {method} needs scipy (pip install scipy)") from None
    cls = qmc.Sobol if method == "sobol" else qmc.LatinHypercube
    try:
        engine = cls(d, scramble=True, rng=np.random.default_rng(seed))
    except TypeError:  # scipy < 1.15
        engine = cls(d, scramble=True, seed=np.random.default_rng(seed))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Sobol: n not a power of two
        return engine.random(n)


def candidates(sweep: Sweep) -> list[dict[str, np.ndarray]]:
    """Each candidate's swept leaves ``{leaf: full value (float64)}``, deterministic in the seed.

    Leaves swept element by element start from the controller's default; fuzzy breakpoint
    vectors are sorted.
    """
    if sweep.method == "grid":
        draws = list(itertools.product(*(a.grid() for a in sweep.axes)))
    else:
        u = _unit_points(sweep.method, sweep.candidates, len(sweep.axes), sweep.seed)
        draws = [tuple(a.draw(float(x)) for a, x in zip(sweep.axes, row)) for row in u]
    defaults = tunable_leaves(sweep.controller)
    out = []
    for values in draws:
        leaves: dict[str, np.ndarray] = {}
        for a, v in zip(sweep.axes, values):
            leaf = leaves.setdefault(a.leaf, defaults[a.leaf].copy())
            if a.index is None:
                leaf[...] = np.asarray(v, np.float64)
            else:
                leaf[a.index] = v
        for name, leaf in leaves.items():
            if name.startswith(SORTED_PREFIX) and leaf.ndim:
                leaf.sort()
        out.append(leaves)
    return out


def _column_values(sweep: Sweep, leaves: Mapping[str, np.ndarray]) -> list[float]:
    vals = []
    for a in sweep.axes:
        leaf = leaves[a.leaf]
        if a.index is not None:
            vals.append(float(leaf[a.index]))
        else:
            vals.extend(float(x) for x in np.ravel(leaf))
    return vals


# -- metrics ---------------------------------------------------------------------------------


def _fmt(x) -> str:
    if isinstance(x, (bool, np.bool_)):
        return "true" if x else "false"
    return repr(float(x))


def _mean_ci(x: np.ndarray) -> tuple[float, float, float]:
    if x.size == 0:
        return (math.nan, math.nan, math.nan)
    m = float(np.mean(x))
    if x.size < 2:
        return (m, math.nan, math.nan)
    half = Z_95 * float(np.std(x, ddof=1)) / math.sqrt(x.size)
    return (m, m - half, m + half)


def candidate_metrics(metrics: Mapping[str, np.ndarray], objective: Objective) -> dict[str, Any]:
    """The table's metric columns for one candidate from its per-world metrics."""
    from bhr6p_jax.reproduce import wilson_interval
    from bhr6p_jax.sim.runner import weight_n

    diverged = np.asarray(metrics["diverged"], bool)
    ok = ~diverged
    fallen = np.asarray(metrics["fallen"], bool) & ok
    n = int(diverged.size)
    k_fall, k_div = int(fallen.sum()), int(diverged.sum())
    out: dict[str, Any] = {}
    out["fall_rate"] = k_fall / n
    out["fall_rate_lo"], out["fall_rate_hi"] = wilson_interval(k_fall, n)
    out["diverged"] = k_div / n
    out["diverged_lo"], out["diverged_hi"] = wilson_interval(k_div, n)
    impact = np.asarray(metrics["impact_peak_n"], np.float64)[ok]
    p95 = float(np.percentile(impact, 95)) if impact.size else math.nan
    out["impact_peak_n_p95"] = p95
    out["impact_peak_bw_p95"] = p95 / weight_n()
    for m in MEAN_METRICS:
        x = np.asarray(metrics[m], np.float64)[ok]
        out[f"{m}_mean"], out[f"{m}_mean_lo"], out[f"{m}_mean_hi"] = _mean_ci(x)
    failed = (k_fall + k_div) / n
    score = objective.impact_p95_weight * out["impact_peak_bw_p95"] + objective.fall_rate_weight * failed
    out["score"] = score if math.isfinite(score) else math.inf
    out["feasible"] = objective.max_fall_rate is None or failed <= objective.max_fall_rate
    return out


def rank(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Feasible candidates first, then by score, then by id."""
    return sorted(rows, key=lambda r: (not r["feasible"], r["score"], r["candidate"]))


# -- results files ---------------------------------------------------------------------------


def header(sweep: Sweep) -> list[str]:
    return ["candidate", *sweep.columns, *METRIC_COLUMNS]


def _write_table(path: Path, head: list[str], lines: Mapping[int, str]):
    text = ",".join(head) + "\n" + "".join(lines[k] + "\n" for k in sorted(lines))
    atomic_write(path, text.encode())


def _parse_row(head: list[str], line: str) -> dict[str, Any]:
    row: dict[str, Any] = {}
    for k, v in zip(head, line.split(",")):
        if k == "candidate":
            row[k] = int(v)
        elif k == "feasible":
            row[k] = v == "true"
        else:
            row[k] = float(v)
    return row


def _diff_key(a, b, prefix="") -> str | None:
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        for k in list(a) + [k for k in b if k not in a]:
            if k not in a or k not in b:
                return f"{prefix}{k}"
            d = _diff_key(a[k], b[k], f"{prefix}{k}.")
            if d is not None:
                return d
        return None
    return None if a == b else (prefix[:-1] or "sweep")


def _existing_rows(sweep: Sweep, out: Path, resume: bool, overwrite: bool, expected: list[str],
                   needs_results: bool = False) -> dict[int, str]:
    import yaml

    table, saved = out / RESULTS_CSV, out / "sweep.yaml"
    if resume and needs_results and not table.is_file():
        # A resume that silently started over would hide a mistyped folder and cost a whole sweep.
        raise ConfigError(f"--resume: {table} does not exist, so there is nothing to resume (drop --resume to start)")
    if not resume:
        if table.exists() and not overwrite:
            raise ConfigError(f"out: {table} exists (pass --resume to continue or --overwrite to start over)")
        return {}
    if not saved.is_file():
        if table.exists():
            raise ConfigError(f"--resume: {saved} is missing, so {table} cannot be checked")
        return {}
    try:
        old = yaml.safe_load(saved.read_text()) or {}
    except yaml.YAMLError:
        raise ConfigError(f"--resume: {saved} is not valid YAML") from None
    new = yaml.safe_load(yaml.safe_dump(sweep.resolved(), sort_keys=False))
    old.pop("out", None)
    new.pop("out", None)
    key = _diff_key(new, old)
    if key is not None:
        raise ConfigError(f"--resume: the sweep differs from {saved} (at '{key}'); pass --overwrite to start over")
    if not table.exists():
        return {}
    lines = table.read_text().splitlines()
    head = header(sweep)
    if not lines or lines[0] != ",".join(head):
        raise ConfigError(f"--resume: {table} does not have this sweep's columns")
    rows = {}
    for line in lines[1:]:
        if not line:
            continue
        fields = line.split(",")
        if len(fields) != len(head):
            raise ConfigError(f"--resume: {table} has a malformed row: {line[:60]!r}")
        cid = int(fields[0])
        if not 0 <= cid < len(expected) or ",".join(fields[1:1 + len(sweep.columns)]) != expected[cid]:
            raise ConfigError(f"--resume: candidate {fields[0]} in {table} is not this sweep's")
        rows[cid] = line
    return rows


def versions() -> dict[str, str | None]:
    from importlib import metadata

    import bhr6p_jax

    out: dict[str, str | None] = {"bhr6p_jax": bhr6p_jax.__version__}
    for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "scipy"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    out["python"] = sys.version.split()[0]
    return out


def controller_section(leaves: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The ``controller`` section of a config file: each leaf as plain numbers, clipped to BOUNDS."""
    from bhr6p_jax.control.params import BOUNDS

    ctrl = {}
    for name, value in leaves.items():
        lo, hi, _ = BOUNDS[name]
        v = np.clip(np.asarray(value, np.float64), np.asarray(lo, np.float64), np.asarray(hi, np.float64))
        ctrl[name] = v.tolist()
    return ctrl


def best_config(sweep: Sweep, leaves: Mapping[str, np.ndarray]) -> dict:
    """A config file (run, gait, controller) that replays the candidate on the sweep's worlds."""
    return {
        "run": {
            "controller": sweep.controller,
            "terrain": sweep.terrain,
            "batch": sweep.worlds,
            "seconds": sweep.seconds,
            "seed": sweep.seed,
        },
        "gait": {"speed_kmh": sweep.speed_kmh},
        "controller": controller_section(leaves),
        # the sweep's randomized robots too, so that the replay walks the same worlds
        **({"randomize": sweep.randomize} if sweep.randomize != "none" else {}),
    }


# -- execution -------------------------------------------------------------------------------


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


def describe(sweep: Sweep) -> dict:
    """The sweep's shape and a rough memory estimate per chunk and device, without compiling."""
    import jax
    from mujoco import mjx

    from bhr6p_jax.sim import runner, sharding

    cfg = sweep.run_config()
    mj_model = runner.terrain_model(runner.terrain_spec(sweep.terrain))
    m = mjx.put_model(mj_model)
    state_b = sum(math.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(jax.eval_shape(mjx.make_data, m)))
    steps = int(round(sweep.seconds / cfg.gait.control_dt_s))
    model_b = sum(getattr(x, "nbytes", 0) for x in jax.tree.leaves(m))
    mesh = sharding.local_mesh()
    chunk = sharding.padded(sweep.chunk_worlds, mesh.size)
    n_chunks = -(-sweep.candidates * sweep.worlds // chunk)
    fixed_b = model_b + steps * 64 * 4
    memory_b = chunk // mesh.size * STATE_COPIES * state_b + fixed_b
    budget_b = sharding.memory_budget_bytes(mesh)
    total = sweep.candidates * sweep.worlds
    return {
        "candidates": sweep.candidates,
        "worlds": sweep.worlds,
        "rollouts": total,
        "seconds": sweep.seconds,
        "control_steps": steps,
        "chunk_shape": [chunk, steps],
        "chunks": n_chunks,
        "padded_worlds": n_chunks * chunk - total,
        "devices": mesh.size,
        "memory_estimate_bytes": int(memory_b),
        "memory_budget_bytes": budget_b,
        "largest_chunk_worlds": sharding.largest_batch(STATE_COPIES * state_b, fixed_b, budget_b, mesh.size),
        "method": sweep.method,
        "parameters": sweep.columns,
        "out": sweep.out,
    }


def format_description(d: dict) -> str:
    mib = d["memory_estimate_bytes"] / 2**20
    return "\n".join([
        f"candidates      {d['candidates']} ({d['method']}) x {d['worlds']} worlds = {d['rollouts']} rollouts "
        f"of {d['seconds']:g} s",
        f"parameters      {', '.join(d['parameters'])}",
        f"chunk shape     {d['chunk_shape'][0]} worlds x {d['chunk_shape'][1]} control steps"
        + (f" over {d['devices']} devices" if d["devices"] > 1 else ""),
        f"chunks          {d['chunks']} ({d['padded_worlds']} padded worlds in the last)",
        f"memory (rough)  {mib:.1f} MiB per chunk and device; a budget of "
        f"{d['memory_budget_bytes'] / 2**20:.0f} MiB per device holds about {d['largest_chunk_worlds']} worlds",
        f"out             {d['out']}",
    ])


class _Progress:
    """``done/total`` worlds with an ETA on stderr: one refreshed line on a terminal, else a line per chunk."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled = total, enabled
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()

    def update(self, done: int, finished: int, n_candidates: int):
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / done * (self.total - done) if done else math.nan
        eta_s = "-" if not math.isfinite(eta) else time.strftime("%H:%M:%S", time.gmtime(eta))
        line = (f"sweep: {done}/{self.total} worlds, {finished}/{n_candidates} candidates, "
                f"{elapsed:.1f} s, ETA {eta_s}")
        if self.tty:
            sys.stderr.write("\r" + line + ("\n" if done >= self.total else ""))
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()


_COMPILED: dict = {}


def _compiled(key, fn, args, show: bool, label: str):
    from bhr6p_jax import progress

    if key not in _COMPILED:
        with progress.compiling(label, show):
            _COMPILED[key] = fn.lower(*args).compile()
    return _COMPILED[key]


def program_key(cfg, worlds: int, mesh):
    """What a compiled rollout of ``worlds`` worlds depends on (the worlds themselves do not)."""
    from bhr6p_jax.sim import runner

    spec = runner.terrain_spec(cfg.run.terrain)
    return (spec, cfg.run.controller, float(cfg.run.seconds), cfg.gait, cfg.engine, runner.randomize_config(cfg),
            worlds, mesh)


def compiled_rollout(cfg, show: bool, label: str):
    """``(program, args, axes, mesh)``: ``cfg``'s worlds, padded to the local devices, and the
    program compiled for them, shared with sweep chunks of that many worlds.

    ``args`` are not placed; pass them through :func:`bhr6p_jax.sim.sharding.place`.
    """
    from bhr6p_jax.sim import runner, sharding

    mesh = sharding.local_mesh()
    fn, base_args, _, axes = runner.prepare_sharded(cfg, info=False, mesh=mesh)
    n = cfg.run.batch
    size = sharding.padded(n, mesh.size)
    args = sharding.select(base_args, axes, sharding.padded_index(n, size))
    program = _compiled(program_key(cfg, size, mesh), fn, sharding.place(args, axes, mesh), show, label)
    return program, args, axes, mesh


def _chunk_args(base_args, batched: tuple[str, ...], cands: list[dict[str, np.ndarray]], cand_idx, world_idx):
    """The rollout's arguments for one chunk: worlds ``world_idx`` with candidates ``cand_idx``."""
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


@dataclass
class SweepResult:
    candidates: int
    completed: int
    table: Path
    rows: list[dict[str, Any]]  # ranked
    best: dict[str, Any] | None  # {"candidate", "parameters", "metrics"}
    best_config: Path | None
    wall_s: float
    compile_s: float = 0.0
    simulated_worlds: int = 0
    columns: list[str] = field(default_factory=list)


def run(sweep: Sweep, resume: bool = False, overwrite: bool = False, show_progress: bool = True,
        chunk_delay_s: float = 0.0, cluster=None, resume_needs_results: bool = False) -> SweepResult:
    """Run (or finish, with ``resume``) the sweep; write the results folder; return the ranking.

    Chunks hold ``chunk_worlds`` rounded up to a multiple of the local device count and are
    split over the local devices.  ``cluster`` (:mod:`bhr6p_jax.tune.distributed`) shares
    the chunks among processes; only its writer (process 0) writes files.
    ``chunk_delay_s`` waits after each chunk's rows are written (to test interruption).
    ``resume_needs_results`` refuses a ``resume`` of a folder without a results table (the
    command line's ``--resume``; a library caller may resume whatever is there).
    """
    import jax
    import yaml

    from bhr6p_jax.sim import runner, sharding
    from bhr6p_jax.tune import distributed

    t0 = time.perf_counter()
    cluster = distributed.LOCAL if cluster is None else cluster
    show_progress = show_progress and cluster.writer
    mesh = sharding.local_mesh()
    chunk_worlds = sharding.padded(sweep.chunk_worlds, mesh.size)
    resolved = {k: v for k, v in sweep.resolved().items() if k != "out"}
    cluster.check_same("sweep", json.dumps(resolved, sort_keys=True))
    cluster.check_same("number of local devices", str(mesh.size))
    out = Path(sweep.out)
    cands = candidates(sweep)
    col_strings = [",".join(_fmt(v) for v in _column_values(sweep, c)) for c in cands]
    lines = dict(cluster.agree(lambda: sorted(_existing_rows(sweep, out, resume, overwrite, col_strings,
                                                             resume_needs_results).items())))
    head = header(sweep)
    table = out / RESULTS_CSV
    if cluster.writer:
        out.mkdir(parents=True, exist_ok=True)
        for stale in out.glob(f".{RESULTS_CSV}.*"):
            stale.unlink()
        atomic_write(out / "sweep.yaml", yaml.safe_dump(sweep.resolved(), sort_keys=False).encode())
        atomic_write(out / "versions.json", json.dumps(versions(), indent=2).encode())
        _write_table(table, head, lines)

    layout = chunk_layout(sweep.candidates, sweep.worlds, chunk_worlds)
    todo = [c for c, (ci, _, nv) in enumerate(layout) if any(int(k) not in lines for k in ci[:nv])]
    compile_s, simulated = 0.0, 0
    if todo:
        cfg = sweep.run_config()
        fn, base_args, _, axes = runner.prepare_sharded(cfg, info=False, mesh=mesh)
        batched = runner.batched_model_fields(cfg)

        def chunk_args(c):
            return sharding.place(_chunk_args(base_args, batched, cands, *layout[c][:2]), axes, mesh)

        first = chunk_args(todo[0])
        key = program_key(cfg, chunk_worlds, mesh)
        tc = time.perf_counter()
        on = f" on {mesh.size} devices" if mesh.size > 1 else ""
        compiled = _compiled(key, fn, first, show_progress,
                             f"rollout ({chunk_worlds} worlds x {sweep.seconds:g} s{on})")
        compile_s = time.perf_counter() - tc
        empty = {k: np.zeros(v.shape, v.dtype) for k, v in compiled.out_info.metrics._asdict().items()}

        def run_chunk(c):
            res = compiled(*(first if c == todo[0] else chunk_args(c)))
            return {k: np.asarray(v) for k, v in jax.block_until_ready(res.metrics)._asdict().items()}

        slots: dict[int, dict[str, np.ndarray]] = {}
        filled: dict[int, np.ndarray] = {}
        total = sum(layout[c][2] for c in todo)
        bar = _Progress(total, show_progress)
        done = 0
        for c, metrics in cluster.chunks(todo, run_chunk, empty):
            ci, wi, nv = layout[c]
            for j in range(nv):
                cand, world = int(ci[j]), int(wi[j])
                if cand in lines:
                    continue
                store = slots.setdefault(cand, {k: np.zeros((sweep.worlds,) + v.shape[1:], v.dtype)
                                                for k, v in metrics.items()})
                for k, v in metrics.items():
                    store[k][world] = v[j]
                mask = filled.setdefault(cand, np.zeros(sweep.worlds, bool))
                mask[world] = True
            newly = [k for k, mask in filled.items() if mask.all()]
            for cand in sorted(newly):
                row = candidate_metrics(slots.pop(cand), sweep.objective)
                lines[cand] = ",".join([str(cand), col_strings[cand], *(_fmt(row[k]) for k in METRIC_COLUMNS)])
                del filled[cand]
            if cluster.writer:
                _write_table(table, head, lines)
            done += nv
            simulated += nv
            bar.update(done, len(lines), sweep.candidates)
            if chunk_delay_s > 0.0:
                time.sleep(chunk_delay_s)

    rows = rank([_parse_row(head, lines[k]) for k in sorted(lines)])
    best = best_path = None
    if rows:
        top = rows[0]
        cid = top["candidate"]
        best = {
            "candidate": cid,
            "parameters": {c: top[c] for c in sweep.columns},
            "metrics": {k: top[k] for k in METRIC_COLUMNS},
        }
        best_path = out / "best.yaml"
        note = (f"# Best of {len(rows)} candidates of this sweep: candidate {cid}, score {top['score']:.4g}; "
                f"`bhr6p rollout --config best.yaml` replays it on the sweep's worlds.\n")
        text = note + yaml.safe_dump(best_config(sweep, cands[cid]), sort_keys=False)
        if cluster.writer:
            atomic_write(best_path, text.encode())
    cluster.finish()
    return SweepResult(
        candidates=sweep.candidates,
        completed=len(rows),
        table=table,
        rows=rows,
        best=best,
        best_config=best_path,
        wall_s=time.perf_counter() - t0,
        compile_s=compile_s,
        simulated_worlds=simulated,
        columns=sweep.columns,
    )


def format_top(result: SweepResult, n: int = TOP_N) -> str:
    """The ``n`` best candidates as a text table."""
    def f(v, fmt):
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)

    # Diverged worlds neither fell nor stood: a column of their own, and failures in the score
    # (and in max_fall_rate) as falls are, so a candidate that diverged everywhere shows it.
    head = ["rank", "cand", "score", "fall rate [95 % CI]", "diverged", "impact p95", "speed", *result.columns]
    units = ["", "", "", "", "", "body wt", "km/h", *([""] * len(result.columns))]
    body = []
    for i, r in enumerate(result.rows[:n], 1):
        body.append([
            str(i),
            str(r["candidate"]),
            f(r["score"], ".4g") + ("" if r["feasible"] else " (x)"),
            f"{r['fall_rate']:.2f} [{r['fall_rate_lo']:.2f}, {r['fall_rate_hi']:.2f}]",
            f(r["diverged"], ".2f"),
            f(r["impact_peak_bw_p95"], ".3f"),
            f(r["speed_kmh_mean"], ".2f"),
            *(f(r[c], ".4g") for c in result.columns),
        ])
    widths = [max(len(x) for x in col) for col in zip(head, units, *body)]
    lines = ["  ".join(x.rjust(w) for x, w in zip(row, widths)) for row in [head, units, *body]]
    lines.append(f"{result.completed} of {result.candidates} candidates in {result.table}"
                 + ("; (x) = falls and diverged worlds above max_fall_rate"
                    if any(not r["feasible"] for r in result.rows[:n]) else ""))
    return "\n".join(lines)
