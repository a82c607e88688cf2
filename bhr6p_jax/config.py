"""Run configuration: plain nested data, validated into frozen dataclasses.

A config file is YAML with the sections ``run``, ``gait``, ``engine`` and
``controller`` (dotted parameter names, e.g. ``holding.z.k1: 2.0e6``).  Every
section is optional; defaults are the paper's parameters.  Any unknown key, a
wrong type or a value out of range raises :class:`ConfigError` with one line
that names the key.
"""
from __future__ import annotations

import dataclasses
import math
import typing

import numpy as np
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

# ``paper`` is the hierarchy as printed: the parameters of ``hierarchical`` without the engine's
# loops beyond the paper (``engine.stabilizer``, ``engine.heading``), which only ``hierarchical`` runs.
CONTROLLERS = ("hierarchical", "paper", "spring_damper", "position")


class ConfigError(ValueError):
    """A bad configuration value; the message is one line naming the key."""


# The most worlds one rollout takes: 2**24.  A world's program is about 15 kB on a GPU, so one
# card's memory is millions of worlds (benchmarks/RESULTS.md), and above its memory budget a
# rollout runs in chunks: the bound guards against typing errors, not against memory.
MAX_BATCH = 1 << 24


@dataclass(frozen=True)
class RunSettings:
    seconds: float = 10.0
    batch: int = 8
    seed: int = 0
    controller: str = "hierarchical"
    terrain: str = "flat"

    def validate(self):
        if not (0.0 < self.seconds <= 600.0):
            raise ValueError("seconds must be in (0, 600]")
        if not (1 <= self.batch <= MAX_BATCH):
            raise ValueError(f"batch must be in [1, {MAX_BATCH}]")
        if self.seed < 0:
            raise ValueError("seed must be >= 0")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)}")


def _yaml11_number(value):
    """PyYAML (YAML 1.1) reads ``1e-6`` (no dot) as a string; take it as the number it is."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _coerce(value: Any, typ: Any, key: str):
    if typ is float:
        value = _yaml11_number(value)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{key}: expected a finite number, got {value!r}")
        return value
    if typ is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return value
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true or false, got {value!r}")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    if dataclasses.is_dataclass(typ):
        return from_mapping(typ, value, key)
    raise ConfigError(f"{key}: unsupported setting type")


def from_mapping(cls, mapping: Any, prefix: str, base=None):
    """Build dataclass ``cls`` from ``mapping`` over ``base`` (or defaults)."""
    if mapping is None:
        mapping = {}
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"{prefix}: expected a mapping, got {type(mapping).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in mapping.items():
        full = f"{prefix}.{key}" if prefix else str(key)
        if key not in names:
            raise ConfigError(f"unknown key '{full}' (known: {', '.join(sorted(names))})")
        sub_base = getattr(base, key) if base is not None else None
        if dataclasses.is_dataclass(hints[key]):
            kwargs[key] = from_mapping(hints[key], value, full, sub_base)
        else:
            kwargs[key] = _coerce(value, hints[key], full)
    obj = dataclasses.replace(base, **kwargs) if base is not None else cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        try:
            validate()
        except ValueError as err:
            msg = str(err)
            raise ConfigError(f"{prefix}: {msg}" if prefix and not msg.startswith(prefix) else msg) from None
    return obj


@dataclass(frozen=True)
class RunConfig:
    run: RunSettings = field(default_factory=RunSettings)
    gait: Any = None
    engine: Any = None
    controller: Mapping[str, float] = field(default_factory=dict)


SECTIONS = ("run", "gait", "engine", "controller")


def load_yaml(path: str | Path) -> dict:
    import yaml

    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"config file not found: {p}")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as err:
        line = getattr(getattr(err, "problem_mark", None), "line", None)
        where = f" (line {line + 1})" if line is not None else ""
        raise ConfigError(f"{p}: not valid YAML{where}") from None
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{p}: expected a mapping of sections at the top level")
    return dict(data)


def build(data: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> RunConfig:
    """Validate nested data (a loaded YAML file) plus flat ``section.key`` overrides."""
    from bhr6p_jax.planning import GaitConfig
    from bhr6p_jax.sim.engine import EngineConfig

    for key in data:
        if key not in SECTIONS:
            raise ConfigError(f"unknown key '{key}' (known: {', '.join(SECTIONS)})")
    merged = {}
    for k in SECTIONS:
        section = data.get(k) or {}
        if not isinstance(section, Mapping):
            raise ConfigError(f"{k}: expected a mapping, got {type(section).__name__}")
        merged[k] = dict(section)
    for key, value in (overrides or {}).items():
        section, _, name = key.partition(".")
        merged[section][name] = value
    run = from_mapping(RunSettings, merged["run"], "run")
    gait = from_mapping(GaitConfig, merged["gait"], "gait")
    for derived, source in (("control_dt_s", "gait.control_dt_s"), ("walk_start_s", "gait.stand_s and gait.ramp_steps")):
        if derived in merged["engine"]:
            raise ConfigError(f"engine.{derived} is not set directly: it follows {source}")
    engine = from_mapping(EngineConfig, merged["engine"], "engine")
    ctrl = merged["controller"]
    if not isinstance(ctrl, Mapping):
        raise ConfigError("controller: expected a mapping of dotted parameter names to values")
    ctrl = check_controller_overrides(ctrl)
    return RunConfig(run=run, gait=gait, engine=engine, controller=ctrl)


def check_controller_overrides(ctrl: Mapping[str, Any]) -> dict[str, Any]:
    """Dotted controller parameter names must exist and values lie in their bounds."""
    import numpy as np

    from bhr6p_jax.control.params import BOUNDS

    out = {}
    for name, value in ctrl.items():
        key = f"controller.{name}"
        if name not in BOUNDS:
            raise ConfigError(f"unknown key '{key}' (see `bhr6p params` for the names)")
        lo, hi, _ = BOUNDS[name]
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        if isinstance(value, (list, tuple)):
            value = [_yaml11_number(v) for v in value]
        else:
            value = _yaml11_number(value)
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise ConfigError(f"{key}: expected a number or a list of numbers, got {value!r}") from None
        if arr.shape != lo.shape:
            raise ConfigError(f"{key}: expected {lo.size} number(s), got {value!r}")
        if not np.all(np.isfinite(arr)):
            raise ConfigError(f"{key}: expected finite numbers, got {value!r}")
        if np.any(arr < lo) or np.any(arr > hi):
            raise ConfigError(f"{key}: {value!r} is outside its bounds [{_fmt(lo)}, {_fmt(hi)}]")
        out[name] = arr.tolist()
    return out


def _fmt(bound) -> str:
    bound = np.asarray(bound)
    return f"{float(bound):g}" if bound.ndim == 0 else "(" + ", ".join(f"{v:g}" for v in bound) + ")"
