"""Linear-quadratic regulator gains in pure JAX (jit-, vmap- and grad-able).

The controllers of the paper get their feedback gains from LQR on small
continuous models: the DSD model of Eq. (1) for Holding and Compliance
(Eq. 2-4) and the lagged static pendulum of Eq. (16) for Balance (Eq. 17).
Both Riccati equations are solved by :mod:`bhr6p_jax.linalg`; this module adds
the gain formulas and a symplectic diagonal balancing of the problem.

Derivatives: with ``refine_steps > 0`` the Riccati solver's output is held out of
differentiation and the gradient flows only through the Newton refinement steps.
A Newton step has zero derivative with respect to its incoming iterate at the
solution, so this is the implicit-function derivative of the Riccati solution
(exact up to the remaining iteration error), and much cheaper to compile than
differentiating through the solver's fixed iterations.

Why balancing: the DSD model with the paper's numbers (K1 = 2e6 N/m,
D1 = 1500 N s/m, ...) has entries from 1 to 2e6 in ``A`` and weights from 1e-2
to 1e8 in ``Q``; the sign-function CARE solver loses two to three digits in
float32 on the raw problem.  The state change ``x = D x~`` (``D`` diagonal,
positive) maps the problem to ``A~ = D^-1 A D``, ``B~ = D^-1 B``,
``Q~ = D Q D`` with the same gain ``k = k~ D^-1``; ``D`` is picked by a few
Osborne-type sweeps that equalize, for every state, the Hamiltonian entries that
grow with ``d_i`` and those that shrink with it.  Since the gain does not depend
on ``D`` mathematically, ``D`` is held out of differentiation
(``lax.stop_gradient``) and the derivative is still exact.
"""
from __future__ import annotations

import jax.numpy as jnp
from jax import lax

from bhr6p_jax.linalg import solve_continuous_are, solve_discrete_are

BALANCE_SWEEPS = 8
REFINE_STEPS = 4
_SCALE_LIMIT = 1e12


def _as_matrix(r):
    r = jnp.asarray(r)
    return r.reshape(1, 1) if r.ndim < 2 else r


def balancing_scale(a, b, q, r, sweeps: int = BALANCE_SWEEPS):
    """Diagonal state scaling ``d`` (shape (n,)) that balances the LQR Hamiltonian.

    For ``H = [[A, -G], [-Q, -A']]`` with ``G = B R^-1 B'`` and ``T = diag(D, D^-1)``,
    ``T^-1 H T`` has entries ``A_ij d_j/d_i``, ``G_ij/(d_i d_j)``, ``Q_ij d_i d_j``.
    Each sweep sets ``d_i^2 = (sum_j!=i |A_ij| d_j + sum_j |G_ij|/d_j)
    / (sum_j!=i |A_ji|/d_j + sum_j |Q_ij| d_j)``.  A fixed number of sweeps keeps it
    jit-friendly; the result is used under ``stop_gradient``.
    """
    a, b, q, r = (lax.stop_gradient(jnp.asarray(v)) for v in (a, b, q, _as_matrix(r)))
    n = a.shape[0]
    abs_a = jnp.abs(a) * (1.0 - jnp.eye(n, dtype=a.dtype))
    abs_g = jnp.abs(b @ jnp.linalg.solve(r, b.T))
    abs_q = jnp.abs(q)
    tiny = jnp.finfo(a.dtype).tiny ** 0.5

    def sweep(d, _):
        for i in range(n):
            shrink = abs_a[i] @ d + abs_g[i] @ (1.0 / d)
            grow = abs_a[:, i] @ (1.0 / d) + abs_q[i] @ d
            di = jnp.sqrt((shrink + tiny) / (grow + tiny))
            d = d.at[i].set(jnp.clip(di, 1.0 / _SCALE_LIMIT, _SCALE_LIMIT))
        return d, None

    d, _ = lax.scan(sweep, jnp.ones((n,), a.dtype), None, length=sweeps)
    return lax.stop_gradient(d)


def _lyapunov(ac, c):
    """X with Ac' X + X Ac + C = 0 (Kronecker form; n is small here)."""
    n = ac.shape[0]
    eye = jnp.eye(n, dtype=ac.dtype)
    op = jnp.kron(eye, ac.T) + jnp.kron(ac.T, eye)
    x = jnp.linalg.solve(op, -c.reshape(-1)).reshape(n, n)
    return 0.5 * (x + x.T)


def _stein(ac, c):
    """X with Ac' X Ac - X + C = 0 (Kronecker form)."""
    n = ac.shape[0]
    op = jnp.kron(ac.T, ac.T) - jnp.eye(n * n, dtype=ac.dtype)
    x = jnp.linalg.solve(op, -c.reshape(-1)).reshape(n, n)
    return 0.5 * (x + x.T)


def _keep_finite(new, old):
    return jnp.where(jnp.all(jnp.isfinite(new)), new, old)


def _balanced(a, b, q, r, balance):
    d = balancing_scale(a, b, q, r) if balance else jnp.ones((a.shape[0],), a.dtype)
    return a * d[None, :] / d[:, None], b / d[:, None], q * d[:, None] * d[None, :], d


def lqr_continuous(a, b, q, r, balance: bool = True, refine_steps: int = REFINE_STEPS):
    """Continuous-time LQR gain ``k`` with ``u = -k x``.

    Minimizes ``int (x' Q x + u' R u) dt`` subject to ``x_dot = A x + B u``:
    ``k = R^-1 B' X`` with ``X`` the stabilizing solution of
    ``A'X + XA - XBR^-1B'X + Q = 0``.  Used for the gains of Eq. (4) (DSD model,
    Eq. 1) and Eq. (17) (balance model, Eq. 16).

    ``X`` comes from :func:`bhr6p_jax.linalg.solve_continuous_are` on the balanced
    problem, then ``refine_steps`` Newton-Kleinman steps (one Lyapunov solve
    each, ``(A - Bk)'X + X(A - Bk) + Q + k'Rk = 0``) polish it: in float32 this
    brings the stiff DSD gains from 1e-1 to about 1e-4 relative error.  The
    Lyapunov solve uses the n^2 x n^2 Kronecker form, meant for the small models
    of this package (n <= ~8).

    Args:
      a: (n, n) state matrix.
      b: (n, m) input matrix.
      q: (n, n) state weight, symmetric positive semi-definite.
      r: (m, m) input weight, positive definite (a scalar is accepted for m = 1).
      balance: apply the symplectic diagonal balancing of the module docstring.
      refine_steps: Newton-Kleinman steps after the sign-function solution.

    Returns:
      (m, n) gain matrix.
    """
    a, b, q, r = jnp.asarray(a), jnp.asarray(b), jnp.asarray(q), _as_matrix(r)
    at, bt, qt, d = _balanced(a, b, q, r, balance)
    x = solve_continuous_are(at, bt, qt, r)
    if refine_steps:
        x = lax.stop_gradient(x)
    k = jnp.linalg.solve(r, bt.T @ x)
    for _ in range(refine_steps):
        x = _lyapunov(at - bt @ k, qt + k.T @ r @ k)
        k = _keep_finite(jnp.linalg.solve(r, bt.T @ x), k)
    return k / d[None, :]


def lqr_discrete(a, b, q, r, balance: bool = True, refine_steps: int = REFINE_STEPS):
    """Discrete-time LQR gain ``k`` with ``u_k = -k x_k``.

    Minimizes ``sum (x' Q x + u' R u)`` subject to ``x_{k+1} = A x_k + B u_k``:
    ``k = (R + B'XB)^-1 B'XA`` with ``X`` the stabilizing solution of the
    discrete algebraic Riccati equation, from
    :func:`bhr6p_jax.linalg.solve_discrete_are` (doubling) and then
    ``refine_steps`` Hewer steps (one Stein solve each,
    ``(A - Bk)'X(A - Bk) - X + Q + k'Rk = 0``).

    Args and returns as :func:`lqr_continuous`.
    """
    a, b, q, r = jnp.asarray(a), jnp.asarray(b), jnp.asarray(q), _as_matrix(r)
    at, bt, qt, d = _balanced(a, b, q, r, balance)
    x = solve_discrete_are(at, bt, qt, r)
    if refine_steps:
        x = lax.stop_gradient(x)

    def gain(x):
        return jnp.linalg.solve(r + bt.T @ x @ bt, bt.T @ x @ at)

    k = gain(x)
    for _ in range(refine_steps):
        x = _stein(at - bt @ k, qt + k.T @ r @ k)
        k = _keep_finite(gain(x), k)
    return k / d[None, :]
