"""The search space of sweeps and tuning: its axes, their parsing, and the candidates drawn from it.

An :class:`Axis` is one swept dimension of a controller's bounded parameters
(:data:`~bhr6p_jax.control.params.BOUNDS`): a range ``{low, high, scale}`` or a list of values.
:func:`parse_axes` validates the ``parameters`` section of a sweep or tuning file (the format is
described in :mod:`bhr6p_jax.tune.sweep`); :func:`candidates` draws parameter sets from the axes
(a grid, uniform random, Sobol or Latin hypercube points, deterministic in the seed);
:func:`column_values` gives a parameter set's values in the order of the axes' table columns.
:func:`number` and :func:`integer` check one field of a file and name its key when it is bad;
:func:`format_g` writes a number into such a message.

The controllers (and with them JAX) and SciPy are imported inside the functions that need them:
reading a file should not load them before it is known to be valid.
"""
from __future__ import annotations

import difflib
import itertools
import math
import re
import warnings
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from bhr6p_jax.config import yaml11_number
from bhr6p_jax.errors import ConfigError

METHODS = ("grid", "random", "sobol", "lhs")
SCALES = ("log", "linear")
RANGE_KEYS = ("low", "high", "scale", "levels")
SORTED_PREFIX = "fuzzy."  # leaves whose elements are ordered breakpoints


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


def _levels(lo: float, hi: float, scale: str, n: int) -> np.ndarray:
    if n == 1:
        return np.array([lo])
    v = np.geomspace(lo, hi, n) if scale == "log" else np.linspace(lo, hi, n)
    return np.clip(v, lo, hi)


def number(value, key: str) -> float:
    """``value`` as a finite float (YAML 1.1's ``1e-6`` string too), or a ConfigError naming ``key``."""
    value = yaml11_number(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{key}: expected a finite number, got {value!r}")
    return float(value)


def integer(value, key: str, lo: int, hi: int) -> int:
    """``value`` as an integer in ``[lo, hi]`` (a bool is not one), or a ConfigError naming ``key``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{key}: expected an integer, got {value!r}")
    if not lo <= value <= hi:
        raise ConfigError(f"{key}: {value} is outside [{lo}, {hi}]")
    return value


def format_g(x: float) -> str:
    """A number as error messages write it: short (``%g``), so that a message stays one line."""
    return f"{x:g}"


_NAME = re.compile(r"^([A-Za-z0-9_.]+?)(?:\[(\d+)\])?$")


def tunable_leaves(controller: str) -> dict[str, np.ndarray]:
    """``{dotted name: default value}`` of the controller's leaves that have BOUNDS."""
    from bhr6p_jax.control import params as params_lib
    from bhr6p_jax.control import registry

    _, params, _ = registry.make(controller)
    leaves = params_lib.flatten_dotted(params)
    return {k: np.asarray(v, np.float64) for k, v in leaves.items() if k in params_lib.BOUNDS}


def parse_axes(spec, leaves: Mapping[str, np.ndarray], method: str, controller: str) -> list[Axis]:
    """The axes of a file's ``parameters`` section: ``leaves`` are the controller's tunable leaves
    (:func:`tunable_leaves`), ``method`` the sweep's (``grid`` needs lists or ``levels``).

    Raises:
      ConfigError: one line naming the key, for an unknown parameter (with the closest names),
        overlapping entries, reversed bounds or bounds outside BOUNDS, a bad value.
    """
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
        if leaf.startswith("stabilizer.") and controller != "hierarchical":
            # ``paper`` shares the hierarchy's parameters but runs no stabilizer: such an axis
            # would sweep nothing
            raise ConfigError(f"{key}: the stabilizer's gains act only with controller hierarchical")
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
            levels = integer(levels, f"{key}.levels", 1, 100_000)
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
                raise ConfigError(f"{where}.low: reversed bounds (low {format_g(lo)} > high {format_g(hi)})")
            for which, v in (("low", lo), ("high", hi)):
                if not b_lo <= v <= b_hi:
                    raise ConfigError(f"{where}.{which}: {format_g(v)} is outside the bounds [{format_g(b_lo)}, {format_g(b_hi)}]")
            if scale == "log" and lo <= 0.0:
                raise ConfigError(f"{where}.low: scale log needs low > 0, got {format_g(lo)}")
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
    return number(v, f"{key}.{which}")


def _list_axis(key, name, leaf, index, default, item, bounds_of) -> Axis:
    if not item:
        raise ConfigError(f"{key}: the list of values is empty")
    vector = default.ndim > 0 and index is None
    values = []
    for i, v in enumerate(item):
        if vector:
            if not isinstance(v, (list, tuple)) or len(v) != default.size:
                raise ConfigError(f"{key}[{i}]: expected a list of {default.size} numbers, got {v!r}")
            vec = tuple(number(x, f"{key}[{i}]") for x in v)
            for e, x in enumerate(vec):
                b_lo, b_hi = bounds_of(e)
                if not b_lo <= x <= b_hi:
                    raise ConfigError(f"{key}[{i}]: {format_g(x)} is outside the bounds [{format_g(b_lo)}, {format_g(b_hi)}] of element {e}")
            values.append(vec)
        else:
            x = number(v, f"{key}[{i}]")
            b_lo, b_hi = bounds_of(index) if default.ndim else bounds_of(None)
            if not b_lo <= x <= b_hi:
                raise ConfigError(f"{key}[{i}]: {format_g(x)} is outside the bounds [{format_g(b_lo)}, {format_g(b_hi)}]")
            values.append(x)
    return Axis(name, leaf, index, int(default.size) if vector else 1, values=tuple(values))


def unit_points(method: str, n: int, d: int, seed: int) -> np.ndarray:
    """``n`` points of ``[0, 1)^d`` for a non-grid ``method``, deterministic in ``seed``."""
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


def candidates(axes: tuple[Axis, ...], method: str, n: int, seed: int, controller: str) -> list[dict[str, np.ndarray]]:
    """Each candidate's swept leaves ``{leaf: full value (float64)}``, deterministic in the seed.

    ``n`` candidates are drawn with ``method`` (for ``grid``, the whole product of the axes).

    Leaves swept element by element start from the controller's default; fuzzy breakpoint
    vectors are sorted.
    """
    if method == "grid":
        draws = list(itertools.product(*(a.grid() for a in axes)))
    else:
        u = unit_points(method, n, len(axes), seed)
        draws = [tuple(a.draw(float(x)) for a, x in zip(axes, row)) for row in u]
    defaults = tunable_leaves(controller)
    out = []
    for values in draws:
        leaves: dict[str, np.ndarray] = {}
        for a, v in zip(axes, values):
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


def column_values(axes: tuple[Axis, ...], leaves: Mapping[str, np.ndarray]) -> list[float]:
    """A parameter set's values in the order of the axes' columns (a whole vector leaf: each element)."""
    vals = []
    for a in axes:
        leaf = leaves[a.leaf]
        if a.index is not None:
            vals.append(float(leaf[a.index]))
        else:
            vals.extend(float(x) for x in np.ravel(leaf))
    return vals


def terrain_field(value, base) -> str:
    """A sweep or tuning file's ``terrain``: a name or a file (relative to the file's folder
    ``base``), resolved and checked now, so that a bad one is one line before anything runs."""
    from bhr6p_jax import terrain as terrain_lib
    from bhr6p_jax.sim import runner  # the simulator, only when a file is read

    if not isinstance(value, str):
        raise ConfigError(f"terrain: expected a name or a file, got {value!r}")
    terrain = terrain_lib.resolve(value, base)
    try:
        runner.terrain_spec(terrain)
    except ConfigError as err:
        msg = str(err)
        raise ConfigError(msg if msg.startswith("terrain") else f"terrain: {msg}") from None
    return terrain


def config_sections(data: Mapping) -> dict[str, dict]:
    """The ``gait`` and ``engine`` sections of a sweep or tuning file, as in a rollout config
    (nested mappings, validated where the rollout config is built), ``{}`` where absent.

    The speed has its own top-level key (``speed_kmh``), so ``gait.speed_kmh`` is refused rather
    than left to one of the two to win.
    """
    out = {}
    for key in ("gait", "engine"):
        raw = data.get(key)
        if raw is None:
            raw = {}
        if not isinstance(raw, Mapping):
            raise ConfigError(f"{key}: expected a mapping of {key} settings, got {raw!r}")
        out[key] = dict(raw)
    if "speed_kmh" in out["gait"]:
        raise ConfigError("gait.speed_kmh: give the speed as the top-level speed_kmh")
    return out
