"""Terrain specifications: plain data validated into a frozen, hashable :class:`TerrainSpec`.

A spec is a mapping with a ``kind`` and that kind's fields, e.g.::

    {kind: stairs, height_m: [0.02, 0.05], start_x_m: [0.8, 1.2], steps: 1}

Fields typed :class:`Range` are drawn uniformly per world: write a number for a fixed value or
``[lo, hi]`` for a range.  Fields typed ``int``, ``float``, ``str``, ``bool`` or a tuple are static:
they fix the compiled structure (counts, heightfield resolution) or the sampling rule, and are the
same for every world.  Any problem raises :class:`TerrainSpecError`, one line naming the key.
"""
from __future__ import annotations

import dataclasses
import math
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from bhr6p_jax.errors import ConfigError

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs" / "terrain"
"""Where named terrain configs live: ``configs/terrain/NAME.yaml`` in the repository."""

MAX_CREASE_SKEW_DEG = 60.0
"""Largest angle between a slope's entry crease and the y axis (see :mod:`bhr6p_jax.terrain.course`)."""

MAX_HFIELD_POINTS = 250_000
"""Largest heightfield (rows x columns) one world may carry; the batch holds one per world."""


class TerrainSpecError(ConfigError):
    """A bad terrain spec; the message is one line naming the key."""


@dataclass(frozen=True)
class Range:
    """A number drawn uniformly in ``[lo, hi]`` per world (``lo == hi``: a fixed value)."""

    lo: float
    hi: float

    @property
    def fixed(self) -> bool:
        return self.lo == self.hi

    @property
    def max_abs(self) -> float:
        return max(abs(self.lo), abs(self.hi))

    @property
    def min_abs(self) -> float:
        """Smallest magnitude in the range (0 if it contains 0)."""
        if self.lo <= 0.0 <= self.hi:
            return 0.0
        return min(abs(self.lo), abs(self.hi))


def drawn(default, lo, hi, doc):
    """A field drawn per world: ``default`` is a number or a (lo, hi) pair; bounds are inclusive."""
    lo_d, hi_d = default if isinstance(default, tuple) else (default, default)
    return field(default=Range(float(lo_d), float(hi_d)), metadata={"bounds": (lo, hi), "doc": doc})


def static(default, lo=None, hi=None, doc="", **extra):
    """A static field (the same for every world); bounds are inclusive, None is unbounded."""
    return field(default=default, metadata={"bounds": (lo, hi), "doc": doc, **extra})


@dataclass(frozen=True)
class FlatParams:
    """The robot's own floor plane, nothing added."""


@dataclass(frozen=True)
class StairsParams:
    """Steps across the course at ``start_x_m`` (edges perpendicular to +x).

    ``profile: up_down``: ``steps`` steps up, each ``height_m`` high and ``tread_m`` deep (the last
    one is the top landing, ``length_m`` long), then the same steps down to level 0, which goes on.
    ``profile: up``: ``steps`` steps up and the top level goes on (``length_m`` does not apply).
    A negative ``height_m`` makes steps down (a pit for ``up_down``).
    """

    height_m: Range = drawn(0.04, -0.25, 0.25, "rise of each step")
    start_x_m: Range = drawn(1.0, 0.5, 50.0, "x of the first step edge")
    length_m: Range = drawn(1.5, 0.05, 50.0, "length of the top landing (up_down only)")
    tread_m: Range = drawn(0.3, 0.05, 5.0, "depth of each intermediate step (steps > 1)")
    steps: int = static(1, 1, 10, "number of steps up")
    profile: str = static("up_down", doc="up_down or up", choices=("up_down", "up"))


@dataclass(frozen=True)
class SlopeParams:
    """A ramp plate entered along a crease: flat approach, plate, flat plateau (see ``course``).

    ``alpha_deg`` is the pitch: along +x the plate rises by tan(alpha) per metre (negative:
    downhill).  ``beta_deg`` is the roll: along +y it rises by tan(beta) per metre.  The plate meets
    the approach (level 0) and the plateau along level lines of the plate, so there is no lip; with
    a roll these creases are skewed from the y axis by atan(tan(beta) / tan(alpha)).
    """

    alpha_deg: Range = drawn(5.0, -15.0, 15.0, "pitch of the plate (rise along +x)")
    beta_deg: Range = drawn(0.0, -15.0, 15.0, "roll of the plate (rise along +y)")
    start_x_m: Range = drawn(1.0, 0.5, 50.0, "x where the entry crease crosses y = 0")
    length_m: Range = drawn(8.0, 0.2, 50.0, "plate length along x at y = 0; a plateau follows")


@dataclass(frozen=True)
class RoughParams:
    """A heightfield of random plane waves, flat (height 0) up to ``start_x_m``.

    The roughness ramps in over one wavelength after ``start_x_m``; its peak |height| over the
    heightfield is exactly ``amplitude_m``.
    """

    amplitude_m: Range = drawn((0.01, 0.02), 0.0, 0.15, "peak |height|")
    wavelength_m: Range = drawn((0.4, 0.8), 0.05, 20.0, "wavelength of the plane waves")
    start_x_m: Range = drawn(1.0, 0.5, 50.0, "x where the roughness starts to ramp in")
    resolution_m: float = static(0.05, 0.005, 1.0, "grid spacing of the heightfield")
    length_m: float = static(14.0, 1.0, 200.0, "extent along x, from x = -1 m")
    width_m: float = static(2.0, 0.5, 20.0, "extent along y, centred on y = 0")
    waves: int = static(8, 1, 64, "number of plane waves summed")


@dataclass(frozen=True)
class MixedParams:
    """A course of ``segments`` random segments, like the paper's Table II (h, alpha, beta).

    Each segment is a stair (rise ``+-[h_min_m, h_max_m]``) with probability ``stair_fraction``,
    else a slope plate (pitch ``+-[alpha_min_deg, alpha_max_deg]``, ``slope_length_m`` long along x),
    followed by a flat stretch ``flat_length_m`` long.  All edges and creases of one world are
    parallel, skewed from the y axis by a per-world angle phi with
    ``|tan phi| <= tan(beta_max_deg) / tan(alpha_max_deg)``; a plate's roll is
    ``atan(tan(alpha) tan(phi))``, so ``|beta| <= beta_max_deg``.
    """

    segments: int = static(6, 1, 32, "number of segments")
    h_min_m: float = static(0.02, 0.0, 0.25, "smallest stair rise")
    h_max_m: float = static(0.04, 0.0, 0.25, "largest stair rise")
    alpha_min_deg: float = static(2.5, 0.0, 15.0, "smallest |pitch| of a slope")
    alpha_max_deg: float = static(5.0, 0.0, 15.0, "largest |pitch| of a slope")
    beta_max_deg: float = static(2.0, 0.0, 15.0, "largest |roll| of a slope")
    stair_fraction: float = static(0.5, 0.0, 1.0, "probability that a segment is a stair")
    start_x_m: Range = drawn((0.8, 1.2), 0.5, 50.0, "x of the first segment")
    slope_length_m: Range = drawn((0.8, 1.5), 0.1, 20.0, "slope plate length along x")
    flat_length_m: Range = drawn((1.0, 1.6), 0.1, 20.0, "flat stretch after each segment")


@dataclass(frozen=True)
class PlatformParams:
    """A square plate (a mocap body) the robot stands on, rotating about a horizontal axis.

    The axis lies in the plate's top surface (z = 0) through ``(pivot_x_m, 0)``.  After
    ``delay_s`` the tilt angle moves at ``rate_deg_s`` in the direction ``directions[k]`` (+1, -1 or
    0 to hold) during segment k, each ``segment_s`` long; the last direction is held to the end;
    the angle is clamped to +-``max_angle_deg``.  A positive angle means, for ``axis: y``, that
    the surface rises along +x (uphill, the slope's alpha); for ``axis: x``, that it rises along
    +y (the slope's beta).  ``mirror: alternate`` negates the pattern in odd worlds, ``random`` in a
    random half.
    """

    rate_deg_s: Range = drawn(5.73, 0.0, 90.0, "rotation speed")
    delay_s: Range = drawn(1.0, 0.0, 600.0, "time before the rotation starts")
    segment_s: Range = drawn(4.0, 0.01, 600.0, "duration of each direction but the last")
    max_angle_deg: Range = drawn(30.0, 0.0, 60.0, "tilt clamp")
    pivot_x_m: Range = drawn(0.0, -0.3, 0.3, "x of the rotation axis")
    directions: tuple = static((1,), doc="sequence of +1, -1, 0", elements=(-1, 0, 1), max_len=16)
    axis: str = static("y", doc="y (pitch) or x (roll)", choices=("y", "x"))
    mirror: str = static("none", doc="none, alternate or random", choices=("none", "alternate", "random"))
    half_size_m: float = static(0.75, 0.3, 5.0, "half edge of the square plate")


KINDS: dict[str, type] = {
    "flat": FlatParams,
    "stairs": StairsParams,
    "slope": SlopeParams,
    "rough": RoughParams,
    "mixed": MixedParams,
    "platform": PlatformParams,
}


@dataclass(frozen=True)
class TerrainSpec:
    """A validated terrain spec (hashable: it may key caches and jit static arguments).

    Attributes:
      kind: one of :data:`KINDS`.
      params: that kind's frozen parameter dataclass (e.g. :class:`StairsParams`).
    """

    kind: str
    params: Any

    def ranges(self) -> dict[str, Range]:
        """The fields drawn per world."""
        return {f.name: getattr(self.params, f.name) for f in dataclasses.fields(self.params)
                if isinstance(getattr(self.params, f.name), Range)}


def _number(value, key, error=None):
    error = error or TerrainSpecError
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise error(f"{key}: expected a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise error(f"{key}: expected a finite number, got {value!r}")
    return value


def _check_bounds(value, bounds, key, error=None):
    lo, hi = bounds
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise (error or TerrainSpecError)(f"{key}: {value!r} is out of range [{lo}, {hi}]")


def coerce_field(value, f: dataclasses.Field, typ, key, error: type[ConfigError] | None = None):
    """``value`` from a file as field ``f`` (of type ``typ``, declared with ``drawn`` or ``static``)
    wants it, or ``error`` (default :class:`TerrainSpecError`) with one line naming ``key``.

    Shared by every section whose fields are declared this way (terrain kinds, randomization).
    """
    error = error or TerrainSpecError
    try:
        return _coerce(value, f, typ, key)
    except TerrainSpecError as err:
        if error is TerrainSpecError:
            raise
        raise error(str(err)) from None


def _coerce(value, f: dataclasses.Field, typ, key):
    meta = f.metadata
    if typ is Range:
        if isinstance(value, (list, tuple)):
            if len(value) != 2:
                raise TerrainSpecError(f"{key}: expected a number or [lo, hi], got {list(value)!r}")
            lo, hi = _number(value[0], key), _number(value[1], key)
            if lo > hi:
                raise TerrainSpecError(f"{key}: reversed range [{lo}, {hi}] (need lo <= hi)")
        else:
            lo = hi = _number(value, key)
        _check_bounds(lo, meta["bounds"], key)
        _check_bounds(hi, meta["bounds"], key)
        return Range(lo, hi)
    if typ is float:
        v = _number(value, key)
        _check_bounds(v, meta["bounds"], key)
        return v
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TerrainSpecError(f"{key}: expected an integer, got {value!r}")
        _check_bounds(value, meta["bounds"], key)
        return value
    if typ is bool:
        if not isinstance(value, bool):
            raise TerrainSpecError(f"{key}: expected true or false, got {value!r}")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise TerrainSpecError(f"{key}: expected a string, got {value!r}")
        if value not in meta["choices"]:
            raise TerrainSpecError(f"{key}: {value!r} is not one of {', '.join(meta['choices'])}")
        return value
    if typ is tuple:
        if not isinstance(value, (list, tuple)) or not value or len(value) > meta["max_len"]:
            raise TerrainSpecError(
                f"{key}: expected a list of 1 to {meta['max_len']} values, got {value!r}")
        for v in value:
            if isinstance(v, bool) or v not in meta["elements"]:
                raise TerrainSpecError(
                    f"{key}: {v!r} is not one of {', '.join(map(str, meta['elements']))}")
        return tuple(int(v) for v in value)
    raise TerrainSpecError(f"{key}: unsupported field type")


def parse_spec(mapping: Any, where: str = "terrain") -> TerrainSpec:
    """Validate plain data (a loaded YAML mapping) into a :class:`TerrainSpec`.

    Raises :class:`TerrainSpecError` (a ``ValueError``) with one line naming the offending key,
    prefixed by ``where``: unknown kind or key, wrong type, reversed range, out of range, or a
    combination the geometry cannot honour.
    """
    if isinstance(mapping, TerrainSpec):
        return mapping
    if not isinstance(mapping, Mapping):
        raise TerrainSpecError(f"{where}: expected a mapping, got {type(mapping).__name__}")
    if "kind" not in mapping:
        raise TerrainSpecError(f"{where}.kind: missing (known: {', '.join(KINDS)})")
    kind = mapping["kind"]
    if not isinstance(kind, str) or kind not in KINDS:
        raise TerrainSpecError(f"{where}.kind: unknown kind {kind!r} (known: {', '.join(KINDS)})")
    cls = KINDS[kind]
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in mapping.items():
        if key == "kind":
            continue
        full = f"{where}.{key}"
        if key not in fields:
            known = ", ".join(["kind", *fields]) if fields else "kind"
            raise TerrainSpecError(f"unknown key '{full}' for kind {kind} (known: {known})")
        kwargs[key] = _coerce(value, fields[key], hints[key], full)
    params = cls(**kwargs)
    _validate(kind, params, set(kwargs), where)
    return TerrainSpec(kind, params)


def _tan(deg):
    return math.tan(math.radians(deg))


def _validate(kind: str, p, given: set, where: str) -> None:
    """Checks across fields: what the geometry needs beyond each field's own bounds."""
    max_skew = _tan(MAX_CREASE_SKEW_DEG)
    if kind == "stairs":
        if p.profile == "up" and "length_m" in given:
            raise TerrainSpecError(f"{where}.length_m: applies only to profile up_down")
        if p.steps == 1 and "tread_m" in given:
            raise TerrainSpecError(f"{where}.tread_m: applies only to steps > 1")
    elif kind == "slope":
        if p.beta_deg.max_abs > 0.0:
            if p.alpha_deg.min_abs == 0.0:
                raise TerrainSpecError(
                    f"{where}.alpha_deg: must exclude 0 when beta_deg is nonzero "
                    "(the entry crease would run along the course)")
            skew = _tan(p.beta_deg.max_abs) / _tan(p.alpha_deg.min_abs)
            if skew > max_skew:
                raise TerrainSpecError(
                    f"{where}.beta_deg: tan(beta)/tan(alpha) reaches {skew:.2f}, above "
                    f"{max_skew:.2f} (crease skew {MAX_CREASE_SKEW_DEG:g} deg)")
    elif kind == "mixed":
        if p.h_min_m > p.h_max_m:
            raise TerrainSpecError(f"{where}.h_min_m: {p.h_min_m} exceeds h_max_m {p.h_max_m}")
        if p.alpha_min_deg > p.alpha_max_deg:
            raise TerrainSpecError(
                f"{where}.alpha_min_deg: {p.alpha_min_deg} exceeds alpha_max_deg {p.alpha_max_deg}")
        if p.beta_max_deg > 0.0:
            if p.alpha_max_deg == 0.0:
                raise TerrainSpecError(f"{where}.beta_max_deg: needs alpha_max_deg > 0")
            skew = _tan(p.beta_max_deg) / _tan(p.alpha_max_deg)
            if skew > max_skew:
                raise TerrainSpecError(
                    f"{where}.beta_max_deg: tan(beta_max)/tan(alpha_max) = {skew:.2f} exceeds "
                    f"{max_skew:.2f} (crease skew {MAX_CREASE_SKEW_DEG:g} deg)")
    elif kind == "rough":
        if p.wavelength_m.lo < 4.0 * p.resolution_m:
            raise TerrainSpecError(
                f"{where}.wavelength_m: {p.wavelength_m.lo} is below 4 x resolution_m "
                f"({4.0 * p.resolution_m:g})")
        rows, cols = hfield_shape(p)
        if rows * cols > MAX_HFIELD_POINTS:
            raise TerrainSpecError(
                f"{where}.resolution_m: {rows} x {cols} heightfield points exceed {MAX_HFIELD_POINTS}")


def hfield_shape(p: RoughParams) -> tuple[int, int]:
    """(rows along y, columns along x) of the rough kind's heightfield."""
    return (int(round(p.width_m / p.resolution_m)) + 1, int(round(p.length_m / p.resolution_m)) + 1)


_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
FILE_SUFFIXES = (".yaml", ".yml")


def is_file_name(name_or_path: str | Path) -> bool:
    """Whether a terrain setting names a file (a ``.yaml`` path) rather than a course of CONFIG_DIR."""
    return isinstance(name_or_path, Path) or str(name_or_path).lower().endswith(FILE_SUFFIXES)


def resolve(name_or_path: str, base: str | Path | None) -> str:
    """A terrain setting written in a file in folder ``base``: a relative ``.yaml`` path is taken
    from that folder (as an absolute path), a course name is left as it is."""
    text = str(name_or_path)
    if base is None or not is_file_name(text) or Path(text).is_absolute():
        return text
    return str((Path(base) / text).resolve())


def load_spec(name_or_path: str | Path) -> TerrainSpec:
    """A spec from ``configs/terrain/NAME.yaml`` (a bare name) or from a ``.yaml`` file path.

    A name holds no path separator and no ``..``, and anything else that is not a ``.yaml``
    file is refused unread, so a wrong setting never reads (nor quotes) some other file.
    """
    import yaml

    from bhr6p_jax._io import read_text

    text = str(name_or_path)
    if is_file_name(name_or_path):
        path = Path(text)
        if not path.exists():
            raise TerrainSpecError(f"terrain file not found: {path}")
    else:
        known = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
        if not _NAME.fullmatch(text) or ".." in text:
            raise TerrainSpecError(
                f"terrain {text!r}: neither a course name (no '/' or '..'; known: {', '.join(known)}) "
                f"nor a file ending in .yaml")
        path = CONFIG_DIR / f"{text}.yaml"
        if not path.is_file():
            raise TerrainSpecError(f"unknown terrain '{text}' (known: {', '.join(known)})")
    try:
        data = yaml.safe_load(read_text(path, "terrain file"))
    except ConfigError as err:
        raise TerrainSpecError(str(err)) from None
    except yaml.YAMLError as err:
        line = getattr(getattr(err, "problem_mark", None), "line", None)
        at = f" (line {line + 1})" if line is not None else ""
        raise TerrainSpecError(f"{path.name}: not valid YAML{at}") from None
    except RecursionError:
        raise TerrainSpecError(f"{path.name}: nested too deeply to be a terrain file") from None
    if data is None:
        raise TerrainSpecError(f"terrain file {path} is empty (expected a mapping with a kind: "
                               f"{', '.join(KINDS)})")
    if not isinstance(data, Mapping):
        raise TerrainSpecError(f"{path.name}: expected a mapping with a kind ({', '.join(KINDS)}) at the top level")
    try:
        return parse_spec(data, where="terrain")
    except TerrainSpecError as err:
        raise TerrainSpecError(f"{path.name}: {err}") from None
