"""Dotted names for the leaves of controller parameter pytrees, and their bounds.

``flatten_dotted(HierarchyParams)`` gives names such as ``holding.z.k1``,
``holding.z.q`` (a (3,) leaf), ``balance.pitch.t_s``, ``fuzzy.h_breakpoints``;
``replace_dotted`` writes values back by name.  :data:`BOUNDS` gives, for every
leaf of the default :class:`~bhr6p_jax.control.hierarchy.HierarchyParams`, a search
range ``(lo, hi, scale)`` with ``scale`` "log" (sample/tune ``log(value)``) or
"linear"; ``lo``/``hi`` are floats or tuples with one entry per element of a
vector leaf.  Log ranges span about one decade around the defaults for the DSD
springs and dampers (keeping the paper's ratios reachable) and two decades for the
LQR weights.  Only ratios ``q/r`` matter to an LQR gain, so tuning ``q`` with ``r``
fixed loses nothing.  The ``vsa.*`` entries cover the fields of
:class:`~bhr6p_jax.control.vsa.VsaParams` (one decade around its defaults; only
the ratios of the five gains matter there too).  The clamps (``holding.clamp_z_m``,
``compliance.clamp_angle_rad``, ``vsa.clamp_z_m``, ...) are linear ranges from 5 mm /
1 deg to 8 cm / 20 deg; those of the summed adjustment (``clamp.z_m``,
``clamp.angle_rad``) from 1 cm / 0.05 rad to 12 cm / 0.5 rad.  The ``stabilizer.*`` entries
are multipliers of the walking stabilizer's configured gains
(:class:`~bhr6p_jax.control.stabilizer.StabilizerGains`), which only ``hierarchical`` runs.
"""
from __future__ import annotations

import difflib
from typing import Any, Mapping

import jax.numpy as jnp
import numpy as np


def _is_namedtuple(node) -> bool:
    return isinstance(node, tuple) and hasattr(node, "_fields")


def _children(node):
    if _is_namedtuple(node):
        return [(name, getattr(node, name)) for name in node._fields]
    if isinstance(node, Mapping):
        return [(str(k), v) for k, v in node.items()]
    if isinstance(node, (tuple, list)):
        return [(str(i), v) for i, v in enumerate(node)]
    return None


def flatten_dotted(params, prefix: str = "") -> dict[str, Any]:
    """``{dotted_name: leaf}`` in tree order; empty containers contribute nothing."""
    children = _children(params)
    if children is None:
        return {prefix: params}
    out: dict[str, Any] = {}
    for name, child in children:
        out.update(flatten_dotted(child, f"{prefix}.{name}" if prefix else name))
    return out


def _rebuild(node, prefix: str, updates: Mapping[str, Any]):
    children = _children(node)
    if children is None:
        if prefix not in updates:
            return node
        leaf = jnp.asarray(node)
        value = jnp.asarray(updates[prefix]).astype(leaf.dtype)
        if value.shape[value.ndim - leaf.ndim:] != leaf.shape or value.ndim < leaf.ndim:
            raise ValueError(
                f"parameter {prefix!r} has shape {leaf.shape}; got a value of shape {value.shape} "
                "(leading batch axes are allowed, the trailing axes must match)"
            )
        return value
    new = [_rebuild(child, f"{prefix}.{name}" if prefix else name, updates) for name, child in children]
    if _is_namedtuple(node):
        return type(node)(*new)
    if isinstance(node, Mapping):
        return type(node)(zip(node.keys(), new))
    return type(node)(new)


def replace_dotted(params, updates: Mapping[str, Any]):
    """Copy of ``params`` with the named leaves replaced (values cast to the leaf dtype).

    Raises:
      ValueError: for a name that is not a leaf of ``params`` (the message names it
        and the closest known names) or a value whose trailing shape differs.
    """
    known = flatten_dotted(params)
    unknown = [k for k in updates if k not in known]
    if unknown:
        hints = {k: difflib.get_close_matches(k, list(known), n=3) for k in unknown}
        raise ValueError(
            "unknown parameter name(s): "
            + "; ".join(f"{k!r} (closest: {', '.join(hints[k]) or 'none'})" for k in unknown)
        )
    return _rebuild(params, "", updates)


def _dsd_bounds(k1, d1, k2, d2, q_lo, q_hi):
    lo, hi = 10.0**-1, 10.0**1
    return {
        "k1": (k1 * lo, k1 * hi, "log"),
        "d1": (d1 * lo, d1 * hi, "log"),
        "k2": (k2 * lo, k2 * hi, "log"),
        "d2": (d2 * lo, d2 * hi, "log"),
        "q": (q_lo, q_hi, "log"),
        "r": (0.1, 10.0, "log"),
    }


def _balance_bounds():
    return {
        "l_m": (0.6, 1.0, "linear"),
        "t_s": (0.02, 0.5, "log"),
        "q": ((3.0, 1.0, 1e-3), (3e4, 1e4, 1e3), "log"),
        "r": (0.1, 10.0, "log"),
    }


def _prefixed(prefix: str, table: Mapping[str, tuple]) -> dict[str, tuple]:
    return {f"{prefix}.{k}": v for k, v in table.items()}


_HOLD_Z = _dsd_bounds(2e6, 1500.0, 20.0, 2e4, (0.5, 5e7, 1e-3), (5e3, 5e11, 1e3))
_HOLD_ROT = _dsd_bounds(2e4, 15.0, 0.2, 200.0, (1e3, 5e7, 1e-3), (1e7, 5e11, 1e3))
_COMP_Z = _dsd_bounds(2e7, 1.5e4, 200.0, 2e5, (0.16, 2.5e8, 1e-3), (1.6e3, 2.5e12, 1e3))
_COMP_ROT = _dsd_bounds(2e5, 150.0, 2.0, 2000.0, (750.0, 2.5e8, 1e-3), (7.5e6, 2.5e12, 1e3))

# Output clamps (m, rad): from 5 mm and 1 deg, which leave the controllers almost nothing,
# to 8 cm and 20 deg, beyond a 4 cm step and the 5-deg slopes of Table II.
_CLAMP_Z = (0.005, 0.08, "linear")
_CLAMP_ANGLE = (float(np.deg2rad(1.0)), float(np.deg2rad(20.0)), "linear")

# Multipliers of the stabilizer's configured gains (``StabilizerGains``): a quarter to four times
# each, a factor the loops stay stable over on the ideal robot's flat walk; the torque low-pass
# from a quarter (3 ms at the default 12 ms) to three times.
_STABILIZER_SCALES = {
    "dcm_gain_scale": (0.25, 4.0, "log"),
    "force_difference_damping_scale": (0.25, 4.0, "log"),
    "foot_damping_gain_scale": (0.25, 4.0, "log"),
    "foot_damping_dead_band_scale": (0.25, 4.0, "log"),
    "torque_filter_scale": (0.25, 3.0, "log"),
}

BOUNDS: dict[str, tuple] = {
    **_prefixed("holding.z", _HOLD_Z),
    **_prefixed("holding.pitch", _HOLD_ROT),
    **_prefixed("holding.roll", _HOLD_ROT),
    **_prefixed("compliance.z", _COMP_Z),
    **_prefixed("compliance.pitch", _COMP_ROT),
    **_prefixed("compliance.roll", _COMP_ROT),
    **_prefixed("balance.pitch", _balance_bounds()),
    **_prefixed("balance.roll", _balance_bounds()),
    "vsa.kp1": (72.0, 7200.0, "log"),
    "vsa.kd1": (1.2, 120.0, "log"),
    "vsa.kp2": (90.0, 9000.0, "log"),
    "vsa.kd2": (6.0, 600.0, "log"),
    "vsa.m2": (0.1, 10.0, "log"),
    "vsa.clamp_z_m": _CLAMP_Z,
    "holding.clamp_z_m": _CLAMP_Z,
    "holding.clamp_angle_rad": _CLAMP_ANGLE,
    "compliance.clamp_z_m": _CLAMP_Z,
    "compliance.clamp_angle_rad": _CLAMP_ANGLE,
    "clamp.z_m": (0.01, 0.12, "linear"),
    "clamp.angle_rad": (0.05, 0.5, "linear"),
    "fuzzy.h_breakpoints": ((-0.1, 0.02, 0.15, 0.4, 0.7), (0.02, 0.15, 0.4, 0.7, 1.2), "linear"),
    "fuzzy.f_breakpoints": ((-0.1, 0.05, 0.25, 0.5, 0.8), (0.05, 0.25, 0.5, 0.8, 1.3), "linear"),
    "fuzzy.k_breakpoints": ((0.0, 0.1, 0.4, 0.6, 0.85), (0.15, 0.4, 0.6, 0.9, 1.0), "linear"),
    **_prefixed("stabilizer", _STABILIZER_SCALES),
}


def missing_bounds(params, bounds: Mapping[str, tuple] = BOUNDS) -> list[str]:
    """Names of leaves of ``params`` without an entry in ``bounds``."""
    return [name for name in flatten_dotted(params) if name not in bounds]


def clip_to_bounds(params, bounds: Mapping[str, tuple] = BOUNDS):
    """Copy of ``params`` with every bounded leaf clipped elementwise to ``[lo, hi]``."""
    leaves = flatten_dotted(params)
    updates = {}
    for name, value in leaves.items():
        if name in bounds:
            lo, hi, _ = bounds[name]
            updates[name] = jnp.clip(value, np.asarray(lo), np.asarray(hi))
    return replace_dotted(params, updates)
