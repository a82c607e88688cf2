"""Heading hold: the stance hip's yaw turns the trunk back to the planned heading.

Not in the paper.  The plan walks along +x with zero yaw, and every controller
of Fig. 2 acts on the ankle's height, pitch and roll, so nothing restores the
trunk's yaw: it is neutrally stable, and a blind walk turns and drifts sideways,
even on a plane, until it can walk off a course of finite width
(``benchmarks/RESULTS.md``, "A heading hold").  This controller
adds a yaw ``o_i`` of foot ``i`` relative to the pelvis before inverse
kinematics, that is a rotation of the hip's yaw joint.

Why it works, and with which sign.  A foot that carries the robot alone does
not turn on the ground, so with its world yaw ``phi_i`` fixed the pelvis's yaw
is ``psi = phi_i - o_i``: raising ``o_i`` at the rate ``gain * psi`` gives
``dpsi/dt = -gain * psi``, a return to zero yaw at the rate ``gain``.  Where
the offset changes decides whether that holds:

* single support on leg ``i`` (the plan has only that foot down):
  ``do_i/dt = gain_per_s * psi_f``;
* leg ``i`` in the air: ``do_i/dt = -swing_relax_per_s * o_i``, so the foot
  lands with the pelvis's own yaw (a foot turned in the air only swings);
* double support: both offsets are held.  With both feet planted, a change
  of one hip's yaw twists a lightly loaded foot on the ground instead of the
  trunk (a yaw offset dropped at touchdown turned the walk the other way, and
  by far less than the offset: ``benchmarks/RESULTS.md``).

``psi_f`` is the IMU yaw through a first-order low-pass of time constant
``filter_s``: within every step the trunk yaws to and fro with the swinging
leg, and a proportional law on that swing winds the offsets up (on a plane a
walk then fell sooner than without the hold: ``benchmarks/RESULTS.md``).  The
offsets are clipped to ``+-clamp_rad``.

A :class:`HeadingConfig` with ``gain_per_s = 0`` is off: the rollout then gives
its inverse kinematics no yaw offset at all.  It is on by default for the
``hierarchical`` controller and off for ``paper`` and the baselines
(:func:`bhr6p_jax.sim.engine.for_controller`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp

from bhr6p_jax.control.base import N_LEGS, Obs
from bhr6p_jax.robot import kinematics


@dataclass(frozen=True)
class HeadingConfig:
    """Static settings of the heading hold (hashable; a change recompiles).

    gain_per_s: rate at which the trunk's yaw returns to zero [1/s]; 0 = off.
    filter_s: time constant of the low-pass on the IMU yaw [s].
    swing_relax_per_s: rate at which a swinging foot's offset returns to zero [1/s].
    clamp_rad: bound on each foot's yaw offset [rad].
    """

    gain_per_s: float = 3.0
    filter_s: float = 0.4
    swing_relax_per_s: float = 20.0
    clamp_rad: float = 0.2

    @property
    def on(self) -> bool:
        return self.gain_per_s > 0.0

    def validate(self) -> "HeadingConfig":
        if not 0.0 <= self.gain_per_s <= 50.0:
            raise ValueError(f"gain_per_s: must be in [0, 50], got {self.gain_per_s}")
        if not 0.0 < self.filter_s <= 10.0:
            raise ValueError(f"filter_s: must be in (0, 10], got {self.filter_s}")
        if not 0.0 <= self.swing_relax_per_s <= 1000.0:
            raise ValueError(
                f"swing_relax_per_s: must be in [0, 1000], got {self.swing_relax_per_s}")
        if not 0.0 < self.clamp_rad <= 0.5:
            raise ValueError(f"clamp_rad: must be in (0, 0.5], got {self.clamp_rad}")
        return self


OFF = HeadingConfig(gain_per_s=0.0)


class HeadingState(NamedTuple):
    yaw_offset_rad: jnp.ndarray  # (2,) foot yaw relative to the pelvis, left then right
    yaw_filtered_rad: jnp.ndarray  # () low-passed IMU yaw


def heading_init(dtype=jnp.float32) -> HeadingState:
    return HeadingState(jnp.zeros((N_LEGS,), dtype), jnp.zeros((), dtype))


def heading_step(cfg: HeadingConfig, state: HeadingState, obs: Obs, dt_s):
    """One control period -> ``(yaw_offset_rad (2,), state)`` (see the module docstring).

    The low-pass is discretized exactly for a yaw held over the period
    (``1 - exp(-dt / filter_s)``); so are the relaxation in the air and the
    integration in single support (forward Euler of a constant rate).
    """
    yaw = kinematics.quat_yaw_rad(obs.body_quat).astype(state.yaw_filtered_rad.dtype)
    # The filtered yaw follows the shortest way round, so a turn through +-pi stays continuous.
    err = jnp.arctan2(jnp.sin(yaw - state.yaw_filtered_rad), jnp.cos(yaw - state.yaw_filtered_rad))
    yaw_f = state.yaw_filtered_rad + (1.0 - math.exp(-dt_s / cfg.filter_s)) * err
    yaw_f = jnp.arctan2(jnp.sin(yaw_f), jnp.cos(yaw_f))
    support = jnp.asarray(obs.support_planned, yaw_f.dtype)
    single = support * (1.0 - support[::-1])
    swing = 1.0 - support
    keep_in_air = math.exp(-dt_s * cfg.swing_relax_per_s)
    offset = state.yaw_offset_rad
    offset = offset + single * (dt_s * cfg.gain_per_s * yaw_f)
    offset = swing * keep_in_air * offset + (1.0 - swing) * offset
    offset = jnp.clip(offset, -cfg.clamp_rad, cfg.clamp_rad)
    return offset, HeadingState(offset, yaw_f)
