"""Single spring-damper admittance: the paper's "simple spring damping model" baseline.

Per axis and leg, ``K y + D y_dot = F_rel - F_d`` (Figs. 9-10): a first-order
admittance from the generalized force error to the ankle adjustment ``y``
(``[dz_m, dpitch_rad, droll_rad]``), applied to both legs all the time, with no
swing/support distinction.  Sign as in :mod:`bhr6p_jax.control.dsd`: an excess of
measured force moves the ankle in the direction of the excess.  The update is the
exact solution over the control period with the force error held
(``y_{k+1} = exp(-K dt/D) y_k + (1 - exp(-K dt/D))/K * dF``), stable for any
``K, D > 0``; clamped like the DSD controllers.

Defaults match the Holding controller's vertical DC compliance (K = 1e4 N/m,
1e-4 m/N) and its time to half of the final value (t50 = 13 ms, so
``tau = D/K = t50/ln 2 = 19 ms``, D = 190 N s/m); torque axes likewise
(K = 230 N m/rad, D = 4.0 N m s/rad).  That is the "same final value, same
median time" comparison of Fig. 9 used in the tests.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from bhr6p_jax.control import _filters
from bhr6p_jax.control.base import N_LEGS, Controller, Obs


class SpringDamperAxis(NamedTuple):
    """k: stiffness (N/m or N m/rad), d: damping (N s/m or N m s/rad)."""

    k: jnp.ndarray
    d: jnp.ndarray


class SpringDamperParams(NamedTuple):
    z: SpringDamperAxis
    pitch: SpringDamperAxis
    roll: SpringDamperAxis


class SpringDamperState(NamedTuple):
    y: jnp.ndarray  # (2, 3) adjustment per leg


@dataclass(frozen=True)
class SpringDamperConfig:
    clamp_z_m: float = 0.02
    clamp_angle_rad: float = float(np.deg2rad(5.0))

    @property
    def limits(self):
        return jnp.asarray([self.clamp_z_m, self.clamp_angle_rad, self.clamp_angle_rad])


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def default_spring_damper_params() -> SpringDamperParams:
    rot = SpringDamperAxis(_f(230.0), _f(4.0))
    return SpringDamperParams(z=SpringDamperAxis(_f(1e4), _f(190.0)), pitch=rot, roll=rot)


def spring_damper_step_response(k, d, t_s):
    """Deflection per unit step force of ``K y + D y_dot = F``: ``(1 - exp(-K t/D))/K``."""
    return -jnp.expm1(-k * t_s / d) / k


def _stack(params: SpringDamperParams):
    k = jnp.stack([params.z.k, params.pitch.k, params.roll.k])
    d = jnp.stack([params.z.d, params.pitch.d, params.roll.d])
    return k, d


def spring_damper_init(params: SpringDamperParams) -> SpringDamperState:
    k, _ = _stack(params)
    return SpringDamperState(y=jnp.zeros((N_LEGS, 3), k.dtype))


def spring_damper_controller(cfg: SpringDamperConfig = SpringDamperConfig()) -> Controller:
    """The spring-damper baseline as a :class:`Controller` (params :class:`SpringDamperParams`)."""

    def step(params, state, obs: Obs, dt_s):
        k, d = _stack(params)
        decay, gain = _filters.first_order_zoh(k, d, dt_s)
        y = decay * state.y + gain * (obs.wrench - obs.wrench_des)
        y = jnp.clip(y, -cfg.limits.astype(y.dtype), cfg.limits.astype(y.dtype))
        return y, SpringDamperState(y=y)

    return Controller(init=spring_damper_init, step=step)
