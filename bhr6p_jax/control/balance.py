"""Balance Controller: ZMP tracking by the ankle angle of the support foot (Eq. 13-17).

**Model (Eq. 13-16, sign of Lambda[0,0] corrected as in the specification).**  A static
inverted pendulum of height ``L`` (CoM height, m) puts the ZMP at
``P = L sin(q)`` in the ankle frame, so ``P_calc = (L^2/g) q_ddot`` (Eq. 14); a
first-order lag ``T`` (s) separates the real from the calculated ZMP (Eq. 15).  With
``chi = [P_real, Delta q, Delta q_dot]`` and ``u = Delta q_ddot``::

    P_real_dot = -P_real / T + L^2/(g T) u,    Delta q_ddot = u           (Eq. 16)
    u = -k1 P_real - k2 Delta q - k3 Delta q_dot                          (Eq. 17)

with ``[k1 k2 k3]`` the continuous LQR gain for ``Q = diag(q)``, ``R = r``.
``q`` is the lean of the leg over the foot, positive toward the ZMP axis: pitch
lean toward +x for ``p_x``, roll lean toward +y for ``p_y``.

**Input.**  ``P_real`` = measured per-foot ZMP minus desired per-foot ZMP, both from
the wrench about the ankle point: ``p_x = -tau_y/Fz``, ``p_y = tau_x/Fz``.  Where
``Fz`` is below ``min_force_n`` the quotient is replaced by ``tau Fz/min_force_n^2``,
which is continuous and goes to 0 with the load (an unloaded foot has no ZMP);
the result is clipped to ``zmp_limit_m``.

**Output sign.**  With the foot flat on the ground, rotating it by ``+dpitch``
relative to the leg (toe down) tilts the leg back by ``dpitch``, and ``+droll``
tilts it toward +y.  So the leans are ``q_pitch = -dpitch`` and
``q_roll = +droll``: a forward ZMP error (``p_x > 0``) gives ``dpitch > 0`` in
steady state (the body leans back and pulls the ZMP back), a leftward error
(``p_y > 0``) gives ``droll < 0``.  This is opposite to Compliance (a heel-loaded
foot makes Compliance turn the toe down and Balance turn it up), which is the
paradox of Sec. III-C: Balance is designed slower and larger, so Compliance
absorbs first and Balance takes over.

**Defaults** (L = 0.8 m, T = 0.1 s, q = (100, 30, 10), r = 1):
k = [2.05, 5.48, 4.73], over-damped, DC ``k1/k2`` = 0.37 rad/m (0.21 deg
per cm of ZMP error); its step response is tens of times slower than
Compliance's (``tests/test_control.py``).  Balance is slow and acts on what persists
(a tilting ground, a leaning body), Compliance on what is sudden.
Why so gentle: on the real robot an ankle rotation moves the ZMP at once
through the body's acceleration, ``P ~ -L dq + (L^2/g) dq_ddot``, with no lag.
The closed loop then has a high-frequency loop gain ``(L^2/g) k1`` of positive
sign, which must stay well below one: on flat ground the walk fell with
weights whose loop gain was above one, and with weights whose loop gain was
a third, but not with the defaults', 0.13 (``benchmarks/RESULTS.md``, "Which
parts of the hierarchy matter").  Clamp 0.26 rad (15 deg), since a tilted
ground needs ankle angles beyond the +-5 deg of the compliance clamps.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp

from bhr6p_jax.control import _filters
from bhr6p_jax.control.base import N_LEGS, Controller, Obs
from bhr6p_jax.control.lqr import lqr_continuous

GRAVITY_M_S2 = 9.81
# Steady state adjustment = sign * (k1/k2) * P for [pitch from p_x, roll from p_y]:
# dpitch = -q_pitch, droll = +q_roll, and the LQR drives q opposite to P.
_OUTPUT_SIGN = (1.0, -1.0)


class BalanceAxisParams(NamedTuple):
    """l_m: pendulum (CoM) height L (m); t_s: ZMP lag T (s);
    q: (3,) LQR weights on ``[P_real (m), Delta q (rad), Delta q_dot (rad/s)]``; r: ()."""

    l_m: jnp.ndarray
    t_s: jnp.ndarray
    q: jnp.ndarray
    r: jnp.ndarray


class BalanceParams(NamedTuple):
    pitch: BalanceAxisParams
    roll: BalanceAxisParams


class BalanceState(NamedTuple):
    """gains (2, 3): ``[k1, k2, k3]`` for pitch, roll; y, y_dot (2 legs, 2): dpitch,
    droll adjustment and rate."""

    gains: jnp.ndarray
    y: jnp.ndarray
    y_dot: jnp.ndarray


@dataclass(frozen=True)
class BalanceConfig:
    clamp_angle_rad: float = 0.26
    min_force_n: float = 20.0
    zmp_limit_m: float = 0.2


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def balance_axis_params(l_m=0.8, t_s=0.1, q=(100.0, 30.0, 10.0), r=1.0) -> BalanceAxisParams:
    return BalanceAxisParams(_f(l_m), _f(t_s), _f(q), _f(r))


def default_balance_params() -> BalanceParams:
    return BalanceParams(pitch=balance_axis_params(), roll=balance_axis_params())


def balance_model(p: BalanceAxisParams, gravity_m_s2: float = GRAVITY_M_S2):
    """``(Lambda, E)`` of Eq. (16) for ``chi = [P_real, Delta q, Delta q_dot]``; Lambda[0,0] = -1/T."""
    zero, one = jnp.zeros_like(p.t_s), jnp.ones_like(p.t_s)
    lam = jnp.stack(
        [
            jnp.stack([-1.0 / p.t_s, zero, zero]),
            jnp.stack([zero, zero, one]),
            jnp.stack([zero, zero, zero]),
        ]
    )
    e = jnp.stack([p.l_m**2 / (gravity_m_s2 * p.t_s), zero, one])[:, None]
    return lam, e


def balance_gains(p: BalanceAxisParams):
    """``[k1, k2, k3]`` of Eq. (17): k1 in rad/(m s^2), k2 in 1/s^2, k3 in 1/s."""
    lam, e = balance_model(p)
    return lqr_continuous(lam, e, jnp.diag(p.q), p.r)[0]


def foot_zmp(wrench, min_force_n: float = 20.0, limit_m: float = 0.2):
    """Per-foot ZMP ``[p_x, p_y]`` (m, foot frame, about the ankle point) from ``[Fz, tau_y, tau_x]``.

    ``p_x = -tau_y/Fz``, ``p_y = tau_x/Fz``; guarded below ``min_force_n`` and clipped
    to ``±limit_m`` (see module docstring).  ``wrench`` (..., 3) -> (..., 2).
    """
    fz = wrench[..., 0]
    loaded = fz >= min_force_n
    inv = jnp.where(
        loaded, 1.0 / jnp.where(loaded, fz, 1.0), jnp.maximum(fz, 0.0) / min_force_n**2
    )
    p = jnp.stack([-wrench[..., 1] * inv, wrench[..., 2] * inv], axis=-1)
    return jnp.clip(p, -limit_m, limit_m)


def zmp_error(obs: Obs, cfg: "BalanceConfig"):
    """(2 legs, 2) measured minus desired per-foot ZMP (m)."""
    meas = foot_zmp(obs.wrench, cfg.min_force_n, cfg.zmp_limit_m)
    des = foot_zmp(obs.wrench_des, cfg.min_force_n, cfg.zmp_limit_m)
    return meas - des


def balance_init(params: BalanceParams) -> BalanceState:
    stacked = jax.tree.map(lambda *axes: jnp.stack(axes), params.pitch, params.roll)
    gains = jax.vmap(balance_gains)(stacked)
    zeros = jnp.zeros((N_LEGS, 2), gains.dtype)
    return BalanceState(gains=gains, y=zeros, y_dot=zeros)


def balance_update(state: BalanceState, p_error, dt_s, cfg: "BalanceConfig"):
    """One exact step of Eq. (17) for both legs.

    Args:
      p_error: (2, 2) ZMP error ``[p_x, p_y]`` per leg (m).

    Returns:
      ``(adjustment (2, 3) = [0, dpitch, droll], state)``.
    """
    g = state.gains
    phi, gamma = _filters.companion_zoh(g[:, 1], g[:, 2], dt_s)
    w = jnp.asarray(_OUTPUT_SIGN, g.dtype) * g[:, 0] * p_error
    y, v = _filters.second_order_update(state.y, state.y_dot, w, phi, gamma)
    y, v = _filters.clamp_with_antiwindup(y, v, jnp.asarray(cfg.clamp_angle_rad, y.dtype))
    adj = jnp.concatenate([jnp.zeros((N_LEGS, 1), y.dtype), y], axis=1)
    return adj, BalanceState(gains=g, y=y, y_dot=v)


def balance_controller(cfg: BalanceConfig = BalanceConfig()) -> Controller:
    """Balance Controller on both legs as a :class:`Controller` (params :class:`BalanceParams`)."""

    def step(params, state, obs: Obs, dt_s):
        del params
        return balance_update(state, zmp_error(obs, cfg), dt_s, cfg)

    return Controller(init=balance_init, step=step)
