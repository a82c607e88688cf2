"""Baselines for comparison (specification Sec. 4): pure position control and the
single spring-damper admittance of the paper's Figs. 9-10."""
from __future__ import annotations

import jax.numpy as jnp

from bhr6p_jax.control.base import ADJUSTMENT_SHAPE, Controller, Obs
from bhr6p_jax.control.spring_damper import (  # noqa: F401  (re-exported)
    SpringDamperConfig,
    SpringDamperParams,
    default_spring_damper_params,
    spring_damper_controller,
)


def position_controller() -> Controller:
    """Pure position control: zero adjustment, empty state; ``params`` is ignored (use ``()``)."""

    def init(params):
        del params
        return ()

    def step(params, state, obs: Obs, dt_s):
        del params, dt_s
        return jnp.zeros(ADJUSTMENT_SHAPE, obs.wrench.dtype), state

    return Controller(init=init, step=step)
