"""Run configuration: plain nested data, validated into frozen dataclasses.

A config file is YAML with the sections ``run``, ``gait``, ``engine``,
``controller`` (dotted parameter names, e.g. ``holding.z.k1: 2.0e6``) and ``randomize``
(a preset name such as ``realistic``, a ``.yaml`` file, or the mapping itself:
:mod:`bhr6p_jax.sim.randomize`).  Every
section is optional; defaults are the paper's parameters and speed (4.09 km/h).  Any unknown key, a
wrong type or a value out of range raises :class:`ConfigError` with one line
that names the key.
"""
from __future__ import annotations

import dataclasses
import math
import typing

import numpy as np
from dataclasses import dataclass, field
from typing import Any, Mapping

# The error and the file readers live in modules that import nothing above them, so that the
# layers this module imports to build a run's settings (engine, randomization, terrain) can use
# them without importing this module back; they stay importable from here.
from bhr6p_jax._io import MAX_FILE_BYTES, load_yaml, read_text  # noqa: F401  (re-exported)
from bhr6p_jax.errors import ConfigError  # noqa: F401  (re-exported)


def __getattr__(name: str):
    # ``CONTROLLERS``: the controller names of bhr6p_jax.control.registry, looked up on first use,
    # since importing the controllers starts JAX's backend, which reading a config must not do.
    if name == "CONTROLLERS":
        from bhr6p_jax.control.registry import NAMES

        return NAMES
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# The most worlds one rollout takes: 2**24.  A world's program is about 15 kB on a GPU, so one
# card's memory is millions of worlds (benchmarks/RESULTS.md), and above its memory budget a
# rollout runs in chunks: the bound guards against typing errors, not against memory.
MAX_BATCH = 1 << 24
MAX_SEED = 2**31 - 1
# The paper's walking speed.  The planner's own default (GaitConfig) is slower; a run, from the
# command line or a file, walks at the paper's speed unless gait.speed_kmh says otherwise.
DEFAULT_SPEED_KMH = 4.09  # the largest seed a sweep or tuning file takes too


@dataclass(frozen=True)
class RunSettings:
    seconds: float = 10.0
    batch: int = 8
    seed: int = 0
    controller: str = "hierarchical"
    terrain: str = "flat"

    def validate(self):
        from bhr6p_jax.control.registry import NAMES as CONTROLLERS  # on use: see __getattr__

        if not (0.0 < self.seconds <= 600.0):
            raise ValueError(f"run.seconds: must be in (0, 600], got {self.seconds:g}")
        if not (1 <= self.batch <= MAX_BATCH):
            raise ValueError(f"run.batch: must be in [1, {MAX_BATCH}], got {self.batch}")
        if not 0 <= self.seed <= MAX_SEED:
            raise ValueError(f"run.seed: must be in [0, {MAX_SEED}], got {self.seed}")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"run.controller: must be one of {', '.join(CONTROLLERS)}, got {self.controller!r}")


def yaml11_number(value):
    """PyYAML (YAML 1.1) reads ``1e-6`` (no dot) as a string; take it as the number it is."""
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _coerce(value: Any, typ: Any, key: str):
    if typ is float:
        value = yaml11_number(value)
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


def from_mapping(cls, mapping: Any, prefix: str, base=None, hidden: tuple[str, ...] = ()):
    """Build dataclass ``cls`` from ``mapping`` over ``base`` (or defaults).

    ``hidden`` fields are set by the program, not by a file: they are not listed as known keys.
    """
    if mapping is None:
        mapping = {}
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"{prefix}: expected a mapping, got {type(mapping).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in mapping.items():
        full = f"{prefix}.{key}" if prefix else str(key)
        if key not in names or key in hidden:
            raise ConfigError(f"unknown key '{full}' (known: {', '.join(sorted(names - set(hidden)))})")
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
            msg = _user_names(str(err), cls.__name__, prefix)
            raise ConfigError(f"{prefix}: {msg}" if prefix and not msg.startswith(prefix) else msg) from None
    return obj


def _user_names(msg: str, class_name: str, prefix: str) -> str:
    """A validator's ``GaitConfig.speed_kmh`` as the file's key, ``gait.speed_kmh``."""
    return msg.replace(f"{class_name}.", f"{prefix}.") if prefix else msg


@dataclass(frozen=True)
class RunConfig:
    run: RunSettings = field(default_factory=RunSettings)
    gait: Any = None
    engine: Any = None
    controller: Mapping[str, float] = field(default_factory=dict)
    randomize: Any = None  # a RandomizeConfig (bhr6p_jax.sim.randomize); None: none


SECTIONS = ("run", "gait", "engine", "controller", "randomize")
# Engine settings that the program sets, never a file: a saved config leaves them out (the
# randomization has its own section, which the runner copies into the engine's settings).
ENGINE_NOT_IN_FILES = ("control_dt_s", "walk_start_s", "peak_window_s", "randomize")


def build(data: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> RunConfig:
    """Validate nested data (a loaded YAML file) plus flat ``section.key`` overrides."""
    from bhr6p_jax.planning import GaitConfig
    from bhr6p_jax.sim.engine import EngineConfig

    from bhr6p_jax.sim import randomize as randomize_lib

    for key in data:
        if key not in SECTIONS:
            raise ConfigError(f"unknown key '{key}' (known: {', '.join(SECTIONS)})")
    randomize = data.get("randomize")
    if overrides and "randomize" in overrides:
        randomize = overrides["randomize"]
    if randomize is not None and not isinstance(randomize, (str, Mapping, randomize_lib.RandomizeConfig)):
        raise ConfigError("randomize: expected a preset name, a .yaml file or a mapping, "
                          f"got {type(randomize).__name__}")
    randomize = randomize_lib.load(randomize)
    merged = {}
    for k in SECTIONS[:-1]:
        section = data.get(k) or {}
        if not isinstance(section, Mapping):
            raise ConfigError(f"{k}: expected a mapping, got {type(section).__name__}")
        merged[k] = dict(section)
    for key, value in (overrides or {}).items():
        if key == "randomize":
            continue
        section, _, name = key.partition(".")
        merged[section][name] = value
    run = from_mapping(RunSettings, merged["run"], "run")
    merged["gait"].setdefault("speed_kmh", DEFAULT_SPEED_KMH)
    gait = from_mapping(GaitConfig, merged["gait"], "gait")
    for derived, source in (("control_dt_s", "gait.control_dt_s"), ("walk_start_s", "gait.stand_s and gait.ramp_steps")):
        if derived in merged["engine"]:
            raise ConfigError(f"engine.{derived} is not set directly: it follows {source}")
    if "peak_window_s" in merged["engine"]:
        raise ConfigError("engine.peak_window_s is not set in a config: an experiment sets it (reproduce fig10)")
    engine = from_mapping(EngineConfig, merged["engine"], "engine", hidden=ENGINE_NOT_IN_FILES)
    ctrl = merged["controller"]
    if not isinstance(ctrl, Mapping):
        raise ConfigError("controller: expected a mapping of dotted parameter names to values")
    ctrl = check_controller_overrides(ctrl)
    return RunConfig(run=run, gait=gait, engine=engine, controller=ctrl, randomize=randomize)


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
            value = [yaml11_number(v) for v in value]
        else:
            value = yaml11_number(value)
        # NumPy takes true as 1.0: a boolean is a mistake here, as it is for every number
        if isinstance(value, bool) or (isinstance(value, list) and any(isinstance(v, bool) for v in value)):
            raise ConfigError(f"{key}: expected a number or a list of numbers, got {value!r}")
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
