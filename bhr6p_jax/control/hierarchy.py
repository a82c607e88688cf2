"""The hierarchical controller of Fig. 2 as one :class:`Controller`.

Per leg (0 = left, 1 = right), every control period:

1. Control transition (Eq. 18): ``K_H = fuzzy(H / foot_lift, F_des_z / weight)``,
   ``K_C = 1 - K_H`` (:mod:`bhr6p_jax.control.fuzzy`).
2. Swing group: Holding (Eq. 4, :mod:`~bhr6p_jax.control.dsd`) + Vertical Step
   Adjustment (Eq. 5-12, injected component), weighted by ``K_H``.
3. Support group: Compliance (Eq. 4) + Balance (Eq. 17,
   :mod:`~bhr6p_jax.control.balance`), weighted by ``K_C``.
4. ``adjustment = K_H (holding + vsa) + K_C (compliance + balance)``, clamped to
   ``±clamp.z_m`` and ``±clamp.angle_rad`` (parameters, 0.04 m and 0.3 rad by
   default; each component has its own clamp too: ``holding.clamp_z_m``,
   ``compliance.clamp_angle_rad``, ``vsa.clamp_z_m``, ...).

**Holding lock (Sec. II-C).**  When a leg becomes support, Holding freezes its
adjustment: its state update is blended as ``lock * old + (1 - lock) * new``.
``lock="support_planned"`` (default) takes ``obs.support_planned``: Holding stays
active through an early touchdown (the plan still says swing), which is the
impact it must absorb, and freezes once the plan says the foot is down.
``lock="k_c"`` uses a ramp of the fuzzy weight,
``clip((K_C - lo)/(hi - lo), 0, 1)`` with ``(lo, hi) = lock_k_c_range``, which is
differentiable in the fuzzy breakpoints; the range starts above the K_C = 0.5 of
an unloaded foot at ground level so that Holding is free at touchdown.  The
frozen adjustment still enters weighted by ``K_H``, so it fades as the leg
takes the load and comes back when the leg lifts again (where the filter then
relaxes it to zero).

**VSA slot.**  The VSA controller is injected: ``hierarchy_controller(cfg, vsa=...)``
takes any :class:`Controller` whose step returns per leg ``[dz, 0, 0]``, with its
parameters in ``HierarchyParams.vsa`` and its state in ``HierarchyState.vsa``.
Without one, :func:`_vsa_component` supplies the VSA of
:mod:`bhr6p_jax.control.vsa` (Eq. 5-12).

All controllers run every period on both legs (their states stay continuous
across transitions); only their weights change.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax.numpy as jnp

from bhr6p_jax.control import _filters
from bhr6p_jax.control import balance as _balance
from bhr6p_jax.control import dsd as _dsd
from bhr6p_jax.control import fuzzy as _fuzzy
from bhr6p_jax.control import stabilizer as _stabilizer
from bhr6p_jax.control.base import Controller, Obs
from bhr6p_jax.control.vsa import VsaConfig, VsaParams, vsa_controller


SUM_CLAMP_Z_M = 0.04
SUM_CLAMP_ANGLE_RAD = 0.3


class SumClampParams(NamedTuple):
    """Clamp of the summed adjustment (step 4): ``z_m`` (m), ``angle_rad`` (pitch and roll)."""

    z_m: jnp.ndarray = jnp.asarray(SUM_CLAMP_Z_M)
    angle_rad: jnp.ndarray = jnp.asarray(SUM_CLAMP_ANGLE_RAD)


class HierarchyParams(NamedTuple):
    """All tunable parameters, one pytree: ``holding.z.k1``, ``balance.pitch.t_s``, ...,
    ``clamp.z_m``."""

    holding: _dsd.AdmittanceParams
    compliance: _dsd.AdmittanceParams
    vsa: Any
    balance: _balance.BalanceParams
    fuzzy: _fuzzy.FuzzyParams
    clamp: SumClampParams = SumClampParams()
    # Multipliers of the walking stabilizer's gains.  The hierarchy's step does not read them: the
    # engine does, where the stabilizer runs around it (``hierarchical``; ``paper`` carries them
    # unused), so that sweeps and the tuner move the stabilizer's gains like the paper's.
    stabilizer: _stabilizer.StabilizerGains = _stabilizer.StabilizerGains()


class HierarchyState(NamedTuple):
    holding: _dsd.AdmittanceState
    compliance: _dsd.AdmittanceState
    vsa: Any
    balance: _balance.BalanceState


@dataclass(frozen=True)
class HierarchyConfig:
    """Static configuration.

    balance, fuzzy: the components' configs (the holding lock is decided here).
    vsa: the VSA component's static config (given to its factory).
    lock: "support_planned" or "k_c" (see module docstring); lock_k_c_range: ramp.
    The clamps are parameters (:class:`SumClampParams` and the components'), so a
    sweep or the tuner can move them without a new compile.
    """

    balance: _balance.BalanceConfig = field(default_factory=_balance.BalanceConfig)
    fuzzy: _fuzzy.FuzzyConfig = field(default_factory=_fuzzy.FuzzyConfig)
    vsa: Any = None
    lock: str = "support_planned"
    lock_k_c_range: tuple[float, float] = (0.6, 0.9)

    def __post_init__(self):
        if self.lock not in ("support_planned", "k_c"):
            raise ValueError(f"lock must be 'support_planned' or 'k_c', got {self.lock!r}")


def _vsa_component(cfg: HierarchyConfig):
    """(controller, default params) of the VSA slot."""
    return vsa_controller(cfg.vsa or VsaConfig()), VsaParams()


def default_hierarchy_params(cfg: HierarchyConfig = HierarchyConfig()) -> HierarchyParams:
    return HierarchyParams(
        holding=_dsd.default_holding_params(),
        compliance=_dsd.default_compliance_params(),
        vsa=_vsa_component(cfg)[1],
        balance=_balance.default_balance_params(),
        fuzzy=_fuzzy.default_fuzzy_params(),
        clamp=SumClampParams(jnp.asarray(SUM_CLAMP_Z_M, jnp.result_type(float)),
                             jnp.asarray(SUM_CLAMP_ANGLE_RAD, jnp.result_type(float))),
        stabilizer=_stabilizer.default_stabilizer_gains(),
    )


def holding_lock(cfg: HierarchyConfig, obs: Obs, k_c):
    """(2,) lock weight of the Holding state (1 = frozen)."""
    if cfg.lock == "support_planned":
        return jnp.asarray(obs.support_planned, k_c.dtype)
    lo, hi = cfg.lock_k_c_range
    return jnp.clip((k_c - lo) / (hi - lo), 0.0, 1.0)


def hierarchy_step_with_info(
    cfg: HierarchyConfig = HierarchyConfig(), vsa: Controller | None = None
):
    """``step_with_info(params, state, obs, dt_s) -> (adjustment, state, info)``.

    ``info`` (all per leg): ``k_h`` (2,), ``k_c`` (2,), ``lock`` (2,), and the
    weighted contributions ``holding``, ``vsa``, ``compliance``, ``balance``
    (2, 3 each) whose sum is the adjustment before the final clamp.
    """
    vsa = vsa if vsa is not None else _vsa_component(cfg)[0]

    def step_with_info(params: HierarchyParams, state: HierarchyState, obs: Obs, dt_s):
        k_h, k_c = _fuzzy.transition_weights(
            params.fuzzy, obs.ankle_height_planned_m, obs.wrench_des[:, 0], obs.weight_n, cfg.fuzzy
        )
        lock = holding_lock(cfg, obs, k_c)
        force_error = obs.wrench - obs.wrench_des
        hold, hold_state = _dsd.admittance_update(state.holding, force_error, dt_s, lock)
        comp, comp_state = _dsd.admittance_update(state.compliance, force_error, dt_s)
        vsa_adj, vsa_state = vsa.step(params.vsa, state.vsa, obs, dt_s)
        bal, bal_state = _balance.balance_update(
            state.balance, _balance.zmp_error(obs, cfg.balance), dt_s, cfg.balance
        )
        wh, wc = k_h[:, None], k_c[:, None]
        info = dict(
            k_h=k_h, k_c=k_c, lock=lock,
            holding=wh * hold, vsa=wh * vsa_adj, compliance=wc * comp, balance=wc * bal,
        )
        total = info["holding"] + info["vsa"] + info["compliance"] + info["balance"]
        lim = _filters.axis_limits(params.clamp.z_m, params.clamp.angle_rad).astype(total.dtype)
        adjustment = jnp.clip(total, -lim, lim)
        new_state = HierarchyState(hold_state, comp_state, vsa_state, bal_state)
        return adjustment, new_state, info

    return step_with_info


def hierarchy_controller(
    cfg: HierarchyConfig = HierarchyConfig(), vsa: Controller | None = None
) -> Controller:
    """The full strategy of Fig. 2 as ``Controller(init, step)`` over :class:`HierarchyParams`.

    Args:
      cfg: :class:`HierarchyConfig`.
      vsa: the Vertical Step Adjustment :class:`Controller` (per leg ``[dz, 0, 0]``);
        ``None`` uses :func:`_vsa_component`.
    """
    vsa = vsa if vsa is not None else _vsa_component(cfg)[0]
    step_with_info = hierarchy_step_with_info(cfg, vsa)

    def init(params: HierarchyParams) -> HierarchyState:
        return HierarchyState(
            holding=_dsd.admittance_init(params.holding),
            compliance=_dsd.admittance_init(params.compliance),
            vsa=vsa.init(params.vsa),
            balance=_balance.balance_init(params.balance),
        )

    def step(params, state, obs: Obs, dt_s):
        adjustment, state, _ = step_with_info(params, state, obs, dt_s)
        return adjustment, state

    return Controller(init=init, step=step)

