"""Tests of bhr6p_jax.control: LQR vs SciPy, DSD (Fig. 9), exact discretization,
sign rules, balance vs compliance, fuzzy transition (vs scikit-fuzzy), hierarchy."""
from __future__ import annotations

import math

import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg as sla
import scipy.optimize as sopt

from bhr6p_jax.control import balance as bal
from bhr6p_jax.control import dsd
from bhr6p_jax.control import fuzzy as fz
from bhr6p_jax.control import hierarchy as hier
from bhr6p_jax.control import params as pm
from bhr6p_jax.control import spring_damper as sd
from bhr6p_jax.control import vsa as vsa_lib
from bhr6p_jax.control._filters import companion_zoh
from bhr6p_jax.control.base import Controller, Obs
from bhr6p_jax.control.baselines import position_controller
from bhr6p_jax.control.lqr import lqr_continuous, lqr_discrete

DT_S = 0.004
WEIGHT_N = 45.0 * 9.81
LQR_RTOL = 1e-3  # float32 gains vs float64 SciPy
GRAD_RTOL = 1e-5  # float64 autodiff vs central differences
SKFUZZY_ATOL = 1e-5
N_STEPS = 1000


# ---------------------------------------------------------------- helpers

def make_obs(wrench, wrench_des=None, height=(0.0, 0.0), support=(0.0, 0.0)):
    wrench = jnp.asarray(wrench, jnp.float32)
    lead = wrench.shape[:-2]
    z = lambda *s: jnp.zeros(lead + s, jnp.float32)  # noqa: E731
    return Obs(
        wrench=wrench,
        wrench_des=(z(2, 3) if wrench_des is None
                    else jnp.broadcast_to(jnp.asarray(wrench_des, jnp.float32), wrench.shape)),
        ankle_height_planned_m=jnp.broadcast_to(jnp.asarray(height, jnp.float32), lead + (2,)),
        ankle_pos_planned_m=z(2, 3),
        support_planned=jnp.broadcast_to(jnp.asarray(support, jnp.float32), lead + (2,)),
        body_quat=jnp.broadcast_to(jnp.asarray([1.0, 0, 0, 0], jnp.float32), lead + (4,)),
        gyro_rad_s=z(3),
        joint_pos_rad=z(2, 6),
        weight_n=jnp.full(lead, WEIGHT_N, jnp.float32),
        time_s=z(),
    )


def tile_obs(obs, n=N_STEPS):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), obs)


def rollout_fn(ctrl: Controller):
    """jit(state, params, obs sequence, dt) -> adjustments (T, 2, 3); dt is traced."""

    @jax.jit
    def run(params, state, obs_seq, dt_s):
        def body(s, o):
            a, s = ctrl.step(params, s, o, dt_s)
            return s, a

        return jax.lax.scan(body, state, obs_seq)[1]

    return run


def crossing_time(t, y, level):
    """First time y crosses level (linear interpolation)."""
    i = int(np.argmax(y >= level))
    assert y[i] >= level, "level never reached"
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (level - y[i - 1]) * (t[i] - t[i - 1]) / (y[i] - y[i - 1]))


def dsd_np(p):
    a, b = dsd.dsd_model(p)
    return np.asarray(a, np.float64), np.asarray(b, np.float64)


def scipy_lqr(a, b, q, r):
    x = sla.solve_continuous_are(a, b, q, r)
    return np.linalg.solve(r, b.T @ x)


def scipy_dlqr(a, b, q, r):
    x = sla.solve_discrete_are(a, b, q, r)
    return np.linalg.solve(r + b.T @ x @ b, b.T @ x @ a)


# Shared compiled functions (module level: compiled once for the whole file).
HOLD = dsd.default_holding_params()
COMP = dsd.default_compliance_params()
SPRING = sd.default_spring_damper_params()
BAL = bal.default_balance_params()
adm_init = jax.jit(dsd.admittance_init)
bal_init = jax.jit(bal.balance_init)
HOLD_STATE = adm_init(HOLD)
COMP_STATE = adm_init(COMP)
BAL_STATE = bal_init(BAL)
run_holding = rollout_fn(dsd.holding_controller())
run_compliance = rollout_fn(dsd.compliance_controller())
run_spring = rollout_fn(sd.spring_damper_controller())
run_balance = rollout_fn(bal.balance_controller())
lqr_c_batch = jax.jit(jax.vmap(lqr_continuous))
lqr_d_batch = jax.jit(jax.vmap(lqr_discrete))


def _model_cases():
    cases = {}
    for name, p in [
        ("holding.z", HOLD.z), ("holding.pitch", HOLD.pitch),
        ("compliance.z", COMP.z), ("compliance.pitch", COMP.pitch),
    ]:
        a, b = dsd_np(p)
        cases[name] = (a, b, np.diag(np.asarray(p.q, np.float64)), float(p.r))
    lam, e = bal.balance_model(BAL.pitch)
    cases["balance.pitch"] = (np.asarray(lam, np.float64), np.asarray(e, np.float64),
                              np.diag(np.asarray(BAL.pitch.q, np.float64)), float(BAL.pitch.r))
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 3))
    cases["random"] = (a, rng.normal(size=(3, 1)), np.eye(3) + 0.1 * np.ones((3, 3)), 0.5)
    return cases


MODEL_CASES = _model_cases()


def _batched(cases):
    names = list(cases)
    stack = lambda i: jnp.asarray(np.stack([cases[n][i] for n in names]), jnp.float32)  # noqa: E731
    return names, stack(0), stack(1), stack(2), jnp.asarray([cases[n][3] for n in names], jnp.float32)


# ---------------------------------------------------------------- LQR

def test_lqr_continuous_matches_scipy():
    names, a, b, q, r = _batched(MODEL_CASES)
    k = np.asarray(lqr_c_batch(a, b, q, r))
    for i, name in enumerate(names):
        a64, b64, q64, r64 = MODEL_CASES[name]
        ref = scipy_lqr(a64, b64, q64, np.array([[r64]]))
        np.testing.assert_allclose(k[i], ref, rtol=LQR_RTOL, err_msg=name)


def test_lqr_discrete_matches_scipy():
    cases = {}
    for name, (a, b, q, r) in MODEL_CASES.items():
        n = a.shape[0]
        blk = np.zeros((n + 1, n + 1))
        blk[:n, :n], blk[:n, n:] = a * DT_S, b * DT_S
        e = sla.expm(blk)
        cases[name] = (e[:n, :n], e[:n, n:], q, r)
    names, a, b, q, r = _batched(cases)
    k = np.asarray(lqr_d_batch(a, b, q, r))
    for i, name in enumerate(names):
        a64, b64, q64, r64 = cases[name]
        ref = scipy_dlqr(a64, b64, q64, np.array([[r64]]))
        np.testing.assert_allclose(k[i], ref, rtol=LQR_RTOL, err_msg=name)


@pytest.mark.parametrize("kind", ["continuous", "discrete"])
def test_lqr_gradient_matches_central_differences(kind):
    a64, b64, q64, r64 = MODEL_CASES["holding.z"]
    if kind == "discrete":
        blk = np.zeros((4, 4))
        blk[:3, :3], blk[:3, 3:] = a64 * DT_S, b64 * DT_S
        e = sla.expm(blk)
        a64, b64 = e[:3, :3], e[:3, 3:]
    solver = lqr_continuous if kind == "continuous" else lqr_discrete
    reference = scipy_lqr if kind == "continuous" else scipy_dlqr
    k_ref = reference(a64, b64, q64, np.array([[r64]]))[0]
    weights = 1.0 / np.abs(k_ref) * np.array([1.0, -0.7, 0.4])
    with jax.enable_x64(True):
        a, b = jnp.asarray(a64), jnp.asarray(b64)

        def gain(log_qr):
            return solver(a, b, jnp.diag(jnp.exp(log_qr[:3])), jnp.exp(log_qr[3]))[0]

        x0 = jnp.log(jnp.asarray([*np.diag(q64), r64]))
        np.testing.assert_allclose(np.asarray(jax.jit(gain)(x0)), k_ref, rtol=1e-8)
        scalar = lambda x: jnp.sum(gain(x) * jnp.asarray(weights))  # noqa: E731
        grad = np.asarray(jax.jit(jax.grad(scalar))(x0))
        f = jax.jit(scalar)
        h = 1e-5
        fd = np.array([(f(x0.at[i].add(h)) - f(x0.at[i].add(-h))) / (2 * h) for i in range(4)])
    assert np.all(np.isfinite(grad))
    # q[2] (the e_dot weight) barely matters: its derivative is ~1e-8 of the others,
    # at the level of the solver's float64 accuracy divided by h.
    np.testing.assert_allclose(grad, fd, rtol=GRAD_RTOL, atol=1e-8 * np.abs(fd).max())


# ---------------------------------------------------------------- DSD, Fig. 9

def test_fig9_passive_dsd_faster_first_slower_later():
    """Passive models e(s)/F(s), paper parameters, against a spring-damper with the
    same final value (K = (1/K1 + 1/K2)^-1) and the same time to half of it.

    For any DSD with distinct element time constants, log(1 - e/e_final) is a
    log-sum-exp of two lines (convex) while the spring-damper's is a line through
    the same two points, so the DSD is ahead before t50 and behind after it.
    Measured (K1=2e6, D1=1500, K2=20, D2=2e4; SD: K=20.0, D=2.0e4, tau=1000 s):
    deflection at 1 ms 4.2e-7 vs 5.0e-8 m/N (8.4x), at 5 ms 7.5e-7 vs 2.5e-7
    (3.0x); time to 1e-5 of final 1.45 ms vs 10.0 ms; t10 105.3505 vs 105.3590 s;
    t90 2302.575 vs 2302.552 s.  With the paper's numbers the fast element carries
    only K2/(K1+K2) = 1e-5 of the final deflection: the "fast at first" part is a
    sub-micrometre per newton in the first milliseconds.
    """
    with jax.enable_x64(True):
        p = dsd.dsd_axis_params(2e6, 1500.0, 20.0, 2e4, (1.0, 1.0, 1.0))
        final = 1.0 / 2e6 + 1.0 / 20.0

        def e(t):
            return float(dsd.dsd_step_response(p, jnp.asarray(t, jnp.float64)))

        def t_at(fun, frac):
            return sopt.brentq(lambda t: fun(t) - frac * final, 1e-12, 1e6, xtol=1e-14, rtol=1e-15)

        t50 = t_at(e, 0.5)
        k_sd = 1.0 / final
        d_sd = k_sd * t50 / math.log(2.0)

        def s(t):
            return float(sd.spring_damper_step_response(k_sd, d_sd, jnp.asarray(t, jnp.float64)))

        assert t_at(s, 0.5) == pytest.approx(t50, rel=1e-10)
        assert e(1e-3) > 8.0 * s(1e-3)
        assert e(5e-3) > 2.9 * s(5e-3)
        assert t_at(e, 1e-5) < 0.2 * t_at(s, 1e-5)
        assert t_at(e, 0.1) < t_at(s, 0.1)
        assert t_at(e, 0.9) > t_at(s, 0.9)
        assert e(1e7) == pytest.approx(s(1e7), rel=1e-9)  # same final value


def test_fig9_closed_loop_holding_vs_spring_damper():
    """Closed loops of Eq. (4) (holding z, default LQR gains) and of the spring-damper
    baseline, same DC compliance and same t50, to a 100 N step (exact samples at
    0.2 ms).  Eq. (4) is a second-order low-pass without zeros: it starts with zero
    slope, so the Fig. 9 shape (faster first, slower later) does *not* carry over
    to the closed loop.  Measured: holding t10 2.6 ms, t50 13.0 ms, t90 41.4 ms;
    spring-damper (K = 1.01e4 N/m, D = 190 N s/m) t10 2.0 ms, t90 43.2 ms.
    """
    dt_fine = 2e-4
    step = make_obs([[[100.0, 0, 0], [0, 0, 0]]] * N_STEPS)
    y_h = np.asarray(run_holding(HOLD, HOLD_STATE, step, dt_fine))[:, 0, 0]
    t = dt_fine * np.arange(1, N_STEPS + 1)
    gains = np.asarray(HOLD_STATE.gains[0])
    final_h = 100.0 * gains[0] / gains[1]
    assert y_h[-1] == pytest.approx(final_h, rel=1e-3)
    t10_h, t50_h, t90_h = (crossing_time(t, y_h / final_h, f) for f in (0.1, 0.5, 0.9))

    k_sd = 1.0 / (gains[0] / gains[1])
    d_sd = k_sd * t50_h / math.log(2.0)
    axis = sd.SpringDamperAxis(jnp.float32(k_sd), jnp.float32(d_sd))
    spring = sd.SpringDamperParams(axis, SPRING.pitch, SPRING.roll)
    y_s = np.asarray(run_spring(spring, sd.spring_damper_init(spring), step, dt_fine))[:, 0, 0]
    t10_s, t50_s, t90_s = (crossing_time(t, y_s / final_h, f) for f in (0.1, 0.5, 0.9))

    assert t50_s == pytest.approx(t50_h, rel=0.02)
    assert 2.0e-3 < t10_h < 3.2e-3 and 0.030 < t90_h < 0.060  # ~1 cm in 30-60 ms
    assert t10_h > t10_s  # closed loop: slower at first ...
    assert t90_h < t90_s  # ... and faster to settle: the opposite of the passive DSD


# ---------------------------------------------------------------- exact discretization

def test_exact_discretization_stiff_paper_parameters():
    """Holding z with K1 = 2e6: closed-loop poles ~ -1244 and -57 rad/s.  At 4 ms the
    fast pole gives lambda dt ~ -5, where explicit Euler diverges; the exact update
    is stable and matches an RK4 reference at 80 us steps under the same held force."""
    gains = np.asarray(HOLD_STATE.gains[0], np.float64)
    a_cl = np.array([[0.0, 1.0], [-gains[1], -gains[2]]])
    assert np.max(np.abs(np.linalg.eigvals(np.eye(2) + DT_S * a_cl))) > 1.0
    phi, _ = jax.jit(companion_zoh)(HOLD_STATE.gains[:, 1], HOLD_STATE.gains[:, 2], DT_S)
    assert float(np.max(np.abs(np.linalg.eigvals(np.asarray(phi[0], np.float64))))) < 0.9

    rng = np.random.default_rng(1)
    force = rng.uniform(-60.0, 60.0, size=N_STEPS)
    wrench = np.zeros((N_STEPS, 2, 3))
    wrench[:, 0, 0] = force
    y = np.asarray(run_holding(HOLD, HOLD_STATE, make_obs(wrench), DT_S))[:, 0, 0]
    assert np.all(np.isfinite(y))

    n_ref, sub = 250, 50
    h = DT_S / sub
    x = np.zeros(2)
    ref = []
    for k in range(n_ref):
        w = gains[0] * force[k]
        f = lambda s: a_cl @ s + np.array([0.0, w])  # noqa: E731
        for _ in range(sub):
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        ref.append(x[0])
    ref = np.asarray(ref)
    np.testing.assert_allclose(y[:n_ref], ref, atol=1e-4 * np.abs(ref).max())


ZOH_CASES = [  # (a 1/s^2, b 1/s): slow, near-repeated, stiff real, complex, defaults
    (173.2, 69.86), (7.06e4, 1301.0), (1.573e5, 1434.6), (1e8, 2e4), (1e8, 20001.0),
    (1e7, 1e4), (1e4, 10.0), (100.0, 0.1), (1.87, 96.7), (2.5e5, 1000.0), (1e-2, 1e-3), (1.0, 1e5),
]


def test_companion_zoh_matches_expm_all_regimes():
    """Closed-form ZOH (float32) vs SciPy expm of the 3x3 augmented matrix (float64),
    errors relative to the natural scale of each entry (entries like exp(-40) dt
    are below the reference's own accuracy)."""
    a = jnp.asarray([c[0] for c in ZOH_CASES], jnp.float32)
    b = jnp.asarray([c[1] for c in ZOH_CASES], jnp.float32)
    phi, gamma = jax.jit(companion_zoh)(a, b, DT_S)
    for i in range(len(ZOH_CASES)):
        ai, bi = float(a[i]), float(b[i])
        m = np.zeros((3, 3))
        m[0, 1], m[1, 0], m[1, 1], m[1, 2] = 1.0, -ai, -bi, 1.0
        e = sla.expm(m * DT_S)
        scale = np.array([[1.0, DT_S], [ai * DT_S, 1.0]])
        err = np.abs(np.asarray(phi[i]) - e[:2, :2])
        tol = 1e-5 * scale + 1e-6 * np.abs(e[:2, :2])
        np.testing.assert_array_less(err, tol, err_msg=str(ZOH_CASES[i]))
        g_scale = np.array([min(0.5 * DT_S**2, 1.0 / ai), min(DT_S, 1.0 / bi)])
        err = np.abs(np.asarray(gamma[i]) - e[:2, 2])
        tol = 1e-5 * g_scale + 2e-5 * np.abs(e[:2, 2])
        np.testing.assert_array_less(err, tol, err_msg=str(ZOH_CASES[i]))


# ---------------------------------------------------------------- sign rules

ERROR = np.array([100.0, 10.0, 10.0])  # N, N m, N m


@pytest.mark.parametrize("name", ["holding", "compliance", "spring_damper"])
def test_admittance_sign_rule(name):
    """Excess of measured over desired force moves the ankle toward the excess:
    Fz > Fz_d -> dz > 0, tau_y > tau_y_d -> dpitch > 0, tau_x > tau_x_d -> droll > 0."""
    des = np.array([[300.0, 2.0, -1.0], [150.0, -3.0, 0.5]])
    meas = des + np.stack([ERROR, -ERROR])
    obs = tile_obs(make_obs(meas, des))
    if name == "spring_damper":
        y = run_spring(SPRING, sd.spring_damper_init(SPRING), obs, DT_S)
        dc = np.array([1.0 / float(SPRING.z.k), 1.0 / float(SPRING.pitch.k), 1.0 / float(SPRING.roll.k)])
    else:
        params, state = (HOLD, HOLD_STATE) if name == "holding" else (COMP, COMP_STATE)
        run = run_holding if name == "holding" else run_compliance
        y = run(params, state, obs, DT_S)
        dc = np.asarray(dsd.dc_compliance(state.gains))
    final = np.asarray(y[-1])
    assert np.all(final[0] > 0) and np.all(final[1] < 0)
    np.testing.assert_allclose(final[0], dc * ERROR, rtol=2e-3)
    np.testing.assert_allclose(final[1], -dc * ERROR, rtol=2e-3)
    assert np.all(np.abs(final) <= np.array([0.02, np.deg2rad(5.0), np.deg2rad(5.0)]) + 1e-7)


def test_default_admittance_magnitudes():
    """The physically sane targets of the defaults (DC compliance, k1/k2)."""
    h = np.asarray(dsd.dc_compliance(HOLD_STATE.gains))
    c = np.asarray(dsd.dc_compliance(COMP_STATE.gains))
    assert 0.8e-2 < 100.0 * h[0] < 1.2e-2  # 100 N -> ~1 cm
    assert 1.0 < np.rad2deg(10.0 * h[1]) < 3.0  # 10 N m -> 1-3 deg
    assert 3.0 < h[0] / c[0] < 6.0 and 2.0 < h[1] / c[1] < 4.0  # compliance stiffer
    assert 0.7 < np.rad2deg(10.0 * c[1]) < 1.3


def test_clamp_and_holding_lock_standalone():
    meas = np.zeros((N_STEPS, 2, 3))
    meas[:, :, 0] = 1000.0  # 1000 N excess -> 10 cm unclamped
    meas[500:, 0, 0] = -300.0
    support = np.zeros((N_STEPS, 2))
    support[500:, 0] = 1.0  # left foot becomes support: holding freezes
    obs = make_obs(meas)._replace(support_planned=jnp.asarray(support, jnp.float32))
    y = np.asarray(run_holding(HOLD, HOLD_STATE, obs, DT_S))
    assert y[499, 0, 0] == pytest.approx(0.02)  # clamp
    np.testing.assert_array_equal(y[500:, 0], np.broadcast_to(y[499, 0], y[500:, 0].shape))
    assert y[-1, 1, 0] == pytest.approx(0.02)  # right leg not locked
    y_c = np.asarray(run_compliance(COMP, COMP_STATE, obs, DT_S))
    assert y_c[-1, 0, 0] < 0.0  # compliance never locks


def test_balance_sign_rule():
    """Forward ZMP error (p_x > 0) -> dpitch > 0; leftward (p_y > 0) -> droll < 0."""
    fz_n, p_err = 400.0, np.array([[0.02, 0.01], [-0.02, -0.01]])
    # p_x = -tau_y / Fz, p_y = tau_x / Fz
    meas = np.stack([np.array([fz_n, -fz_n * px, fz_n * py]) for px, py in p_err])
    des = np.array([[fz_n, 0.0, 0.0], [fz_n, 0.0, 0.0]])
    np.testing.assert_allclose(np.asarray(jax.jit(bal.foot_zmp)(jnp.asarray(meas))), p_err, rtol=1e-6)
    y = np.asarray(run_balance(BAL, BAL_STATE, tile_obs(make_obs(meas, des)), DT_S))[-1]
    dc = np.asarray(BAL_STATE.gains[:, 0] / BAL_STATE.gains[:, 1])
    assert y[0, 0] == 0.0 and y[0, 1] > 0.0 and y[0, 2] < 0.0
    assert y[1, 1] < 0.0 and y[1, 2] > 0.0
    np.testing.assert_allclose(y[0, 1:], dc * np.array([1.0, -1.0]) * p_err[0], rtol=2e-3)
    # An unloaded foot has no ZMP: no balance action, however large the torque.
    unloaded = tile_obs(make_obs(np.array([[0.0, 5.0, 5.0]] * 2)))
    y0 = np.asarray(run_balance(BAL, BAL_STATE, unloaded, DT_S))
    np.testing.assert_array_equal(y0, 0.0)


def test_balance_slower_and_opposite_to_compliance():
    """Heel-loaded support foot: tau_y = +4.41 N m at Fz = Fz_d = 441 N (ZMP 1 cm behind).
    Compliance turns the toe down (dpitch > 0) within ~10 ms; Balance turns it up
    (dpitch < 0) and is far slower (t63 ~9 ms vs ~0.9 s).  Per cm of ZMP error
    Balance is the smaller of the two at full load (0.21 deg vs 0.44 deg): a
    larger Balance gain destabilizes walking (see the balance module), so
    "larger" shows where the error persists and Compliance has saturated, as on
    the tilting platform of the paper's Fig. 12, not in this unit response."""
    meas = np.array([[WEIGHT_N, 0.01 * WEIGHT_N, 0.0], [WEIGHT_N, 0.0, 0.0]])
    des = np.array([[WEIGHT_N, 0.0, 0.0], [WEIGHT_N, 0.0, 0.0]])
    obs = tile_obs(make_obs(meas, des))
    t = DT_S * np.arange(1, N_STEPS + 1)
    y_c = np.asarray(run_compliance(COMP, COMP_STATE, obs, DT_S))[:, 0, 1]
    y_b = np.asarray(run_balance(BAL, BAL_STATE, obs, DT_S))[:, 0, 1]
    assert y_c[-1] > 0.0 > y_b[-1]
    gains = np.asarray(BAL_STATE.gains[0])
    y_b_final = -gains[0] / gains[1] * 0.01  # DC of Eq. (17) for a 1 cm error
    t63_c = crossing_time(t, y_c / y_c[-1], 0.632)
    t63_b = crossing_time(t, y_b / y_b_final, 0.632)
    assert t63_b > 20.0 * t63_c
    assert 0.3 < t63_b < 2.0


# ---------------------------------------------------------------- fuzzy

FUZZY = fz.default_fuzzy_params()
fuzzy_transition = jax.jit(fz.transition, static_argnames="cfg")
fuzzy_centroid = jax.jit(fz.centroid_surface, static_argnames="cfg")


def test_fuzzy_table_corners():
    cfg = fz.FuzzyConfig()
    h, f = jnp.asarray([1.0, 1.2, 0.0, 0.0]), jnp.asarray([0.0, 0.0, 1.0, 1.3])
    k = np.asarray(fuzzy_transition(FUZZY, h, f, cfg))
    assert k[0] > 0.99 and k[1] > 0.99  # high and unloaded: swing
    assert k[2] < 0.01 and k[3] < 0.01  # on the ground carrying the weight: support
    k_h, k_c = jax.jit(fz.transition_weights, static_argnames="cfg")(
        FUZZY, jnp.asarray([0.02, 0.0]), jnp.asarray([50.0, 300.0]), WEIGHT_N, cfg=cfg)
    np.testing.assert_allclose(np.asarray(k_h + k_c), 1.0, atol=1e-7)
    raw = np.asarray(fuzzy_centroid(FUZZY, jnp.asarray([1.0, 0.0]), jnp.asarray([0.0, 1.0]), cfg))
    assert raw[0] > 0.85 and raw[1] < 0.15


@pytest.mark.parametrize("inference, tol", [("product", 1e-6), ("min", 0.02)])
def test_fuzzy_monotone(inference, tol):
    """Table I is monotone everywhere; product inference keeps that to float
    precision, min/clip inference within ~0.01 (centroid of clipped sets)."""
    cfg = fz.FuzzyConfig(inference=inference)
    h, f = np.meshgrid(np.linspace(-0.1, 1.2, 66), np.linspace(-0.1, 1.3, 71))
    k = np.asarray(fuzzy_transition(FUZZY, jnp.asarray(h), jnp.asarray(f), cfg))
    assert np.diff(k, axis=1).min() >= -tol  # non-decreasing in H
    assert np.diff(k, axis=0).max() <= tol  # non-increasing in F


@pytest.mark.parametrize("inference", ["product", "min"])
def test_fuzzy_gradients_match_central_differences(inference):
    cfg = fz.FuzzyConfig(inference=inference)
    rng = np.random.default_rng(3)
    points = rng.uniform([0.02, 0.02], [0.98, 1.05], size=(6, 2))
    # Off-grid breakpoints: a breakpoint that sits on a point of the output grid is
    # a kink of the sampled centroid (one-sided derivatives differ there).
    offsets = rng.uniform(-0.004, 0.004, size=(3, 5))
    with jax.enable_x64(True):
        params = fz.FuzzyParams(
            *(jnp.asarray(np.asarray(x, np.float64) + o) for x, o in zip(FUZZY, offsets)))
        flat, unravel = jax.flatten_util.ravel_pytree(params)
        h, f = jnp.asarray(points[:, 0]), jnp.asarray(points[:, 1])

        def scalar(theta, h, f):
            return jnp.sum(fz.transition(unravel(theta), h, f, cfg) * jnp.arange(1.0, 7.0))

        grad = np.asarray(jax.jit(jax.grad(scalar, argnums=(0, 1, 2)))(flat, h, f)[0])
        g_h = np.asarray(jax.jit(jax.grad(scalar, argnums=1))(flat, h, f))
        fun = jax.jit(scalar)
        eps = 1e-7
        fd = np.array([(fun(flat.at[i].add(eps), h, f) - fun(flat.at[i].add(-eps), h, f)) / (2 * eps)
                       for i in range(flat.size)])
        fd_h = np.array([(fun(flat, h.at[i].add(eps), f) - fun(flat, h.at[i].add(-eps), f)) / (2 * eps)
                         for i in range(h.size)])
    assert np.all(np.isfinite(grad)) and np.abs(grad).max() > 0
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(g_h, fd_h, rtol=1e-5, atol=1e-6)


def _skfuzzy_surface(skfuzzy, params, h, f, inference, grid_points=101):
    y = np.linspace(0.0, 1.0, grid_points)

    def sets(x, c):
        c = np.sort(np.asarray(c, np.float64))
        x = np.atleast_1d(np.asarray(x, np.float64))
        far = 10.0
        out = [skfuzzy.trapmf(x, [c[0] - far, c[0] - far, c[0], c[1]])]
        out += [skfuzzy.trimf(x, [c[i - 1], c[i], c[i + 1]]) for i in range(1, 4)]
        out.append(skfuzzy.trapmf(x, [c[3], c[4], c[4] + far, c[4] + far]))
        return out

    mf_out = sets(y, params.k_breakpoints)
    surface = np.zeros(h.shape)
    for idx in np.ndindex(h.shape):
        mu_h = [m[0] for m in sets(h[idx], params.h_breakpoints)]
        mu_f = [m[0] for m in sets(f[idx], params.f_breakpoints)]
        agg = np.zeros_like(y)
        for i in range(5):
            for j in range(5):
                if inference == "min":
                    fire = np.fmin(mu_f[i], mu_h[j])
                    agg = np.fmax(agg, np.fmin(fire, mf_out[fz.RULES[i, j]]))
                else:
                    fire = mu_f[i] * mu_h[j]
                    agg = np.fmax(agg, fire * mf_out[fz.RULES[i, j]])
        surface[idx] = skfuzzy.defuzz(y, agg, "centroid")
    return surface


@pytest.mark.parametrize("inference", ["min", "product"])
def test_fuzzy_matches_scikit_fuzzy(inference):
    skfuzzy = pytest.importorskip("skfuzzy")
    cfg = fz.FuzzyConfig(inference=inference)
    h, f = np.meshgrid(np.linspace(-0.05, 1.1, 12), np.linspace(-0.05, 1.2, 11))
    ours = np.asarray(fuzzy_centroid(FUZZY, jnp.asarray(h), jnp.asarray(f), cfg))
    ref = _skfuzzy_surface(skfuzzy, FUZZY, h, f, inference)
    np.testing.assert_allclose(ours, ref, atol=SKFUZZY_ATOL)
    # Non-default, uneven sets as well.
    other = fz.FuzzyParams(
        h_breakpoints=jnp.asarray([0.05, 0.2, 0.35, 0.5, 0.9]),
        f_breakpoints=jnp.asarray([-0.05, 0.1, 0.3, 0.65, 0.95]),
        k_breakpoints=jnp.asarray([0.1, 0.3, 0.45, 0.7, 0.9]),
    )
    ours = np.asarray(fuzzy_centroid(other, jnp.asarray(h), jnp.asarray(f), cfg))
    ref = _skfuzzy_surface(skfuzzy, other, h, f, inference)
    np.testing.assert_allclose(ours, ref, atol=SKFUZZY_ATOL)


# ---------------------------------------------------------------- hierarchy

GAIT_STEPS = 300


def synthetic_gait():
    """Three 0.4 s steps at 4 ms: 20 % double support, 0.05 m lift, an impact bump
    and torque noise on the measured wrench."""
    n = GAIT_STEPS
    rng = np.random.default_rng(7)
    support = np.ones((n, 2))
    height = np.zeros((n, 2))
    fz_des = np.full((n, 2), 0.5 * WEIGHT_N)
    for start, swing_leg in [(0, 0), (100, 1), (200, 0)]:
        s = np.arange(start + 20, start + 100)
        phase = (s - s[0]) / len(s)
        support[s, swing_leg] = 0.0
        height[s, swing_leg] = 0.05 * np.sin(np.pi * phase)
        fz_des[s, swing_leg] = 0.0
        fz_des[s, 1 - swing_leg] = WEIGHT_N
        if start:  # double support: the leg about to swing hands its load over
            ramp = np.linspace(0.0, 1.0, 20)
            d = np.arange(start, start + 20)
            fz_des[d, swing_leg] = WEIGHT_N * (1.0 - ramp)
            fz_des[d, 1 - swing_leg] = WEIGHT_N * ramp
    des = np.zeros((n, 2, 3))
    des[..., 0] = fz_des
    des[..., 1] = -0.01 * fz_des
    meas = des + rng.normal(0.0, 1.0, size=des.shape) * np.array([15.0, 2.0, 1.0])
    meas[100:104, 0, 0] += 600.0  # touchdown impact on the left foot
    meas[..., 0] = np.maximum(meas[..., 0], 0.0)
    return make_obs(meas, des, height=height, support=support)


HIER_CFG = hier.HierarchyConfig()
HIER = hier.hierarchy_controller(HIER_CFG)
HIER_PARAMS = hier.default_hierarchy_params(HIER_CFG)
# Same as HIER.init(HIER_PARAMS) (default components), without compiling the LQRs again.
HIER_STATE = hier.HierarchyState(HOLD_STATE, COMP_STATE, vsa_lib.VsaState(jnp.zeros((2, 2))), BAL_STATE)
_hier_step_info = hier.hierarchy_step_with_info(HIER_CFG)


@jax.jit
def hier_rollout(params, state, obs_seq):

    def body(s, o):
        a, s, info = _hier_step_info(params, s, o, DT_S)
        return s, (a, info, s.holding.y)

    return jax.lax.scan(body, state, obs_seq)[1]


@pytest.fixture(scope="module")
def gait_run():
    obs = synthetic_gait()
    adj, info, hold_y = hier_rollout(HIER_PARAMS, HIER_STATE, obs)
    return obs, np.asarray(adj), jax.tree.map(np.asarray, info), np.asarray(hold_y)


def test_hierarchy_runs_finite_and_weights(gait_run):
    obs, adj, info, _ = gait_run
    assert adj.shape == (GAIT_STEPS, 2, 3) and np.all(np.isfinite(adj))
    np.testing.assert_allclose(info["k_h"] + info["k_c"], 1.0, atol=1e-7)
    assert np.all((info["k_h"] >= 0) & (info["k_h"] <= 1))
    swing = np.asarray(obs.ankle_height_planned_m) > 0.04
    single_support = np.asarray(obs.wrench_des[..., 0]) > 0.95 * WEIGHT_N
    assert info["k_h"][swing].min() > 0.95 and info["k_h"][single_support].max() < 0.05
    total = info["holding"] + info["vsa"] + info["compliance"] + info["balance"]
    clamp = HIER_PARAMS.clamp
    lim = np.array([clamp.z_m, clamp.angle_rad, clamp.angle_rad])
    np.testing.assert_allclose(adj, np.clip(total, -lim, lim), atol=1e-7)
    # VSA acts on height only, within its clamp.
    np.testing.assert_array_equal(info["vsa"][..., 1:], 0.0)
    assert np.abs(info["vsa"][..., 0]).max() <= float(HIER_PARAMS.vsa.clamp_z_m) + 1e-7
    assert np.abs(info["holding"]).max() > 1e-4 and np.abs(info["compliance"]).max() > 1e-5
    assert np.abs(info["balance"]).max() > 1e-5


def test_hierarchy_holding_locks_on_support(gait_run):
    obs, _, info, hold_y = gait_run
    support = np.asarray(obs.support_planned)
    for leg in range(2):
        became = np.flatnonzero((support[1:, leg] == 1) & (support[:-1, leg] == 0)) + 1
        assert len(became)
        for t0 in became:
            t1 = t0
            while t1 < GAIT_STEPS and support[t1, leg] == 1:
                t1 += 1
            frozen = hold_y[t0:t1, leg]
            np.testing.assert_array_equal(frozen, np.broadcast_to(hold_y[t0 - 1, leg], frozen.shape))
        swing = support[:, leg] == 0
        assert np.ptp(hold_y[swing, leg, 0]) > 0.0  # it does move while swinging
    np.testing.assert_array_equal(info["lock"], support)


def test_hierarchy_lock_from_k_c_and_vsa_slot():
    """lock="k_c" follows the fuzzy ramp; an injected VSA enters weighted by K_H."""
    cfg = hier.HierarchyConfig(lock="k_c")

    def vsa_init(params):
        return jnp.zeros(())

    def vsa_step(params, state, obs, dt_s):
        return params * jnp.asarray([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), state + 1.0

    vsa = Controller(init=vsa_init, step=vsa_step)
    step = jax.jit(hier.hierarchy_step_with_info(cfg, vsa=vsa))
    state = HIER_STATE._replace(vsa=vsa_init(None))
    params = HIER_PARAMS._replace(vsa=jnp.float32(0.01))
    o = jax.tree.map(lambda x: x[60], synthetic_gait())
    _, new_state, info = step(params, state, o, DT_S)
    lo, hi = cfg.lock_k_c_range
    np.testing.assert_allclose(info["lock"], np.clip((info["k_c"] - lo) / (hi - lo), 0, 1), atol=1e-7)
    np.testing.assert_allclose(info["vsa"][:, 0], 0.01 * np.asarray(info["k_h"]), rtol=1e-6)
    assert float(new_state.vsa) == 1.0
    with pytest.raises(ValueError, match="lock"):
        hier.HierarchyConfig(lock="sometimes")


# Clamps tighter than what the synthetic gait reaches with the defaults (holding z 1.7 mm,
# holding pitch 8.5 mrad, compliance z 3.5 mm, VSA 2 cm, summed z 2.1 cm, summed pitch 8.5 mrad).
TIGHT_CLAMPS = {"holding.clamp_z_m": 0.001, "holding.clamp_angle_rad": 0.004,
                "compliance.clamp_z_m": 0.002, "vsa.clamp_z_m": 0.01,
                "clamp.z_m": 0.008, "clamp.angle_rad": 0.006}
CLAMP_ATOL = 1e-7


def test_clamps_are_parameters(gait_run):
    """Every clamp is a parameter leaf: the defaults exceed the tight values, the run with
    them stays inside, and d(adjustment)/d(clamp.z_m) is +-1 where the summed clamp binds."""
    obs, adj, info, hold_y = gait_run
    params = pm.replace_dotted(HIER_PARAMS, TIGHT_CLAMPS)
    t_adj, t_info, t_hold_y = hier_rollout(params, HIER.init(params), obs)
    checks = [  # (default run, tight run, clamp)
        (hold_y[..., 0], t_hold_y[..., 0], "holding.clamp_z_m"),
        (hold_y[..., 1:], t_hold_y[..., 1:], "holding.clamp_angle_rad"),
        (info["compliance"][..., 0], t_info["compliance"][..., 0], "compliance.clamp_z_m"),
        (info["vsa"][..., 0], t_info["vsa"][..., 0], "vsa.clamp_z_m"),
        (adj[..., 0], t_adj[..., 0], "clamp.z_m"),
        (adj[..., 1:], t_adj[..., 1:], "clamp.angle_rad"),
    ]
    for default, tight, name in checks:
        limit = TIGHT_CLAMPS[name]
        assert np.abs(default).max() > 1.2 * limit, name
        assert np.abs(np.asarray(tight)).max() <= limit + CLAMP_ATOL, name

    def summed_z(z_m):
        p = params._replace(clamp=params.clamp._replace(z_m=z_m))
        return jnp.sum(hier_rollout(p, HIER.init(params), obs)[0][..., 0])

    z = jnp.asarray(TIGHT_CLAMPS["clamp.z_m"], jnp.float32)
    total_z = np.asarray(t_info["holding"] + t_info["vsa"] + t_info["compliance"] + t_info["balance"])[..., 0]
    expected = np.sum(total_z > float(z)) - np.sum(total_z < -float(z))
    assert expected != 0
    _, slope = jax.jvp(summed_z, (z,), (jnp.ones_like(z),))  # forward mode: a cheap compile
    np.testing.assert_allclose(float(slope), expected, rtol=1e-6)


def test_position_controller_is_zero():
    ctrl = position_controller()
    a, s = ctrl.step((), ctrl.init(()), make_obs(np.ones((2, 3))), DT_S)
    np.testing.assert_array_equal(np.asarray(a), 0.0)
    assert s == ()


# ---------------------------------------------------------------- parameters

def test_paper_is_the_hierarchy_with_the_same_parameters():
    """``paper`` differs from ``hierarchical`` only in the engine's loops beyond the paper, so
    the registry gives it the same controller and defaults (and overrides for both)."""
    from bhr6p_jax import config as config_lib
    from bhr6p_jax.control import registry

    assert registry.NAMES == config_lib.CONTROLLERS == ("hierarchical", "paper", "spring_damper", "position")
    assert registry.HIERARCHY_NAMES == ("hierarchical", "paper")
    _, h_params, h_info = registry.make("hierarchical")
    _, p_params, p_info = registry.make("paper")
    assert p_info is not None and type(p_params) is type(h_params)
    h, p = pm.flatten_dotted(h_params), pm.flatten_dotted(p_params)
    assert h.keys() == p.keys()
    for name in h:
        np.testing.assert_array_equal(np.asarray(p[name]), np.asarray(h[name]), err_msg=name)


def test_unknown_controller_name_is_one_line():
    from bhr6p_jax.control import registry

    with pytest.raises(ValueError) as err:
        registry.make("pid")
    msg = str(err.value)
    assert "\n" not in msg and "'pid'" in msg and "paper" in msg


def test_dotted_names_bounds_and_replace():
    flat = pm.flatten_dotted(HIER_PARAMS)
    for name in ["holding.z.k1", "holding.z.q", "holding.pitch.d2", "compliance.roll.r",
                 "balance.pitch.t_s", "balance.roll.l_m", "fuzzy.h_breakpoints", "fuzzy.k_breakpoints"]:
        assert name in flat
    assert flat["holding.z.q"].shape == (3,)
    with_vsa = HIER_PARAMS._replace(vsa=vsa_lib.VsaParams())
    assert pm.missing_bounds(HIER_PARAMS) == [] and pm.missing_bounds(with_vsa) == []
    assert set(pm.BOUNDS) == set(pm.flatten_dotted(with_vsa))
    for name, value in pm.flatten_dotted(with_vsa).items():
        lo, hi, scale = pm.BOUNDS[name]
        assert scale in ("log", "linear")
        v = np.asarray(value)
        assert np.all(v >= np.asarray(lo)) and np.all(v <= np.asarray(hi)), name
        if scale == "log":
            assert np.all(np.asarray(lo) > 0), name

    new = pm.replace_dotted(
        HIER_PARAMS, {"holding.z.k1": 1e6, "fuzzy.h_breakpoints": np.linspace(0, 1, 5)})
    assert float(new.holding.z.k1) == 1e6 and new.holding.z.k1.dtype == HIER_PARAMS.holding.z.k1.dtype
    assert float(new.compliance.z.k1) == float(HIER_PARAMS.compliance.z.k1)
    np.testing.assert_allclose(np.asarray(new.fuzzy.h_breakpoints), np.linspace(0, 1, 5))
    assert type(new) is hier.HierarchyParams and type(new.holding.z) is dsd.DsdParams

    with pytest.raises(ValueError, match=r"holding\.z\.kk1.*holding\.z\.k1"):
        pm.replace_dotted(HIER_PARAMS, {"holding.z.kk1": 1.0})
    with pytest.raises(ValueError, match="shape"):
        pm.replace_dotted(HIER_PARAMS, {"holding.z.q": np.ones(2)})
    clipped = pm.clip_to_bounds(pm.replace_dotted(HIER_PARAMS, {"balance.pitch.t_s": 5.0}))
    assert float(clipped.balance.pitch.t_s) == pytest.approx(pm.BOUNDS["balance.pitch.t_s"][1])
