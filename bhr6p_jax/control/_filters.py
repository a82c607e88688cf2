"""Exact (zero-order-hold) discretization of the small filters the controllers run.

Every admittance-like controller of this package integrates, per axis, either

* a second-order filter ``y'' = -a y - b y' + w`` (Holding/Compliance, Eq. 4;
  Balance, Eq. 17), or
* a first-order filter ``d y' + k y = w`` (the single spring-damper baseline),

with the input ``w`` held constant over one control period.  The update is the
exact solution over ``dt`` (closed-form matrix exponential of the 2x2 companion
matrix, closed form for the first-order case), so stiff settings
with poles far beyond ``1/dt`` stay stable: the discrete poles are
``exp(lambda dt)``, inside the unit circle for every stable continuous pole.
"""
from __future__ import annotations

import jax.numpy as jnp


# Regimes of the closed form, in the dimensionless b*dt, a*dt^2 and disc*dt^2.
_SERIES_BT = 2.0
_SERIES_AT2 = 2.0
_NEAR_REPEATED = 0.5
_TAYLOR_TERMS = 24


def companion_zoh(a, b, dt):
    """Exact ZOH transition of ``y'' = -a y - b y' + w`` (``a > 0``, ``b >= 0``).

    With ``A = [[0, 1], [-a, -b]]``: ``exp(A t) = f0 I + f1 A`` and the held input
    enters through ``gamma = [(1 - f0)/a, f1]``, where ``f1`` is the impulse
    response of the filter and ``f0 = f1' + b f1``.  For the eigenvalues
    ``sigma +- mu`` (``sigma = -b/2``, ``mu^2 = disc = sigma^2 - a``),
    ``f1 = e^(sigma t) sinh(mu t)/mu``, ``f0 = e^(sigma t) cosh(mu t) - sigma f1``.
    Each regime is evaluated without overflow or cancellation:

    * slow (``b t <= 2`` and ``a t^2 <= 2``): Taylor series of ``f1`` in ``t``
      (``(n+2)(n+1) c_{n+2} = -a c_n - b (n+1) c_{n+1}``), so ``1 - f0 = a gamma_0``
      is summed, not subtracted;
    * near-repeated roots (``|disc| t^2 < 0.5``): series of cosh and sinh(x)/x;
    * distinct real roots: ``expm1`` of each root, the slow one as
      ``a / lambda_fast`` so stiff settings lose nothing;
    * complex roots: ``cos`` and ``sin``.

    Branches are selected with ``where`` on safe arguments, so values and
    gradients stay finite.  Why not the 3x3 block matrix exponential: in float32
    its scaling-and-squaring errs by 4e-4 at the default Compliance gains
    (``a = 1.6e5 1/s^2``) and by tens of percent at ``a = 1e7``.

    Args:
      a: (n,) position coefficients (1/s^2), > 0.
      b: (n,) velocity coefficients (1/s), >= 0.
      dt: step (s), Python float or traced scalar.

    Returns:
      ``phi`` (n, 2, 2) and ``gamma`` (n, 2) with
      ``[y, y']_{k+1} = phi [y, y']_k + gamma w_k``.
    """
    a = jnp.asarray(a)
    b = jnp.asarray(b, a.dtype)
    t = jnp.asarray(dt, a.dtype)
    bt, at2 = b * t, a * t * t
    sigma = -0.5 * b
    disc = sigma * sigma - a
    x = disc * t * t
    slow = (bt <= _SERIES_BT) & (at2 <= _SERIES_AT2)
    near = ~slow & (jnp.abs(x) < _NEAR_REPEATED)
    real = ~slow & ~near & (x > 0)
    cplx = ~(slow | near | real)

    # Slow: with d_n = c_n t^(n-1): f1 = t sum d_n, f1' = sum n d_n, gamma_0 = t^2 sum d_n/(n+1).
    bts, at2s = jnp.where(slow, bt, 0.0), jnp.where(slow, at2, 0.0)
    d_prev, d = jnp.zeros_like(bts), jnp.ones_like(bts)  # d_0, d_1
    f1_s, tdf1_s, g0_s = d, d, 0.5 * d
    for n in range(_TAYLOR_TERMS - 2):
        d_prev, d = d, -(at2s * d_prev + bts * (n + 1) * d) / ((n + 2) * (n + 1))
        f1_s, tdf1_s, g0_s = f1_s + d, tdf1_s + (n + 2) * d, g0_s + d / (n + 3)
    f1_slow = t * f1_s
    f0_slow = tdf1_s + bts * f1_s
    gamma0_slow = t * t * g0_s

    # Near-repeated roots (sigma t < -1 here, so f0 < 0.6: 1 - f0 is safe).
    xs = jnp.where(near, x, 0.0)
    cosh_x = 1.0 + xs * (1 / 2 + xs * (1 / 24 + xs * (1 / 720 + xs / 40320)))
    sinhc = 1.0 + xs * (1 / 6 + xs * (1 / 120 + xs * (1 / 5040 + xs / 362880)))
    decay = jnp.exp(sigma * t)
    f1_near = decay * t * sinhc
    f0_near = decay * (cosh_x - sigma * t * sinhc)
    df1_near = decay * (cosh_x + sigma * t * sinhc)

    # Distinct real roots lam_fast < lam_slow < 0.
    mu = jnp.sqrt(jnp.where(real, disc, 1.0))
    lam_fast = sigma - mu
    lam_slow = a / lam_fast
    em1_fast, em1_slow = jnp.expm1(lam_fast * t), jnp.expm1(lam_slow * t)
    f1_real = (em1_slow - em1_fast) / (2.0 * mu)
    f0_real = 0.5 * (2.0 + em1_slow + em1_fast) - sigma * f1_real
    df1_real = (lam_slow * (1.0 + em1_slow) - lam_fast * (1.0 + em1_fast)) / (2.0 * mu)
    one_minus_f0_real = (lam_fast * em1_slow - lam_slow * em1_fast) / (lam_slow - lam_fast)

    # Complex roots sigma +- i omega.
    omega = jnp.sqrt(jnp.where(cplx, -disc, 1.0))
    f1_cplx = decay * jnp.sin(omega * t) / omega
    f0_cplx = decay * jnp.cos(omega * t) - sigma * f1_cplx
    df1_cplx = decay * jnp.cos(omega * t) + sigma * f1_cplx

    safe_a = jnp.where(slow, 1.0, a)
    f0 = jnp.where(slow, f0_slow, jnp.where(near, f0_near, jnp.where(real, f0_real, f0_cplx)))
    f1 = jnp.where(slow, f1_slow, jnp.where(near, f1_near, jnp.where(real, f1_real, f1_cplx)))
    # phi[1, 1] = f1' = f0 - b f1, evaluated directly (the difference cancels when b is large).
    df1 = jnp.where(slow, tdf1_s, jnp.where(near, df1_near, jnp.where(real, df1_real, df1_cplx)))
    gamma0 = jnp.where(
        slow, gamma0_slow, jnp.where(real, one_minus_f0_real, 1.0 - f0) / safe_a
    )
    phi = jnp.stack([jnp.stack([f0, f1], -1), jnp.stack([-a * f1, df1], -1)], -2)
    return phi, jnp.stack([gamma0, f1], -1)


def second_order_update(y, v, w, phi, gamma):
    """Apply :func:`companion_zoh` matrices; ``y, v, w`` (..., n) broadcast over legs."""
    y_next = phi[:, 0, 0] * y + phi[:, 0, 1] * v + gamma[:, 0] * w
    v_next = phi[:, 1, 0] * y + phi[:, 1, 1] * v + gamma[:, 1] * w
    return y_next, v_next


def first_order_zoh(k, d, dt):
    """Exact ZOH of ``d y' + k y = w``: ``y_{k+1} = decay y_k + gain w_k``.

    ``decay = exp(-k dt / d)``, ``gain = (1 - decay) / k``, evaluated through
    ``expm1`` with the ``k -> 0`` limit ``gain -> dt / d`` (no 0/0).
    """
    x = k * dt / d
    small = x < 1e-6
    x_safe = jnp.where(small, 1.0, x)
    phi1 = jnp.where(small, 1.0 - 0.5 * x, -jnp.expm1(-x_safe) / x_safe)
    return jnp.exp(-x), phi1 * dt / d


def clamp_with_antiwindup(y, v, limit):
    """Clip ``y`` to ``[-limit, limit]`` and stop ``v`` where it pushes past the limit.

    Without the velocity reset the filter would keep winding outward while its
    output is saturated and answer late when the force reverses.
    """
    over = y >= limit
    under = y <= -limit
    v = jnp.where((over & (v > 0)) | (under & (v < 0)), 0.0, v)
    return jnp.clip(y, -limit, limit), v


def axis_limits(z_m, angle_rad):
    """(3,) clamp per adjustment axis ``[z_m, angle_rad, angle_rad]`` (z, pitch, roll)."""
    z = jnp.asarray(z_m)
    angle = jnp.asarray(angle_rad).astype(z.dtype)
    return jnp.stack([z, angle, angle])
