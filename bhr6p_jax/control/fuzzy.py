"""Control transition: Mamdani fuzzy system ``(K_H, K_C) = fuzzy(H, F)`` (Eq. 18, Table I).

**Inputs, normalized.**  ``h = H / foot_lift_m`` (H: planned ankle height above the
stance level, m) and ``f = F_des_z / weight`` (desired vertical foot force over
the robot weight m g).  Output ``K_H`` in [0, 1]; ``K_C = 1 - K_H``.

**Sets.**  Five terms per variable, given by their centres (``FuzzyParams``):
H: LB LS Md HS HB (low-big ... high-big); F and K_H: SB SS Md BS BB (very small
... very big).  Inner terms are triangles from the previous to the next centre;
the first and last terms are shoulders (membership 1 beyond their centre).
Memberships of one variable therefore sum to 1 everywhere.  Centres are sorted
before use, so any vector gives valid sets; keep them increasing for the term
names to mean what they say.

**Inference.**  ``inference="product"`` (default): rule firing ``mu_F * mu_H``,
implication by scaling the output set (Larsen); ``inference="min"``: firing
``min(mu_F, mu_H)``, implication by clipping (classic Mamdani).  Aggregation by
``max``, centroid defuzzification on a fixed grid of ``grid_points`` over [0, 1]
with the exact area/moment of the piecewise-linear sampled membership (the same
quadrature as scikit-fuzzy's ``centroid``).  Everything is built from ``min``,
``max``, ``clip`` and arithmetic: differentiable almost everywhere with respect
to the inputs and to all breakpoints.  Why product by default: Table I is
monotone (K_H non-decreasing in H, non-increasing in F) and with the default sets
the product surface is monotone to float precision, while min/clip inference has
small reversals (up to ~0.01 in K_H between neighbouring grid points), a known
property of centroid defuzzification of clipped sets; product is also smoother
for gradients.  The output sets are sampled on the grid, so the centroid is
piecewise smooth in ``k_breakpoints`` with kinks where a breakpoint crosses a grid
point (every 0.01 with 101 points; the defaults sit on such points): the gradient
there is one of the one-sided derivatives.

**Rescaling.**  A centroid never reaches the ends of the universe (one shoulder
set alone has its centroid inside it), so with ``rescale=True`` (default) the
raw centroid ``c`` is mapped affinely so that the centroid of SB alone gives
0 and that of BB alone gives 1: ``K_H = clip((c - c_SB)/(c_BB - c_SB), 0, 1)``.
A fully support-like state then gives ``K_H = 0`` exactly (no swing-group action on
a support leg) and mid-swing gives ``K_H = 1``.  :func:`centroid_surface` returns
the raw Mamdani value.

**Table I** (rows F, columns H), as ``RULES[f_term, h_term] = k_term``::

    F\\H  LB  LS  Md  HS  HB
    SB   Md  BS  BS  BB  BB
    SS   Md  Md  BS  BB  BB
    Md   SS  Md  BS  BS  BB
    BS   SB  SS  Md  BS  BB
    BB   SB  SS  Md  BS  BB

**Defaults.**  h centres (0, 0.1, 0.3, 0.6, 1.0): the foot is LB on the ground
and HB at full lift; f centres (0, 0.15, 0.4, 0.7, 1.0): SB unloaded, BB carrying
the whole weight; K_H centres (0, 0.25, 0.5, 0.75, 1).  Single support gives
K_H = 0, mid-swing 1, an unloaded foot at ground level 0.5, double support with
half the weight about 0.18.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

N_TERMS = 5
H_TERMS = ("LB", "LS", "Md", "HS", "HB")
F_TERMS = ("SB", "SS", "Md", "BS", "BB")
K_TERMS = F_TERMS
_SB, _SS, _MD, _BS, _BB = range(N_TERMS)
RULES = np.array(
    [
        [_MD, _BS, _BS, _BB, _BB],
        [_MD, _MD, _BS, _BB, _BB],
        [_SS, _MD, _BS, _BS, _BB],
        [_SB, _SS, _MD, _BS, _BB],
        [_SB, _SS, _MD, _BS, _BB],
    ]
)
_MIN_WIDTH = 1e-6


class FuzzyParams(NamedTuple):
    """Term centres (5,) each: h on H/foot_lift, f on F_des_z/weight, k on K_H."""

    h_breakpoints: jnp.ndarray
    f_breakpoints: jnp.ndarray
    k_breakpoints: jnp.ndarray


@dataclass(frozen=True)
class FuzzyConfig:
    """foot_lift_m: H normalization (m); grid_points: output grid size;
    inference: "product" (Larsen) or "min" (Mamdani); rescale: see module docstring."""

    foot_lift_m: float = 0.05
    grid_points: int = 101
    inference: str = "product"
    rescale: bool = True

    def __post_init__(self):
        if self.inference not in ("min", "product"):
            raise ValueError(f"inference must be 'min' or 'product', got {self.inference!r}")


def default_fuzzy_params() -> FuzzyParams:
    f = lambda v: jnp.asarray(v, dtype=jnp.result_type(float))  # noqa: E731
    return FuzzyParams(
        h_breakpoints=f((0.0, 0.1, 0.3, 0.6, 1.0)),
        f_breakpoints=f((0.0, 0.15, 0.4, 0.7, 1.0)),
        k_breakpoints=f((0.0, 0.25, 0.5, 0.75, 1.0)),
    )


def memberships(x, centres):
    """Memberships (..., 5) of ``x`` (...) in the shoulder/triangle sets with these centres."""
    c = jnp.sort(centres)
    width = jnp.maximum(c[1:] - c[:-1], _MIN_WIDTH)
    x = jnp.asarray(x)[..., None]
    one = jnp.ones_like(x)
    rise = jnp.concatenate([one, (x - c[:-1]) / width], axis=-1)
    fall = jnp.concatenate([(c[1:] - x) / width, one], axis=-1)
    return jnp.clip(jnp.minimum(rise, fall), 0.0, 1.0)


def _centroid(grid, mu):
    """Centroid of a piecewise-linear membership sampled on ``grid`` (exact per segment)."""
    x1, x2, y1, y2 = grid[:-1], grid[1:], mu[..., :-1], mu[..., 1:]
    dx = x2 - x1
    area = jnp.sum(0.5 * dx * (y1 + y2), axis=-1)
    moment = jnp.sum(dx / 6.0 * (x1 * (2 * y1 + y2) + x2 * (y1 + 2 * y2)), axis=-1)
    return moment / jnp.maximum(area, jnp.finfo(mu.dtype).tiny)


def output_grid(cfg: FuzzyConfig, dtype=None):
    return jnp.linspace(0.0, 1.0, cfg.grid_points, dtype=dtype or jnp.result_type(float))


def term_activation(params: FuzzyParams, h, f, cfg: FuzzyConfig):
    """Activation (..., 5) of each K_H term: max over the rules of Table I that conclude it."""
    mu_h = memberships(h, params.h_breakpoints)
    mu_f = memberships(f, params.f_breakpoints)
    if cfg.inference == "min":
        firing = jnp.minimum(mu_f[..., :, None], mu_h[..., None, :])
    else:
        firing = mu_f[..., :, None] * mu_h[..., None, :]
    onehot = jnp.asarray(RULES[..., None] == np.arange(N_TERMS), firing.dtype)  # (5, 5, 5)
    return jnp.max(firing[..., None] * onehot, axis=(-3, -2))


def _aggregate(alpha, mu_out, cfg: FuzzyConfig):
    if cfg.inference == "min":
        clipped = jnp.minimum(alpha[..., :, None], mu_out)
    else:
        clipped = alpha[..., :, None] * mu_out
    return jnp.max(clipped, axis=-2)


def centroid_surface(params: FuzzyParams, h, f, cfg: FuzzyConfig = FuzzyConfig()):
    """Raw Mamdani centroid of Table I at normalized ``(h, f)`` (any broadcastable shapes)."""
    h, f = jnp.broadcast_arrays(jnp.asarray(h), jnp.asarray(f))
    grid = output_grid(cfg, jnp.result_type(h.dtype, params.k_breakpoints.dtype, float))
    mu_out = jnp.moveaxis(memberships(grid, params.k_breakpoints), -1, 0)  # (5, G)
    alpha = term_activation(params, h, f, cfg)
    return _centroid(grid, _aggregate(alpha, mu_out, cfg))


def transition(params: FuzzyParams, h, f, cfg: FuzzyConfig = FuzzyConfig()):
    """``K_H`` (Eq. 18) at normalized ``h = H/foot_lift``, ``f = F_des_z/weight``; K_C = 1 - K_H."""
    c = centroid_surface(params, h, f, cfg)
    if not cfg.rescale:
        return c
    grid = output_grid(cfg, c.dtype)
    mu_out = memberships(grid, params.k_breakpoints)  # (G, 5)
    c_lo = _centroid(grid, mu_out[:, 0])
    c_hi = _centroid(grid, mu_out[:, -1])
    return jnp.clip((c - c_lo) / (c_hi - c_lo), 0.0, 1.0)


def transition_weights(
    params: FuzzyParams, height_m, force_n, weight_n, cfg: FuzzyConfig = FuzzyConfig()
):
    """``(K_H, K_C)`` from physical inputs: planned ankle height (m), desired Fz (N), weight (N)."""
    k_h = transition(params, height_m / cfg.foot_lift_m, force_n / weight_n, cfg)
    return k_h, 1.0 - k_h

