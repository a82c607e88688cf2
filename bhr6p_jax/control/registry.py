"""Controllers by name, with their default parameters, for the CLI, sweeps and tuner.

``make(name)`` returns ``(controller, default_params, step_with_info)`` where
``step_with_info(params, state, obs, dt_s) -> (adjustment, state, info)`` is the
same computation as ``controller.step`` plus diagnostics to trace (or ``None``).

``paper`` is the same controller with the same parameters as ``hierarchical``: the two differ
only in the engine, which runs the loops beyond the paper (``engine.stabilizer``,
``engine.heading``) for ``hierarchical`` alone (:func:`bhr6p_jax.sim.engine.for_controller`).
"""
from __future__ import annotations

import numpy as np

from bhr6p_jax.control import hierarchy, params as params_lib
from bhr6p_jax.control.baselines import position_controller
from bhr6p_jax.control.spring_damper import default_spring_damper_params, spring_damper_controller

NAMES = ("hierarchical", "paper", "spring_damper", "position")
HIERARCHY_NAMES = ("hierarchical", "paper")
"""The names that run the hierarchy: they take its dotted parameter overrides."""


def make(name: str):
    if name in HIERARCHY_NAMES:
        cfg = hierarchy.HierarchyConfig()
        return (
            hierarchy.hierarchy_controller(cfg),
            hierarchy.default_hierarchy_params(cfg),
            hierarchy.hierarchy_step_with_info(cfg),
        )
    if name == "spring_damper":
        return spring_damper_controller(), default_spring_damper_params(), None
    if name == "position":
        return position_controller(), (), None
    raise ValueError(f"unknown controller {name!r} (known: {', '.join(NAMES)})")


def describe() -> list[dict]:
    """Every tunable leaf of the hierarchical controller: name, default, bounds, scale."""
    defaults = params_lib.flatten_dotted(hierarchy.default_hierarchy_params())
    rows = []
    for name, value in defaults.items():
        lo, hi, scale = params_lib.BOUNDS[name]
        v = np.asarray(value)
        lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
        rows.append(
            {
                "name": name,
                "default": v.tolist(),
                "low": float(lo_a.min()) if lo_a.ndim else float(lo_a),
                "high": float(hi_a.max()) if hi_a.ndim else float(hi_a),
                "scale": scale,
                "shape": list(v.shape),
            }
        )
    return rows
