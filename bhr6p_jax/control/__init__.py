"""Ankle-level controllers of the hierarchical strategy (paper Sec. II-IV).

Every controller is ``Controller(init, step)`` over parameter and state pytrees
(:mod:`bhr6p_jax.control.base`); the composition of Fig. 2 is
:func:`hierarchy_controller`.
"""
from bhr6p_jax.control.balance import (
    BalanceAxisParams,
    BalanceConfig,
    BalanceParams,
    balance_controller,
    balance_gains,
    balance_model,
    default_balance_params,
    foot_zmp,
)
from bhr6p_jax.control.base import ADJUSTMENT_SHAPE, N_LEGS, Controller, Obs
from bhr6p_jax.control.baselines import position_controller
from bhr6p_jax.control.dsd import (
    AdmittanceConfig,
    AdmittanceParams,
    DsdParams,
    compliance_controller,
    dc_compliance,
    default_compliance_params,
    default_holding_params,
    dsd_gains,
    dsd_model,
    dsd_step_response,
    holding_controller,
)
from bhr6p_jax.control.fuzzy import FuzzyConfig, FuzzyParams, default_fuzzy_params, transition
from bhr6p_jax.control.hierarchy import (
    HierarchyConfig,
    HierarchyParams,
    default_hierarchy_params,
    hierarchy_controller,
    hierarchy_step_with_info,
)
from bhr6p_jax.control.lqr import lqr_continuous, lqr_discrete
from bhr6p_jax.control.params import BOUNDS, flatten_dotted, replace_dotted
from bhr6p_jax.control.spring_damper import (
    SpringDamperConfig,
    SpringDamperParams,
    default_spring_damper_params,
    spring_damper_controller,
)
