"""Randomized robots, sensors and pushes: per-world draws beside the terrain's.

Every world of a plain rollout is the same ideal robot: the masses of the MJCF, one friction,
servos that act at once, sensors without noise or delay.  A controller tuned on that is tuned
to the simulator.  A :class:`RandomizeConfig` (a run config's ``randomize`` section, or a preset
``configs/randomize/NAME.yaml``) draws, per world:

* **the model**: ground friction (sliding, torsional), each robot link's mass and inertia
  (one scale per link), the trunk's CoM offset, each leg joint's armature and damping, each
  servo's stiffness and damping.  These are batched ``mjx.Model`` fields with their ``in_axes``,
  as the terrain's are (:func:`sample`);
* **the servos and sensors**, in the engine's command and observation paths (pure JAX, with
  their own per-world state, :func:`sensor_init`, :func:`sensor_step`, :func:`servo_command`): a servo
  delay and a sensor delay of whole control periods, joint-encoder offsets, force/torque
  sensor noise, bias and low-pass, IMU attitude and rate noise and bias;
* **pushes**: impulses on the trunk (force x duration) at random times and headings
  (:func:`push_force`).

Fields typed :class:`~bhr6p_jax.terrain.spec.Range` are a number (fixed) or ``[lo, hi]``
(uniform per world, and per link, joint, servo, axis or component where the field says so).
A field left at its default changes nothing, and a config whose fields are all at their defaults
(``randomize: none``) compiles the very program of a rollout without this module.

A world's draw is a pure function of the run's seed and the world's index
(``fold_in(fold_in(PRNGKey(seed), 2), world)``, then one stream per field), so it does not
depend on the batch size, the chunking or the devices, and one field's draws do not depend on
whether another field is drawn.
"""
from __future__ import annotations

import dataclasses
import functools
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bhr6p_jax._io import load_yaml
from bhr6p_jax.errors import ConfigError
from bhr6p_jax.terrain.spec import Range, coerce_field, drawn, is_file_name, static

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs" / "randomize"
"""Where named presets live: ``configs/randomize/NAME.yaml`` in the repository."""

NONE = "none"
MAX_DELAY_PERIODS = 10
MAX_PUSHES = 16
# The stream of world draws: the seed's key folded with 0 draws the terrain, with 1 the worlds'
# own keys (initial joint noise), with 2 the randomized robots.
SEED_STREAM = 2


class RandomizeError(ConfigError):
    """A bad randomization setting; the message is one line naming the key."""


@dataclass(frozen=True)
class PushConfig:
    """Pushes on the trunk: ``count`` per world, each a horizontal force ``force_n`` held for
    ``duration_s`` from ``start_s``, toward the heading ``direction_deg`` (0: forward, +x; 90:
    left, +y), each drawn per push.  The impulse is force x duration."""

    count: int = static(0, 0, MAX_PUSHES, "pushes per world")
    start_s: Range = drawn((2.0, 8.0), 0.0, 600.0, "when a push starts")
    force_n: Range = drawn(0.0, 0.0, 5000.0, "force of a push")
    duration_s: Range = drawn(0.1, 0.001, 2.0, "how long a push lasts")
    direction_deg: Range = drawn((0.0, 360.0), -360.0, 720.0, "heading of a push (0: +x, 90: +y)")


@dataclass(frozen=True)
class RandomizeConfig:
    """Static settings of the randomization (hashable; a change recompiles).  ``name`` is the
    preset's (or file's) name, for reports; the module docstring says what each field does."""

    name: str = NONE
    friction: Range = drawn(1.0, 0.05, 3.0, "sliding friction coefficient of every contact")
    torsional_friction_m: Range = drawn(0.005, 0.0, 0.1, "torsional friction of every contact")
    mass_scale: Range = drawn(1.0, 0.3, 3.0, "scale of a link's mass and inertia, per link")
    trunk_com_offset_m: Range = drawn(0.0, -0.1, 0.1, "offset of the trunk's CoM, per axis")
    armature_scale: Range = drawn(1.0, 0.1, 10.0, "scale of a leg joint's armature, per joint")
    joint_damping_scale: Range = drawn(1.0, 0.0, 10.0, "scale of a leg joint's damping, per joint")
    servo_kp_scale: Range = drawn(1.0, 0.2, 5.0, "scale of a servo's stiffness, per servo")
    servo_kv_scale: Range = drawn(1.0, 0.0, 5.0, "scale of a servo's damping, per servo")
    servo_delay_periods: Range = drawn(0.0, 0.0, MAX_DELAY_PERIODS, "control periods before a command acts")
    encoder_offset_rad: Range = drawn(0.0, -0.1, 0.1, "offset of a joint encoder, per joint")
    ft_force_noise_n: Range = drawn(0.0, 0.0, 100.0, "std of the F/T force noise")
    ft_torque_noise_nm: Range = drawn(0.0, 0.0, 20.0, "std of the F/T torque noise")
    ft_force_bias_n: Range = drawn(0.0, -100.0, 100.0, "F/T force bias, per foot and axis")
    ft_torque_bias_nm: Range = drawn(0.0, -20.0, 20.0, "F/T torque bias, per foot and axis")
    ft_filter_s: Range = drawn(0.0, 0.0, 0.1, "time constant of the F/T sensors' low-pass")
    imu_attitude_noise_rad: Range = drawn(0.0, 0.0, 0.1, "std of the IMU attitude noise, per axis")
    imu_attitude_bias_rad: Range = drawn(0.0, -0.1, 0.1, "IMU attitude bias, per axis")
    imu_rate_noise_rad_s: Range = drawn(0.0, 0.0, 2.0, "std of the gyro noise, per axis")
    imu_rate_bias_rad_s: Range = drawn(0.0, -0.5, 0.5, "gyro bias, per axis")
    sensor_delay_periods: Range = drawn(0.0, 0.0, MAX_DELAY_PERIODS, "control periods of sensor delay")
    push: PushConfig = field(default_factory=PushConfig)

    def varies(self, name: str) -> bool:
        """Whether field ``name`` differs from its default (a default field changes nothing)."""
        return getattr(self, name) != _DEFAULTS[name]

    @property
    def model_on(self) -> bool:
        return any(self.varies(n) for n in MODEL_FIELDS)

    @property
    def sensors_on(self) -> bool:
        return any(self.varies(n) for n in SENSOR_FIELDS)

    @property
    def servo_on(self) -> bool:
        return self.varies("servo_delay_periods") or self.varies("encoder_offset_rad")

    @property
    def push_on(self) -> bool:
        return self.push.count > 0 and self.push.force_n.hi > 0.0

    @property
    def on(self) -> bool:
        return self.model_on or self.sensors_on or self.servo_on or self.push_on

    def servo_delay_max(self) -> int:
        return int(self.servo_delay_periods.hi)

    def sensor_delay_max(self) -> int:
        return int(self.sensor_delay_periods.hi)


_DEFAULTS = {f.name: getattr(RandomizeConfig(), f.name) for f in dataclasses.fields(RandomizeConfig)}
MODEL_FIELDS = ("friction", "torsional_friction_m", "mass_scale", "trunk_com_offset_m", "armature_scale",
                "joint_damping_scale", "servo_kp_scale", "servo_kv_scale")
SENSOR_FIELDS = ("ft_force_noise_n", "ft_torque_noise_nm", "ft_force_bias_n", "ft_torque_bias_nm", "ft_filter_s",
                 "imu_attitude_noise_rad", "imu_attitude_bias_rad", "imu_rate_noise_rad_s", "imu_rate_bias_rad_s",
                 "sensor_delay_periods")
INTEGER_FIELDS = ("servo_delay_periods", "sensor_delay_periods")
OFF = RandomizeConfig()


# ---- configuration ---------------------------------------------------------------------------

def _parse_block(cls, mapping, where: str, skip=("name",)):
    if not isinstance(mapping, Mapping):
        raise RandomizeError(f"{where}: expected a mapping, got {type(mapping).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in skip}
    kwargs = {}
    for key, value in mapping.items():
        full = f"{where}.{key}"
        if key not in fields:
            raise RandomizeError(f"unknown key '{full}' (known: {', '.join(fields)})")
        if dataclasses.is_dataclass(hints[key]) and hints[key] is not Range:
            kwargs[key] = _parse_block(hints[key], value, full, skip=())
        else:
            kwargs[key] = coerce_field(value, fields[key], hints[key], full, RandomizeError)
        if key in INTEGER_FIELDS and not (float(kwargs[key].lo).is_integer() and float(kwargs[key].hi).is_integer()):
            raise RandomizeError(f"{full}: expected whole control periods, got {value!r}")
    return cls(**kwargs)


def parse(mapping: Any, name: str = "custom", where: str = "randomize") -> RandomizeConfig:
    """Validate plain data (a loaded YAML mapping) into a :class:`RandomizeConfig` named ``name``."""
    if isinstance(mapping, RandomizeConfig):
        return mapping
    if mapping is None:
        return OFF
    cfg = _parse_block(RandomizeConfig, mapping, where)
    return dataclasses.replace(cfg, name=name)


_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


def presets() -> list[str]:
    return sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))


def load(name_or_path: str | Path | Mapping | None) -> RandomizeConfig:
    """A preset name (``configs/randomize/NAME.yaml``; ``none``), a ``.yaml`` file, or a mapping."""
    if name_or_path is None or isinstance(name_or_path, RandomizeConfig):
        return name_or_path or OFF
    if isinstance(name_or_path, Mapping):
        return parse(name_or_path)
    text = str(name_or_path)
    if text == NONE:
        return OFF
    if is_file_name(name_or_path):
        path, name = Path(text), Path(text).stem
        if not path.exists():
            raise RandomizeError(f"randomize file not found: {path}")
    else:
        if not _NAME.fullmatch(text) or ".." in text:
            raise RandomizeError(f"randomize {text!r}: neither a preset name (known: {', '.join(presets())}) "
                                 f"nor a file ending in .yaml")
        path, name = CONFIG_DIR / f"{text}.yaml", text
        if not path.is_file():
            raise RandomizeError(f"unknown randomize preset '{text}' (known: {', '.join(presets())})")
    try:
        data = load_yaml(path, "randomize file")
    except ConfigError as err:
        raise RandomizeError(str(err)) from None
    try:
        return parse(data, name=name)
    except RandomizeError as err:
        raise RandomizeError(f"{path.name}: {err}") from None


def setting(value: Any, base: str | Path | None = None, key: str = "randomize") -> str:
    """A sweep's or tuning file's ``randomize`` value, checked: a preset name, or a ``.yaml``
    file (a relative one taken from the file's folder ``base``, returned absolute)."""
    if value is None:
        return NONE
    if not isinstance(value, str):
        raise RandomizeError(f"{key}: expected a preset name ({', '.join(presets())}) or a .yaml file, got {value!r}")
    text = value
    if text.lower().endswith((".yaml", ".yml")) and base is not None and not Path(text).is_absolute():
        text = str((Path(base) / text).resolve())
    try:
        load(text)
    except RandomizeError as err:
        msg = str(err)
        raise RandomizeError(msg if msg.startswith(key) else f"{key}: {msg}") from None
    return text


def model_fields(cfg: RandomizeConfig) -> tuple[str, ...]:
    """The ``mjx.Model`` fields that ``cfg`` batches along the world axis (a static function of it)."""
    out = []
    if cfg.varies("friction") or cfg.varies("torsional_friction_m"):
        out.append("geom_friction")
    if cfg.varies("mass_scale"):
        out += ["body_mass", "body_inertia"]
    if cfg.varies("trunk_com_offset_m"):
        out.append("body_ipos")
    if cfg.varies("armature_scale"):
        out.append("dof_armature")
    if cfg.varies("joint_damping_scale"):
        out.append("dof_damping")
    if cfg.varies("servo_kp_scale") or cfg.varies("servo_kv_scale"):
        out += ["actuator_gainprm", "actuator_biasprm"]
    return tuple(out)


def to_mapping(cfg: RandomizeConfig) -> dict:
    """The fields that differ from their defaults, as a file writes them (``parse`` reads it back)."""
    def plain(v, whole=False):
        if isinstance(v, Range):
            lo, hi = (int(v.lo), int(v.hi)) if whole else (v.lo, v.hi)
            return lo if v.fixed else [lo, hi]
        return v

    out: dict = {}
    for f in dataclasses.fields(cfg):
        if f.name == "name" or not cfg.varies(f.name):
            continue
        value = getattr(cfg, f.name)
        if f.name == "push":
            out["push"] = {g.name: plain(getattr(value, g.name)) for g in dataclasses.fields(value)}
        else:
            out[f.name] = plain(value, f.name in INTEGER_FIELDS)
    return out


# ---- draws --------------------------------------------------------------------------------------

def _world_keys(seed: int, indices):
    base = jax.random.fold_in(jax.random.PRNGKey(seed), SEED_STREAM)
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.asarray(indices, jnp.uint32))


_FIELD_INDEX = {f.name: i for i, f in enumerate(dataclasses.fields(RandomizeConfig))}
_PUSH_INDEX = {f.name: 100 + i for i, f in enumerate(dataclasses.fields(PushConfig))}
NOISE_STREAM = 1000


def _uniform(keys, stream: int, r: Range, shape=()) -> np.ndarray:
    """(worlds, *shape) uniform draws in ``r``, one stream per field."""
    if r.fixed:
        return np.full((keys.shape[0], *shape), r.lo, np.float32)
    u = jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(k, stream), shape))(keys)
    return np.asarray(r.lo + (r.hi - r.lo) * np.asarray(u, np.float64), np.float32)


def _periods(keys, stream: int, r: Range) -> np.ndarray:
    """Whole control periods, each of ``lo .. hi`` equally likely."""
    if r.fixed:
        return np.full((keys.shape[0],), int(r.lo), np.int32)
    u = np.asarray(jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(k, stream)))(keys), np.float64)
    return np.minimum(np.floor(r.lo + (r.hi - r.lo + 1.0) * u), r.hi).astype(np.int32)


def draw_worlds(cfg: RandomizeConfig, seed: int, n_worlds: int, start: int = 0, indices=None) -> dict:
    """Each world's draws as NumPy arrays with a leading world axis: of worlds ``start`` to
    ``start + n_worlds - 1``, or of the world indices ``indices`` (then ``n_worlds`` is theirs).

    Only what ``cfg`` varies is drawn; the engine and :func:`apply_to_model` read only that.
    """
    if indices is None:
        indices = np.arange(start, start + n_worlds)
    keys = _world_keys(seed, indices)
    out: dict = {}
    u = lambda name, shape=(): _uniform(keys, _FIELD_INDEX[name], getattr(cfg, name), shape)
    n_bodies = len(robot_body_ids())
    shapes = {"friction": (), "torsional_friction_m": (), "mass_scale": (n_bodies,), "trunk_com_offset_m": (3,),
              "armature_scale": (2, 6), "joint_damping_scale": (2, 6), "servo_kp_scale": (2, 6),
              "servo_kv_scale": (2, 6), "encoder_offset_rad": (2, 6), "ft_force_noise_n": (),
              "ft_torque_noise_nm": (), "ft_force_bias_n": (2, 3), "ft_torque_bias_nm": (2, 3), "ft_filter_s": (),
              "imu_attitude_noise_rad": (), "imu_attitude_bias_rad": (3,), "imu_rate_noise_rad_s": (),
              "imu_rate_bias_rad_s": (3,)}
    for name, shape in shapes.items():
        if cfg.varies(name):
            out[name] = u(name, shape)
    for name in INTEGER_FIELDS:
        if cfg.varies(name):
            out[name] = _periods(keys, _FIELD_INDEX[name], getattr(cfg, name))
    if cfg.sensors_on:
        out["noise_key"] = np.asarray(jax.vmap(lambda k: jax.random.fold_in(k, NOISE_STREAM))(keys))
    if cfg.push_on:
        p, n = cfg.push, cfg.push.count
        pu = lambda name: _uniform(keys, _PUSH_INDEX[name], getattr(p, name), (n,))
        heading = np.radians(pu("direction_deg"))
        force = pu("force_n")
        out["push_start_s"] = pu("start_s")
        out["push_duration_s"] = pu("duration_s")
        out["push_force_n"] = np.stack([force * np.cos(heading), force * np.sin(heading), np.zeros_like(force)],
                                       axis=-1).astype(np.float32)
    return out


@functools.lru_cache(maxsize=1)
def robot_body_ids() -> np.ndarray:
    """The robot's bodies (the pelvis's subtree): those whose masses are drawn.  Terrain adds
    its geoms and bodies after the robot's, so the ids are the same in every terrain's model."""
    from bhr6p_jax.robot import constants as rc

    model = rc.load_model()
    return np.flatnonzero(model.body_rootid == rc.PELVIS_BODY_ID)


def apply_to_model(cfg: RandomizeConfig, mj_model, mjx_model, in_axes, draws: dict):
    """``(mjx_model, in_axes)`` with the drawn model fields batched along the world axis.

    ``mj_model`` gives the base values; the fields the terrain batches are left as they are.
    """
    from bhr6p_jax.robot import constants as rc

    if not cfg.model_on:
        return mjx_model, in_axes
    n = next(iter(draws.values())).shape[0]
    tile = lambda a: np.broadcast_to(np.asarray(a), (n, *np.shape(a))).copy()
    updates: dict[str, np.ndarray] = {}
    if cfg.varies("friction") or cfg.varies("torsional_friction_m"):
        # Both geoms of every contact pair get the world's values, so the pair's (the larger
        # of the two, MuJoCo's default mixing) is the drawn one whatever the terrain's own.
        fr = tile(mj_model.geom_friction)
        if "friction" in draws:
            fr[:, :, 0] = draws["friction"][:, None]
        if "torsional_friction_m" in draws:
            fr[:, :, 1] = draws["torsional_friction_m"][:, None]
        updates["geom_friction"] = fr
    if cfg.varies("mass_scale"):
        ids = robot_body_ids()
        mass, inertia = tile(mj_model.body_mass), tile(mj_model.body_inertia)
        mass[:, ids] *= draws["mass_scale"]
        inertia[:, ids] *= draws["mass_scale"][..., None]
        updates["body_mass"], updates["body_inertia"] = mass, inertia
    if cfg.varies("trunk_com_offset_m"):
        ipos = tile(mj_model.body_ipos)
        ipos[:, rc.PELVIS_BODY_ID] += draws["trunk_com_offset_m"]
        updates["body_ipos"] = ipos
    dofs = np.asarray(rc.LEG_QVEL_ADR).reshape(-1)
    for name, fld in (("armature_scale", "dof_armature"), ("joint_damping_scale", "dof_damping")):
        if cfg.varies(name):
            v = tile(getattr(mj_model, fld))
            v[:, dofs] *= draws[name].reshape(n, -1)
            updates[fld] = v
    acts = np.asarray(rc.LEG_ACTUATOR_IDS).reshape(-1)
    if cfg.varies("servo_kp_scale") or cfg.varies("servo_kv_scale"):
        # A position servo's force is gain * ctrl + bias1 * q + bias2 * qdot, with gain = kp,
        # bias1 = -kp, bias2 = -kv (MuJoCo's <position>).
        gain, bias = tile(mj_model.actuator_gainprm), tile(mj_model.actuator_biasprm)
        if "servo_kp_scale" in draws:
            kp = draws["servo_kp_scale"].reshape(n, -1)
            gain[:, acts, 0] *= kp
            bias[:, acts, 1] *= kp
        if "servo_kv_scale" in draws:
            bias[:, acts, 2] *= draws["servo_kv_scale"].reshape(n, -1)
        updates["actuator_gainprm"], updates["actuator_biasprm"] = gain, bias
    assert tuple(sorted(updates)) == tuple(sorted(model_fields(cfg)))
    mjx_model = mjx_model.tree_replace(
        {k: jnp.asarray(v, dtype=getattr(mjx_model, k).dtype) for k, v in updates.items()})
    in_axes = in_axes.tree_replace({k: 0 for k in updates})
    return mjx_model, in_axes


def sample(cfg: RandomizeConfig, mj_model, mjx_model, in_axes, seed: int, n_worlds: int):
    """``(mjx_model, in_axes, draws)``: the model with its drawn fields batched and the per-world
    draws the engine reads (``engine.WorldInit.robot``)."""
    if not cfg.on:
        return mjx_model, in_axes, {}
    draws = draw_worlds(cfg, seed, n_worlds)
    mjx_model, in_axes = apply_to_model(cfg, mj_model, mjx_model, in_axes, draws)
    engine_draws = {k: v for k, v in draws.items() if k not in MODEL_FIELDS}
    return mjx_model, in_axes, engine_draws


# ---- the engine's side: sensors, servos, pushes ---------------------------------------------------

class Readings(NamedTuple):
    """What the robot's sensors read in one control period (one world)."""

    force: jnp.ndarray  # (2, 3) raw ankle force sensors [N]
    torque: jnp.ndarray  # (2, 3) raw ankle torque sensors [N m]
    quat: jnp.ndarray  # (4,) IMU attitude (w, x, y, z)
    gyro: jnp.ndarray  # (3,) IMU rate [rad/s]
    joint_pos: jnp.ndarray  # (2, 6) leg encoders [rad]


class SensorState(NamedTuple):
    ft_filtered: jnp.ndarray  # (2, 6) the F/T sensors' low-pass [force, torque]
    history: Any  # Readings with a leading axis of sensor_delay_max + 1 (newest first), or ()
    commands: jnp.ndarray  # (servo_delay_max + 1, 2, 6) joint commands, newest first


def sensor_init(cfg: RandomizeConfig, readings: Readings, command0) -> SensorState:
    """State at rest: every delay line full of the first readings and the first command."""
    ft = jnp.concatenate([readings.force, readings.torque], axis=-1)
    history = ()
    if cfg.varies("sensor_delay_periods"):
        history = jax.tree.map(lambda v: jnp.broadcast_to(v, (cfg.sensor_delay_max() + 1, *v.shape)), readings)
    commands = jnp.broadcast_to(command0, (cfg.servo_delay_max() + 1, *command0.shape))
    return SensorState(ft_filtered=ft, history=history, commands=commands)


def _small_rotation_quat(rotvec):
    angle = jnp.linalg.norm(rotvec)
    half = 0.5 * angle
    axis = rotvec / jnp.maximum(angle, 1e-12)
    return jnp.concatenate([jnp.cos(half)[None], jnp.sin(half) * axis])


def _quat_mul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return jnp.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def sensor_step(cfg: RandomizeConfig, draws: dict, state: SensorState, true: Readings, step, dt_s: float):
    """The readings the controller gets -> ``(Readings, state)``.

    The sensors' own effects come first (F/T bias, noise and low-pass; IMU bias and noise;
    encoder offsets), then the delay of the whole bus: the controller reads what they gave
    ``sensor_delay_periods`` control periods ago.
    """
    force, torque, quat, gyro, joint = true
    dtype = force.dtype
    if "noise_key" in draws:
        k_f, k_t, k_a, k_g = jax.random.split(jax.random.fold_in(draws["noise_key"], step), 4)
    if "ft_force_bias_n" in draws:
        force = force + draws["ft_force_bias_n"]
    if "ft_torque_bias_nm" in draws:
        torque = torque + draws["ft_torque_bias_nm"]
    if "ft_force_noise_n" in draws:
        force = force + draws["ft_force_noise_n"] * jax.random.normal(k_f, force.shape, dtype)
    if "ft_torque_noise_nm" in draws:
        torque = torque + draws["ft_torque_noise_nm"] * jax.random.normal(k_t, torque.shape, dtype)
    ft = jnp.concatenate([force, torque], axis=-1)
    ft_filtered = state.ft_filtered
    if "ft_filter_s" in draws:
        tau = draws["ft_filter_s"]
        a = jnp.where(tau > 0.0, 1.0 - jnp.exp(-dt_s / jnp.maximum(tau, 1e-9)), 1.0)
        ft_filtered = ft_filtered + a * (ft - ft_filtered)
        ft = ft_filtered
    force, torque = ft[:, :3], ft[:, 3:]
    rot = jnp.zeros((3,), dtype)
    if "imu_attitude_bias_rad" in draws:
        rot = rot + draws["imu_attitude_bias_rad"]
    if "imu_attitude_noise_rad" in draws:
        rot = rot + draws["imu_attitude_noise_rad"] * jax.random.normal(k_a, (3,), dtype)
    if "imu_attitude_bias_rad" in draws or "imu_attitude_noise_rad" in draws:
        # the error is a small rotation of the body frame the IMU reports
        quat = _quat_mul(quat, _small_rotation_quat(rot))
    if "imu_rate_bias_rad_s" in draws:
        gyro = gyro + draws["imu_rate_bias_rad_s"]
    if "imu_rate_noise_rad_s" in draws:
        gyro = gyro + draws["imu_rate_noise_rad_s"] * jax.random.normal(k_g, (3,), dtype)
    if "encoder_offset_rad" in draws:
        joint = joint + draws["encoder_offset_rad"]
    sensed = Readings(force, torque, quat, gyro, joint)
    history = state.history
    if cfg.varies("sensor_delay_periods"):
        history = jax.tree.map(lambda h, v: jnp.concatenate([v[None], h[:-1]], axis=0), history, sensed)
        sensed = jax.tree.map(lambda h: h[draws["sensor_delay_periods"]], history)
    return sensed, state._replace(ft_filtered=ft_filtered, history=history)


def servo_command(cfg: RandomizeConfig, draws: dict, state: SensorState, q_ref):
    """The joint targets the servos act on this period -> ``(targets (2, 6), state)``.

    A servo delay of d periods acts on the command of d periods ago; an encoder offset o makes
    the servo hold the joint at ``reference - o`` (it drives its own reading, ``q + o``, to the
    reference).
    """
    commands = state.commands
    q = q_ref
    if cfg.varies("servo_delay_periods"):
        commands = jnp.concatenate([q_ref[None], commands[:-1]], axis=0)
        q = commands[draws["servo_delay_periods"]]
    if "encoder_offset_rad" in draws:
        q = q - draws["encoder_offset_rad"]
    return q, state._replace(commands=commands)


def push_force(draws: dict, time_s, dt_s: float):
    """(3,) world force on the trunk's CoM over the control period ``[time_s, time_s + dt_s)``.

    Each push's force is weighted by the share of the period it covers, so its impulse is
    force x duration exactly whatever the control period.
    """
    start, dur, force = draws["push_start_s"], draws["push_duration_s"], draws["push_force_n"]
    overlap = jnp.clip(jnp.minimum(time_s + dt_s, start + dur) - jnp.maximum(time_s, start), 0.0, None)
    return jnp.sum((overlap / dt_s)[:, None] * force, axis=0)
