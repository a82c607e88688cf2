"""ZMP preview control on the cart-table model (Kajita et al. 2003).

Cart-table model, per horizontal axis, sampled at dt with the CoM jerk u held
over each period:

    x_{k+1} = A x_k + B u_k,     p_k = C x_k,       x = [c, c', c'']
    A = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]],   B = [dt^3/6, dt^2/2, dt]',
    C = [1, 0, -z_c/g]

(p: ZMP, c: CoM, z_c: constant CoM height).  The servo is the optimal
preview controller of Katayama et al. (1985), as used by Kajita et al.
(2003): with e_k = p_k - p_ref_k and the cost
J = sum_k Q e_k^2 + R (u_k - u_{k-1})^2, the incremental (integral) system

    X_{k+1} = A~ X_k + B~ du_k,   X_k = [e_k; x_k - x_{k-1}],  du_k = u_k - u_{k-1},
    A~ = [[1, C A], [0, A]],      B~ = [C B; B],      Q~ = diag(Q, 0, 0, 0),

has the stabilizing Riccati solution P = DARE(A~, B~, Q~, R), the gain
K = (R + B~'P B~)^-1 B~'P A~ = [G_I, G_x], and the law

    u_k = -G_I sum_{i<=k} e_i - G_x x_k - sum_{j=1}^{N} G_p(j) p_ref_{k+j},
    G_p(j) = -(R + B~'P B~)^-1 B~' (A_c')^{j-1} P I~,   A_c = A~ - B~ K,
    I~ = [1, 0, 0, 0]'   (so G_p(1) = -G_I).

The truncated sum of G_p is not exactly -G_x[0] (-0.996 G_x[0] with the
default 1.6 s preview), so the law is evaluated in coordinates centred on the
initial reference p_ref_0, where the CoM starts at rest: the result is then
invariant to translations of the whole plan, and equals the incremental
(Katayama) controller for a robot that stood still on p_ref_0 before the
plan was revealed.  For float32 accuracy the same law is computed about the
current reference point (an exact rearrangement).  The reference past its
last sample is held at its last value.
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import lax

from bhr6p_jax.linalg import solve_discrete_are

GRAVITY_M_S2 = 9.81  # MuJoCo's default |g|


class CartTable(NamedTuple):
    """Discrete cart-table model: a (3, 3), b (3,), c (3,) (see module doc)."""

    a: jnp.ndarray
    b: jnp.ndarray
    c: jnp.ndarray


class PreviewGains(NamedTuple):
    """Preview-servo gains (module doc): G_I (), G_x (3,), G_p (N,), P (4, 4)."""

    integral: jnp.ndarray
    state: jnp.ndarray
    preview: jnp.ndarray
    riccati: jnp.ndarray


def cart_table(dt_s, com_height_m, gravity_m_s2=GRAVITY_M_S2) -> CartTable:
    """Cart-table model discretized exactly with zero-order-hold jerk."""
    dt = jnp.asarray(dt_s, float)
    one, zero = jnp.ones_like(dt), jnp.zeros_like(dt)
    a = jnp.stack([
        jnp.stack([one, dt, 0.5 * dt * dt]),
        jnp.stack([zero, one, dt]),
        jnp.stack([zero, zero, one]),
    ])
    b = jnp.stack([dt ** 3 / 6.0, 0.5 * dt * dt, dt])
    c = jnp.stack([one, zero, -jnp.asarray(com_height_m, float) / gravity_m_s2])
    return CartTable(a, b, c)


def augmented_system(model: CartTable):
    """(A~ (4, 4), B~ (4, 1)) of the error/increment system (module doc)."""
    a, b, c = model
    top = jnp.concatenate([jnp.ones((1,), a.dtype), c @ a])[None, :]
    bottom = jnp.concatenate([jnp.zeros((3, 1), a.dtype), a], axis=1)
    a_aug = jnp.concatenate([top, bottom], axis=0)
    b_aug = jnp.concatenate([(c @ b)[None], b])[:, None]
    return a_aug, b_aug


def preview_gains(model: CartTable, q, r, n_preview: int) -> PreviewGains:
    """G_I, G_x and G_p(1..n_preview) from the DARE of the augmented system."""
    a_aug, b_aug = augmented_system(model)
    dtype = a_aug.dtype
    q_aug = jnp.zeros((4, 4), dtype).at[0, 0].set(q)
    r_mat = jnp.reshape(jnp.asarray(r, dtype), (1, 1))
    p = solve_discrete_are(a_aug, b_aug, q_aug, r_mat)
    s = r_mat + b_aug.T @ p @ b_aug  # (1, 1)
    k = jnp.linalg.solve(s, b_aug.T @ p @ a_aug)[0]  # (4,)
    a_closed = a_aug - b_aug @ k[None, :]

    def body(v, _):
        return a_closed.T @ v, -(b_aug[:, 0] @ v) / s[0, 0]

    _, g_preview = lax.scan(body, p[:, 0], None, length=n_preview)
    return PreviewGains(integral=k[0], state=k[1:], preview=g_preview, riccati=p)


def preview_control(gains: PreviewGains, model: CartTable, zmp_ref_m, n_out: int | None = None,
                    n_before: int = 0):
    """Run the preview servo on a ZMP reference.

    Args:
      gains: PreviewGains of the same model.
      model: CartTable.
      zmp_ref_m: (M, D) reference (D horizontal axes, e.g. 2 for x, y);
        samples beyond M are held at zmp_ref_m[-1].
      n_out: number of control steps to return (default M).
      n_before: control steps run before sample 0 with the reference held at
        zmp_ref_m[0] (a stand during which the servo already previews the
        plan); the servo starts from rest on zmp_ref_m[0] at step -n_before.

    Returns:
      (com_state (n_out, 3, D) = [c, c', c''] at each step k before u_k is
      applied, zmp_m (n_out, D) = C x_k).
    """
    ref = jnp.asarray(zmp_ref_m)
    n_out = ref.shape[0] if n_out is None else n_out
    ref = jnp.concatenate([jnp.broadcast_to(ref[0], (n_before,) + ref.shape[1:]), ref], axis=0)
    n_ref, n_axes = ref.shape
    n_run = n_out + n_before
    n_preview = gains.preview.shape[0]
    pad = max(n_run + n_preview + 1 - n_ref, 0)
    ref = jnp.concatenate([ref, jnp.broadcast_to(ref[-1], (pad, n_axes))], axis=0)
    origin = ref[0]
    ref = ref - origin
    # Bias of the truncated preview sum, multiplying the current reference
    # once the law is written about p_ref_k instead of the fixed origin.
    bias = gains.state[0] + jnp.sum(gains.preview)

    def body(carry, k):
        x, err_sum = carry
        ref_k = ref[k]
        zmp = model.c @ x
        err_sum = err_sum + zmp - ref_k
        ahead = lax.dynamic_slice_in_dim(ref, k + 1, n_preview, axis=0) - ref_k
        x_rel = x.at[0].add(-ref_k)
        u = (-gains.integral * err_sum - gains.state @ x_rel
             - gains.preview @ ahead - bias * ref_k)
        x_next = model.a @ x + model.b[:, None] * u[None, :]
        return (x_next, err_sum), (x, zmp)

    x0 = jnp.zeros((3, n_axes), ref.dtype)
    init = (x0, jnp.zeros((n_axes,), ref.dtype))
    _, (states, zmp) = lax.scan(body, init, jnp.arange(n_run))
    return states[n_before:].at[:, 0].add(origin), zmp[n_before:] + origin


def cart_table_zmp_m(com_pos_m, com_acc_m_s2, com_height_m, gravity_m_s2=GRAVITY_M_S2):
    """p = c - (z_c / g) c'' (cart-table ZMP)."""
    return com_pos_m - (com_height_m / gravity_m_s2) * com_acc_m_s2


