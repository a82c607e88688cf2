"""Riccati solvers in pure JAX: jit-able, differentiable, GPU friendly.

No eigen-decompositions (``jnp.linalg.eig`` has no GPU kernel): the discrete
algebraic Riccati equation is solved by the structure-preserving doubling
algorithm (SDA), the continuous one by the matrix sign function of the
Hamiltonian (scaled Newton iteration).  Both run a fixed number of iterations,
so reverse- and forward-mode derivatives go straight through the loop.
"""
from __future__ import annotations

import jax.numpy as jnp
from jax import lax

DARE_DOUBLING_STEPS = 40
CARE_SIGN_STEPS = 60


def solve_discrete_are(a, b, q, r, steps: int = DARE_DOUBLING_STEPS):
    """Stabilizing solution X of A'XA - X - A'XB (R + B'XB)^-1 B'XA + Q = 0.

    Structure-preserving doubling (Chu, Fan, Lin 2005): with G = B R^-1 B',
    A_{k+1} = A_k (I + G_k H_k)^-1 A_k,
    G_{k+1} = G_k + A_k (I + G_k H_k)^-1 G_k A_k',
    H_{k+1} = H_k + A_k' H_k (I + G_k H_k)^-1 A_k, and H_k -> X quadratically.
    """
    n = a.shape[0]
    eye = jnp.eye(n, dtype=a.dtype)
    g = b @ jnp.linalg.solve(r, b.T)

    def body(carry, _):
        ak, gk, hk = carry
        w = eye + gk @ hk
        w_inv_a = jnp.linalg.solve(w, ak)
        w_inv_g = jnp.linalg.solve(w, gk)
        a_next = ak @ w_inv_a
        g_next = gk + ak @ w_inv_g @ ak.T
        h_next = hk + ak.T @ hk @ w_inv_a
        return (a_next, 0.5 * (g_next + g_next.T), 0.5 * (h_next + h_next.T)), None

    (_, _, x), _ = lax.scan(body, (a, g, 0.5 * (q + q.T)), None, length=steps)
    return x


def solve_continuous_are(a, b, q, r, steps: int = CARE_SIGN_STEPS):
    """Stabilizing solution X of A'X + XA - XBR^-1B'X + Q = 0.

    Matrix sign function of the Hamiltonian H = [[A, -G], [-Q, -A']] by the
    determinant-scaled Newton iteration Z <- (cZ + Z^-1 / c) / 2; then X solves
    [[W12], [W22 + I]] X = -[[W11 + I], [W21]] in the least-squares sense
    (Roberts 1971, Byers 1987).
    """
    n = a.shape[0]
    g = b @ jnp.linalg.solve(r, b.T)
    q = 0.5 * (q + q.T)
    ham = jnp.block([[a, -g], [-q, -a.T]])
    # Balance the scale: stiff DSD settings give entries spanning 1e-4 .. 1e6.
    def body(z, _):
        z_inv = jnp.linalg.inv(z)
        _, logdet = jnp.linalg.slogdet(z)
        c = jnp.exp(-logdet / (2 * n))
        c = jnp.where(jnp.isfinite(c), c, 1.0)
        return 0.5 * (c * z + z_inv / c), None

    w, _ = lax.scan(body, ham, None, length=steps)
    eye = jnp.eye(n, dtype=a.dtype)
    lhs = jnp.concatenate([w[:n, n:], w[n:, n:] + eye], axis=0)
    rhs = -jnp.concatenate([w[:n, :n] + eye, w[n:, :n]], axis=0)
    x = jnp.linalg.lstsq(lhs, rhs)[0]
    return 0.5 * (x + x.T)


def discretize_zoh(a, b, dt: float):
    """Exact zero-order-hold discretization via the block matrix exponential."""
    n, m = b.shape
    blk = jnp.zeros((n + m, n + m), dtype=a.dtype)
    blk = blk.at[:n, :n].set(a * dt).at[:n, n:].set(b * dt)
    e = jax_expm(blk)
    return e[:n, :n], e[:n, n:]


def jax_expm(m):
    # Imported lazily: jax.scipy pulls in more than the solvers need.
    from jax.scipy.linalg import expm

    return expm(m)
