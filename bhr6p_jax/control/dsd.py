"""Holding and Compliance controllers: DSD-model admittance with LQR gains (Eq. 1-4).

**DSD model (Eq. 1, sign of A[0,0] corrected as in the specification).**  Two
Kelvin-Voigt elements in series, ``e(s)/F(s) = 1/(K1 + D1 s) + 1/(K2 + D2 s)``.
With ``x = [F, e, e_dot]`` and ``u = e_ddot``::

    F_dot = -(K1+K2)/(D1+D2) F + K1 K2/(D1+D2) e + (K1 D2 + K2 D1)/(D1+D2) e_dot
            + D1 D2/(D1+D2) u

``e`` is the deflection that *loads* the virtual spring (``F`` grows with ``e``).
Units: vertical axis ``F`` in N, ``e`` in m, ``K`` in N/m, ``D`` in N s/m; torque
axes ``F`` in N m, ``e`` in rad, ``K`` in N m/rad, ``D`` in N m s/rad.

**Force-following controller (Eq. 2-4).**  ``u = Delta e_ddot = -k1 (F_rel - F_d)
- k2 Delta e - k3 Delta e_dot`` with ``[k1 k2 k3]`` the continuous LQR gain of
Eq. (1) for ``Q = diag(q)``, ``R = r``.  The controller state per axis and leg is
``[Delta e, Delta e_dot]``; the measured force error is held over the control
period and the 2x2 closed loop is integrated exactly (``_filters``).

**Sign (project convention).**  ``e`` loads the spring, so moving the ankle by
``+e`` presses it *into* the load; the ankle adjustment is ``y = -Delta e``,
which obeys ``y_ddot = k1 (F_rel - F_d) - k2 y - k3 y_dot``: an excess of the
measured generalized force over the desired one moves the ankle in the direction
of that excess (Fz > Fz_d -> dz > 0, tau_y > tau_y_d -> dpitch > 0,
tau_x > tau_x_d -> droll > 0).  In steady state ``y = (k1/k2) (F_rel - F_d)``:
``k1/k2`` is the DC compliance (m/N or rad/(N m)).

**Defaults** (SI; LQR weights ``q`` on ``[F, e, e_dot]``, ``r`` = 1; gains from
:func:`dsd_gains`, DC compliance ``k1/k2`` from :func:`dc_compliance`):

=================  =====================================  ================================
controller/axis    model ``K1, D1, K2, D2`` / ``q``       gain ``k``, DC compliance
=================  =====================================  ================================
holding z          2e6, 1500, 20, 2e4 (paper) /           k = [6.97, 7.06e4, 1301];
                   (50, 5e9, 1)                           DC 9.9e-5 m/N (100 N -> 9.9 mm)
holding pitch,     2e4, 15, 0.2, 200 (paper ratios,       k = [307, 7.06e4, 1218];
roll               lever 0.1 m) / (1e5, 5e9, 1)           DC 4.3e-3 rad/(N m) (10 N m ->
                                                          2.5 deg)
compliance z       2e7, 1.5e4, 200, 2e5 (x10) /           k = [1.26, 4.98e4, 1320];
                   (1.6, 2.5e9, 0.1)                      DC 2.5e-5 m/N (3.9x stiffer)
compliance pitch,  2e5, 150, 2, 2000 (x10) /              k = [272, 1.58e5, 1427];
roll               (7.5e4, 2.5e10, 1)                     DC 1.7e-3 rad/(N m) (10 N m ->
                                                          1.0 deg)
=================  =====================================  ================================

All closed loops are over-damped (two real poles): the fast pole is ~5/dt at 4 ms,
which an explicit Euler step could not integrate; the exact update does.  Compliance's
pitch and roll settle about twice as fast as Holding's.  Compliance's vertical axis has a
tenth of the weights of its torque axes' pattern (as an LQR ``r`` ten times larger): the
same DC stiffness (40 kN/m), a slow pole at 39 rad/s instead of 120.  The robot's 45 kg on
that spring make a vertical mode near 5 Hz which the faster admittance left ringing through
every step (the soles' force swinging by about +-80 N around the weight), and that mode,
not the landing, set the flat walk's peaks (``benchmarks/RESULTS.md``, "Blind walking,
tenth pass").  ``q`` and ``r``
act only through their ratio (``(q, r)`` and ``(c q, c r)`` give the same gain),
and the ``e_dot`` weight ``q[2]`` barely matters at these settings.

**Fig. 9.**  The passive DSD (:func:`dsd_step_response`) responds faster at first
and slower later than a spring-damper of equal final value and equal t50, for
any parameters.  The closed loop of Eq. (4) is a second-order low-pass without
zeros and does the opposite: against a spring-damper of equal DC compliance and
equal t50, holding z is slower to 10 % of its final value and faster to 90 %
(``tests/test_control.py``).

Outputs are clamped with anti-windup to ``±clamp_z_m`` and ``±clamp_angle_rad``
(parameters, 0.02 m and 5 deg by default as in the public BHR-6P walking code; on
a blind 4 cm step the 2 cm clamp binds, see ``benchmarks/RESULTS.md``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from bhr6p_jax.control import _filters
from bhr6p_jax.control.base import N_LEGS, Controller, Obs
from bhr6p_jax.control.lqr import lqr_continuous

AXES = ("z", "pitch", "roll")


class DsdParams(NamedTuple):
    """One axis of a DSD admittance (Eq. 1-4).

    k1, d1: stiff spring / small damper of element 1 (N/m, N s/m; N m/rad, N m s/rad).
    k2, d2: soft spring / large damper of element 2 (same units).
    q: (3,) LQR state weights on ``[F, e, e_dot]`` (1/N^2, 1/m^2, s^2/m^2 for z).
    r: () LQR input weight on ``u = e_ddot`` (s^4/m^2 for z).
    """

    k1: jnp.ndarray
    d1: jnp.ndarray
    k2: jnp.ndarray
    d2: jnp.ndarray
    q: jnp.ndarray
    r: jnp.ndarray


DEFAULT_CLAMP_Z_M = 0.02  # ankle adjustment clamps of the public BHR-6P walking code
DEFAULT_CLAMP_ANGLE_RAD = float(np.deg2rad(5.0))


class AdmittanceParams(NamedTuple):
    """Holding or Compliance parameters: one :class:`DsdParams` per axis (both legs),
    and the output clamps ``clamp_z_m`` (m) and ``clamp_angle_rad`` (pitch and roll, rad)."""

    z: DsdParams
    pitch: DsdParams
    roll: DsdParams
    clamp_z_m: jnp.ndarray = jnp.asarray(DEFAULT_CLAMP_Z_M)
    clamp_angle_rad: jnp.ndarray = jnp.asarray(DEFAULT_CLAMP_ANGLE_RAD)


class AdmittanceState(NamedTuple):
    """gains (3, 3): ``[k1, k2, k3]`` per axis (z, pitch, roll), fixed by ``init``;
    limits (3,): output clamps ``[z_m, pitch_rad, roll_rad]``, fixed by ``init``;
    y, y_dot (2, 3): ankle adjustment per leg and axis and its rate."""

    gains: jnp.ndarray
    limits: jnp.ndarray
    y: jnp.ndarray
    y_dot: jnp.ndarray


@dataclass(frozen=True)
class AdmittanceConfig:
    """Static settings of an admittance controller.

    lock_on_support: when used alone as a :class:`Controller`, freeze the state
      of a leg while ``obs.support_planned`` is 1 (Holding).  The hierarchy passes
      its own lock weight instead.
    """

    lock_on_support: bool = False


HOLDING_CONFIG = AdmittanceConfig(lock_on_support=True)
COMPLIANCE_CONFIG = AdmittanceConfig(lock_on_support=False)


def _f(x):
    return jnp.asarray(x, dtype=jnp.result_type(float))


def dsd_axis_params(k1, d1, k2, d2, q, r=1.0) -> DsdParams:
    """Build :class:`DsdParams` from numbers (default float dtype)."""
    return DsdParams(_f(k1), _f(d1), _f(k2), _f(d2), _f(q), _f(r))


def default_holding_params() -> AdmittanceParams:
    """Holding (swing leg): the paper's vertical DSD (K1=2e6 N/m, D1=1500 N s/m,
    K2=20 N/m, D2=2e4 N s/m); torque axes with the same ratios on a 0.1 m lever."""
    rot = dsd_axis_params(2e4, 15.0, 0.2, 200.0, (1e5, 5e9, 1.0))
    return AdmittanceParams(
        z=dsd_axis_params(2e6, 1500.0, 20.0, 2e4, (50.0, 5e9, 1.0)), pitch=rot, roll=rot,
        clamp_z_m=_f(DEFAULT_CLAMP_Z_M), clamp_angle_rad=_f(DEFAULT_CLAMP_ANGLE_RAD),
    )


def default_compliance_params() -> AdmittanceParams:
    """Compliance (support leg): DSD parameters x10 of Holding ("much larger" in the
    paper) and weights giving a ~4x stiffer closed loop, ~2x faster in pitch and roll and
    slower on the vertical axis (module docstring)."""
    rot = dsd_axis_params(2e5, 150.0, 2.0, 2000.0, (7.5e4, 2.5e10, 1.0))
    return AdmittanceParams(
        # the vertical weights a tenth of (16, 2.5e10, 1): a slower admittance that damps the
        # body's vertical mode on the support leg (module docstring)
        z=dsd_axis_params(2e7, 1.5e4, 200.0, 2e5, (1.6, 2.5e9, 0.1)), pitch=rot, roll=rot,
        clamp_z_m=_f(DEFAULT_CLAMP_Z_M), clamp_angle_rad=_f(DEFAULT_CLAMP_ANGLE_RAD),
    )


def dsd_model(p: DsdParams):
    """``(A, B)`` of Eq. (1) for state ``[F, e, e_dot]``, input ``e_ddot``; A[0,0] < 0."""
    s = p.d1 + p.d2
    zero, one = jnp.zeros_like(s), jnp.ones_like(s)
    a = jnp.stack(
        [
            jnp.stack([-(p.k1 + p.k2) / s, p.k1 * p.k2 / s, (p.k1 * p.d2 + p.k2 * p.d1) / s]),
            jnp.stack([zero, zero, one]),
            jnp.stack([zero, zero, zero]),
        ]
    )
    b = jnp.stack([p.d1 * p.d2 / s, zero, one])[:, None]
    return a, b


def dsd_gains(p: DsdParams):
    """``[k1, k2, k3]`` of Eq. (4): continuous LQR on Eq. (1) with ``Q = diag(q)``, ``R = r``.

    Units (z axis): k1 in m/(N s^2), k2 in 1/s^2, k3 in 1/s.
    """
    a, b = dsd_model(p)
    return lqr_continuous(a, b, jnp.diag(p.q), p.r)[0]


def dsd_step_response(p: DsdParams, t_s):
    """Passive DSD deflection per unit step force, ``e(t)/F`` (m/N), Eq. (1) in closed form.

    ``e(t)/F = (1 - exp(-K1 t/D1))/K1 + (1 - exp(-K2 t/D2))/K2`` (Fig. 9).
    """
    return -jnp.expm1(-p.k1 * t_s / p.d1) / p.k1 - jnp.expm1(-p.k2 * t_s / p.d2) / p.k2


def admittance_gains(params: AdmittanceParams):
    """(3, 3) gains, rows z, pitch, roll (one vmapped LQR: one compiled solver)."""
    stacked = jax.tree.map(lambda *axes: jnp.stack(axes), params.z, params.pitch, params.roll)
    return jax.vmap(dsd_gains)(stacked)


def dc_compliance(gains):
    """Steady-state adjustment per unit force error, ``k1/k2`` (m/N or rad/(N m)), per row."""
    return gains[..., 0] / gains[..., 1]


def admittance_init(params: AdmittanceParams) -> AdmittanceState:
    gains = admittance_gains(params)
    zeros = jnp.zeros((N_LEGS, 3), gains.dtype)
    limits = _filters.axis_limits(params.clamp_z_m, params.clamp_angle_rad).astype(gains.dtype)
    return AdmittanceState(gains=gains, limits=limits, y=zeros, y_dot=zeros)


def admittance_update(state: AdmittanceState, force_error, dt_s, lock=0.0):
    """One exact step of Eq. (4) for both legs.

    Args:
      state: :class:`AdmittanceState`.
      force_error: (2, 3) ``F_rel - F_d`` per leg, ``[Fz_n, tau_y_nm, tau_x_nm]``.
      dt_s: control period (s).
      lock: (2,) or scalar in [0, 1].  The new state is
        ``lock * old + (1 - lock) * updated``: 1 freezes the adjustment (Holding on
        a support leg), 0 runs the filter, values between blend smoothly so the
        weight can come from a differentiable transition.

    Returns:
      ``(adjustment (2, 3), state)``; adjustment ``[dz_m, dpitch_rad, droll_rad]``.
    """
    g = state.gains
    phi, gamma = _filters.companion_zoh(g[:, 1], g[:, 2], dt_s)
    w = g[:, 0] * force_error
    y, v = _filters.second_order_update(state.y, state.y_dot, w, phi, gamma)
    y, v = _filters.clamp_with_antiwindup(y, v, state.limits.astype(y.dtype))
    lock = jnp.broadcast_to(jnp.asarray(lock, y.dtype), (N_LEGS,))[:, None]
    y = lock * state.y + (1.0 - lock) * y
    v = lock * state.y_dot + (1.0 - lock) * v
    return y, AdmittanceState(gains=g, limits=state.limits, y=y, y_dot=v)


def admittance_controller(cfg: AdmittanceConfig = COMPLIANCE_CONFIG) -> Controller:
    """Eq. (4) on both legs as a :class:`Controller`; ``params`` is :class:`AdmittanceParams`."""

    def step(params, state, obs: Obs, dt_s):
        del params  # the gains were fixed by init and travel in the state
        lock = obs.support_planned if cfg.lock_on_support else 0.0
        return admittance_update(state, obs.wrench - obs.wrench_des, dt_s, lock)

    return Controller(init=admittance_init, step=step)


def holding_controller(cfg: AdmittanceConfig = HOLDING_CONFIG) -> Controller:
    """Holding Controller (swing leg, Sec. III-A); locks on ``support_planned``."""
    return admittance_controller(cfg)


def compliance_controller(cfg: AdmittanceConfig = COMPLIANCE_CONFIG) -> Controller:
    """Compliance Controller (support leg, Sec. III-A); never locks."""
    return admittance_controller(cfg)
