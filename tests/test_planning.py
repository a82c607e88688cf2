"""Planner tests: Riccati and preview servo against SciPy/NumPy references,
ZMP tracking, footsteps, swing trajectory, desired foot wrench, validation."""
import numpy as np
import pytest
import scipy.linalg
import jax
import jax.numpy as jnp

from bhr6p_jax.planning import (
    ANKLE_HEIGHT_M,
    GRAVITY_M_S2,
    LEFT,
    RIGHT,
    GaitConfig,
    augmented_system,
    cart_table,
    desired_wrench,
    make_footsteps,
    make_plan,
    preview_control,
    preview_gains,
    timeline,
    zmp_reference_m,
)
from bhr6p_jax.planning.footsteps import footprint_x_m, n_steps_for
from bhr6p_jax.planning.gait import LEG_REACH_M
from bhr6p_jax.robot.constants import ANKLE_TO_SOLE_M, HIP_OFFSET_PELVIS, SHANK_LENGTH_M, THIGH_LENGTH_M

# Float32 JAX against float64 SciPy/NumPy.
DARE_RTOL = 1e-3           # relative error of the Riccati solution (measured ~1e-4)
GAIN_RTOL = 1e-3           # relative error of G_I, G_x, G_p
# Preview servo vs the NumPy float64 servo: with the same gains the float32
# scan is exact to rounding; with SciPy's float64 gains the float32 Riccati
# error (~2e-4 relative in the gains) moves the CoM by a few 0.1 mm.
SERVO_ATOL_M = 5e-5
PREVIEW_COM_ATOL_M = 1e-3
PREVIEW_ZMP_ATOL_M = 1e-3
# ZMP of the planned CoM vs the reference, whole plan including the start.
ZMP_TRACK_BOUND_M = 0.010
SIGN_ERROR_MIN_ZMP_ERR_M = 0.1
MIN_WALK_FORCE_RMS_N = 20.0  # a 4.09 km/h walk's horizontal ground force is tens of newtons
CONSISTENCY_ATOL_M = 1e-4
SPEEDS_KMH = (1.0, 3.0, 4.09)
DURATION_S = 5.0
MASS_KG = 45.0
FORCE_RTOL = 1e-5
MOMENT_ATOL_NM = 1e-3
SPEED_RTOL = 0.01
# Knee flexed at least this much at the plan's longest leg reach.
MIN_KNEE_FLEXION_RAD = np.deg2rad(10.0)

GAIT = GaitConfig()


@pytest.fixture(scope="module")
def plans():
    return {s: jax.tree.map(np.asarray, make_plan(GAIT, DURATION_S, MASS_KG, speed_kmh=s))
            for s in SPEEDS_KMH}


@pytest.fixture(scope="module")
def model_and_gains():
    model = cart_table(GAIT.control_dt_s, GAIT.com_height_m)
    gains = preview_gains(model, GAIT.preview_q, GAIT.preview_r, GAIT.n_preview)
    return model, jax.tree.map(np.asarray, gains)


# ---------------------------------------------------------------------------
# NumPy float64 reference: the same preview servo written independently.
def numpy_augmented(dt, zc):
    a = np.array([[1.0, dt, dt * dt / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    b = np.array([[dt ** 3 / 6], [dt * dt / 2], [dt]])
    c = np.array([[1.0, 0.0, -zc / GRAVITY_M_S2]])
    a_aug = np.block([[np.eye(1), c @ a], [np.zeros((3, 1)), a]])
    b_aug = np.vstack([c @ b, b])
    return a, b, c, a_aug, b_aug


def numpy_preview_gains(dt, zc, q, r, n):
    *_, a_aug, b_aug = numpy_augmented(dt, zc)
    q_aug = np.diag([q, 0.0, 0.0, 0.0])
    r_mat = np.array([[r]])
    p = scipy.linalg.solve_discrete_are(a_aug, b_aug, q_aug, r_mat)
    s_inv = np.linalg.inv(r_mat + b_aug.T @ p @ b_aug)
    k = s_inv @ b_aug.T @ p @ a_aug
    a_c = a_aug - b_aug @ k
    # Kajita's recursion: G_p(1) = -G_I, X_1 = -A_c' P I, G_p(j) = S^-1 B' X_{j-1}.
    i_vec = np.array([[1.0], [0.0], [0.0], [0.0]])
    g_p = [-k[0, 0]]
    x_j = -a_c.T @ p @ i_vec
    for _ in range(1, n):
        g_p.append((s_inv @ b_aug.T @ x_j).item())
        x_j = a_c.T @ x_j
    return p, k[0, 0], k[0, 1:], np.array(g_p)


def numpy_preview_servo(ref, dt, zc, gains, n_before):
    """u_k = -G_I sum e - G_x x_k - sum_j G_p(j) p_ref_{k+j}, coordinates centred on ref[0]."""
    a, b, c, *_ = numpy_augmented(dt, zc)
    g_i, g_x, g_p = (np.asarray(g, np.float64) for g in gains)
    n = len(g_p)
    ref = np.asarray(ref, np.float64)
    origin = ref[0].copy()
    ref = np.concatenate([np.repeat(ref[:1], n_before, 0), ref, np.repeat(ref[-1:], n + 1, 0)]) - origin
    n_run = len(ref) - n - 1
    x = np.zeros((3, ref.shape[1]))
    err_sum = np.zeros(ref.shape[1])
    states, zmps = [], []
    for k in range(n_run):
        zmp = (c @ x)[0]
        err_sum += zmp - ref[k]
        u = -g_i * err_sum - g_x @ x - g_p @ ref[k + 1:k + 1 + n]
        states.append(x.copy())
        zmps.append(zmp)
        x = a @ x + b @ u[None, :]
    states = np.array(states)[n_before:]
    states[:, 0] += origin
    return states, np.array(zmps)[n_before:] + origin


def reference_for(gait, n_samples):
    tl = timeline(gait, n_samples)
    fx = footprint_x_m(gait, n_steps_for(gait, n_samples), gait.speed_m_s)
    return np.asarray(zmp_reference_m(gait, tl, fx))


# ---------------------------------------------------------------------------
def test_dare_matches_scipy(model_and_gains):
    model, gains = model_and_gains
    p_ref, g_i, g_x, g_p = numpy_preview_gains(
        GAIT.control_dt_s, GAIT.com_height_m, GAIT.preview_q, GAIT.preview_r, GAIT.n_preview)
    a_aug, b_aug = augmented_system(model)
    *_, a_np, b_np = numpy_augmented(GAIT.control_dt_s, GAIT.com_height_m)
    np.testing.assert_allclose(a_aug, a_np, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(b_aug, b_np, rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(gains.riccati, p_ref, rtol=DARE_RTOL, atol=DARE_RTOL * np.abs(p_ref).max())
    np.testing.assert_allclose(gains.integral, g_i, rtol=GAIN_RTOL)
    np.testing.assert_allclose(gains.state, g_x, rtol=GAIN_RTOL)
    np.testing.assert_allclose(gains.preview, g_p, rtol=GAIN_RTOL, atol=GAIN_RTOL * np.abs(g_p).max())


def test_preview_matches_numpy_reference(model_and_gains):
    model, gains = model_and_gains
    gait = GaitConfig(speed_kmh=3.0)
    n_out, n_before = 500, 100
    ref = reference_for(gait, n_out + gait.n_preview)
    states, zmp = preview_control(gains, model, jnp.asarray(ref, jnp.float32), n_out, n_before=n_before)
    scipy_gains = numpy_preview_gains(gait.control_dt_s, gait.com_height_m, gait.preview_q,
                                      gait.preview_r, gait.n_preview)[1:]
    for servo_gains, atol_com, atol_zmp in [
        ((gains.integral, gains.state, gains.preview), SERVO_ATOL_M, SERVO_ATOL_M),
        (scipy_gains, PREVIEW_COM_ATOL_M, PREVIEW_ZMP_ATOL_M),
    ]:
        states_np, zmp_np = numpy_preview_servo(ref, gait.control_dt_s, gait.com_height_m, servo_gains,
                                                n_before)
        np.testing.assert_allclose(states[:, 0], states_np[:n_out, 0], atol=atol_com)
        np.testing.assert_allclose(zmp, zmp_np[:n_out], atol=atol_zmp)


@pytest.mark.parametrize("speed_kmh", SPEEDS_KMH)
def test_zmp_tracking(plans, speed_kmh):
    plan = plans[speed_kmh]
    err = np.abs(plan.zmp_plan_m - plan.zmp_ref_m).max()
    assert err <= ZMP_TRACK_BOUND_M, f"{speed_kmh} km/h: max ZMP error {err * 1e3:.2f} mm"
    # zmp_plan is the cart-table ZMP of the planned CoM.  With c'' linear over
    # each period, (c''_k + c''_{k+1}) / 2 = (c'_{k+1} - c'_k) / dt exactly, so
    # the mean of consecutive ZMPs is checked (float32 positions are too coarse
    # for second differences).
    dt = GAIT.control_dt_s
    com, vel = plan.com_pos_m[:, :2].astype(np.float64), plan.com_vel_m_s[:, :2].astype(np.float64)
    zmp_mid = 0.5 * (com[1:] + com[:-1]) - GAIT.com_height_m / GRAVITY_M_S2 * np.diff(vel, axis=0) / dt
    zmp = plan.zmp_plan_m.astype(np.float64)
    assert np.abs(zmp_mid - 0.5 * (zmp[1:] + zmp[:-1])).max() < CONSISTENCY_ATOL_M
    np.testing.assert_allclose(np.diff(com, axis=0), 0.5 * dt * (vel[1:] + vel[:-1]), atol=1e-5)


def test_preview_gain_signs_catch_sign_error(model_and_gains):
    model, gains = model_and_gains
    # Steady state: constant reference, CoM at rest on it -> zero jerk.
    assert abs(gains.preview[0] + gains.integral) < 1e-6 * abs(gains.integral) + 1e-3
    assert np.all(gains.preview < 0.0)
    assert abs(np.sum(gains.preview) + gains.state[0]) < 0.01 * gains.state[0]
    # A sign error in G_p gives a smooth CoM but a grossly wrong ZMP.
    ref = jnp.asarray(reference_for(GaitConfig(speed_kmh=3.0), 900), jnp.float32)
    _, zmp = preview_control(gains, model, ref, 500, n_before=GAIT.n_preview)
    _, zmp_bad = preview_control(gains._replace(preview=-gains.preview), model, ref, 500,
                                 n_before=GAIT.n_preview)
    assert np.abs(zmp - ref[:500]).max() <= ZMP_TRACK_BOUND_M
    assert np.abs(zmp_bad - ref[:500]).max() >= SIGN_ERROR_MIN_ZMP_ERR_M


# ---------------------------------------------------------------------------
@pytest.mark.parametrize("speed_kmh", SPEEDS_KMH)
def test_desired_wrench(plans, speed_kmh):
    plan = plans[speed_kmh]
    w = plan.wrench_des
    fz = w[..., 0]
    np.testing.assert_allclose(fz.sum(-1), MASS_KG * GRAVITY_M_S2, rtol=FORCE_RTOL)
    assert np.all(fz >= 0.0)
    # Single support: everything on the support foot.
    single = plan.support.sum(-1) < 1.5
    assert np.all(w[single] [plan.support[single] < 0.5] == 0.0)
    np.testing.assert_allclose(fz[single].max(-1), MASS_KG * GRAVITY_M_S2, rtol=FORCE_RTOL)
    # Double support: the share of the right foot is where the ZMP lies on the ankle segment.
    double = ~single
    a_l, a_r = plan.ankle_pos_m[double, LEFT, :2], plan.ankle_pos_m[double, RIGHT, :2]
    d = a_r - a_l
    alpha = np.clip(np.sum((plan.zmp_plan_m[double] - a_l) * d, -1) / np.sum(d * d, -1), 0, 1)
    np.testing.assert_allclose(fz[double, RIGHT] / fz[double].sum(-1), alpha, atol=1e-5)
    # Stand: ZMP near the midpoint, weight shared about equally.
    stand = plan.time_s < GAIT.stand_s
    share = fz[stand, RIGHT] / fz[stand].sum(-1)
    assert np.abs(share - 0.5).max() <= ZMP_TRACK_BOUND_M / GAIT.step_width_m
    # Zero net moment about the ZMP: sum_i (a_i - p) x f_i + tau_i = 0.
    arm = plan.ankle_pos_m[..., :2] - plan.zmp_plan_m[:, None, :]
    moment_x = np.sum(arm[..., 1] * fz + w[..., 2], -1)
    moment_y = np.sum(-arm[..., 0] * fz + w[..., 1], -1)
    assert np.abs(moment_x).max() < MOMENT_ATOL_NM
    assert np.abs(moment_y).max() < MOMENT_ATOL_NM


def test_wrench_sign_convention():
    ankles = jnp.array([[0.0, 0.075], [0.0, -0.075]])
    left_only = jnp.array([1.0, 0.0])
    force = MASS_KG * GRAVITY_M_S2
    ahead = desired_wrench(jnp.array([0.05, 0.075]), ankles, left_only, force)
    assert ahead[LEFT, 1] < 0.0 and abs(ahead[LEFT, 2]) < 1e-6
    assert np.all(np.asarray(ahead[RIGHT]) == 0.0)
    to_left = desired_wrench(jnp.array([0.0, 0.095]), ankles, left_only, force)
    assert to_left[LEFT, 2] > 0.0 and abs(to_left[LEFT, 1]) < 1e-6
    np.testing.assert_allclose(to_left[LEFT, 2], 0.02 * force, rtol=1e-5)
    # Double support, ZMP 1/4 of the way from the left ankle: 3/4 on the left foot.
    both = desired_wrench(jnp.array([0.0, 0.0375]), ankles, jnp.ones(2), force)
    np.testing.assert_allclose(both[:, 0], [0.75 * force, 0.25 * force], rtol=1e-5)
    np.testing.assert_allclose(both[:, 1:], 0.0, atol=1e-6)


def test_wrench_with_the_horizontal_force_puts_the_sole_pressure_on_the_zmp():
    """With a horizontal ground force the ankle torques gain its moment at the sole, so the centre
    of pressure on the sole (ANKLE_TO_SOLE_M below the ankle, where ``sim.engine.measured_zmp``
    takes it) is the ZMP asked for; without it, it is off by h F / F_z."""
    h = ANKLE_TO_SOLE_M
    ankles = jnp.array([[0.1, 0.075], [-0.2, -0.075]])
    force = MASS_KG * GRAVITY_M_S2
    f_xy = jnp.array([120.0, -40.0])
    for support, zmp in ((jnp.array([1.0, 0.0]), jnp.array([0.13, 0.08])),
                         (jnp.ones(2), jnp.array([-0.02, 0.01]))):
        w = np.asarray(desired_wrench(zmp, ankles, support, force, f_xy))
        share = w[:, 0] / w[:, 0].sum()
        fx, fy = share * float(f_xy[0]), share * float(f_xy[1])
        px = np.sum(np.asarray(ankles)[:, 0] * w[:, 0] - w[:, 1] - h * fx) / w[:, 0].sum()
        py = np.sum(np.asarray(ankles)[:, 1] * w[:, 0] + w[:, 2] - h * fy) / w[:, 0].sum()
        np.testing.assert_allclose([px, py], np.asarray(zmp), atol=1e-6)
        plain = np.asarray(desired_wrench(zmp, ankles, support, force))
        np.testing.assert_allclose(w[:, 1] - plain[:, 1], -h * fx, atol=1e-4)
        np.testing.assert_allclose(w[:, 2] - plain[:, 2], h * fy, atol=1e-4)


def test_plan_wrench_carries_the_horizontal_force_when_asked():
    """``shear_torque``: F^d's torques carry the moment of the plan's horizontal force, and the
    option off leaves F^d as it was."""
    gait = GaitConfig(speed_kmh=4.09, shear_torque=True)
    plan = make_plan(gait, 2.0)
    off = make_plan(GaitConfig(speed_kmh=4.09), 2.0)
    assert np.all(np.asarray(off.force_xy_n) == 0.0)
    walk = np.asarray(plan.time_s) > gait.stand_s + 0.4
    f = np.asarray(plan.force_xy_n)[walk]
    assert np.sqrt(np.mean(f[:, 0] ** 2)) > MIN_WALK_FORCE_RMS_N  # tests/test_multibody.py checks its value
    share = np.asarray(plan.wrench_des[..., 0] / plan.wrench_des[..., 0].sum(-1, keepdims=True))[walk]
    np.testing.assert_allclose(np.asarray(plan.wrench_des[..., 1] - off.wrench_des[..., 1])[walk],
                               -ANKLE_TO_SOLE_M * share * f[:, None, 0], atol=1e-3)
    with pytest.raises(ValueError, match="shear_torque must be true or false"):
        GaitConfig(shear_torque=1).validate()


# ---------------------------------------------------------------------------
@pytest.mark.parametrize("speed_kmh", SPEEDS_KMH)
def test_swing_trajectory(plans, speed_kmh):
    plan = plans[speed_kmh]
    h = plan.ankle_height_m
    stance = plan.support > 0.5
    assert np.all(h[stance] == 0.0)
    np.testing.assert_allclose(plan.ankle_pos_m[..., 2], ANKLE_HEIGHT_M + h, atol=1e-6)
    assert np.all((plan.swing_phase >= 0.0) & (plan.swing_phase < 1.0))
    assert np.all(plan.swing_phase[stance] == 0.0)
    assert np.all(plan.support.sum(-1) >= 1.0)
    for leg in (LEFT, RIGHT):
        assert abs(h[:, leg].max() - GAIT.foot_lift_m) < 1e-6
    # Continuity: per-sample increments bounded by the profiles' peak speeds.
    dt, t_single = GAIT.control_dt_s, GAIT.n_single * GAIT.control_dt_s
    max_dz = 64 * GAIT.foot_lift_m * 0.1 / t_single * dt  # |d/dphi phi^3(1-phi)^3| < 0.1
    assert np.abs(np.diff(h, axis=0)).max() <= max_dz
    swing_travel = 2 * GAIT.step_length_m(speed_kmh / 3.6)
    max_dx = 1.875 * swing_travel / t_single * dt  # peak slope of the quintic blend
    assert np.abs(np.diff(plan.ankle_pos_m[..., 0], axis=0)).max() <= max_dx * 1.01
    # Stance feet do not move; lateral positions stay under the hips.
    dx = np.abs(np.diff(plan.ankle_pos_m[..., 0], axis=0))
    both_stance = stance[1:] & stance[:-1]
    assert np.all(dx[both_stance] == 0.0)
    np.testing.assert_allclose(plan.ankle_pos_m[:, LEFT, 1], GAIT.step_width_m / 2)
    np.testing.assert_allclose(plan.ankle_pos_m[:, RIGHT, 1], -GAIT.step_width_m / 2)
    # First swing is the right leg.
    first_swing = np.argmax(plan.support.min(-1) < 0.5)
    assert plan.support[first_swing, RIGHT] == 0.0 and plan.support[first_swing, LEFT] == 1.0
    assert first_swing == GAIT.n_stand + GAIT.n_double


@pytest.mark.parametrize("speed_kmh", SPEEDS_KMH)
def test_footsteps_and_speed(plans, speed_kmh):
    plan = plans[speed_kmh]
    steps = jax.tree.map(np.asarray, make_footsteps(GAIT, DURATION_S, speed_kmh=speed_kmh))
    full = GAIT.step_length_m(speed_kmh / 3.6)
    k = np.arange(1, len(steps.step_length_m) + 1)
    np.testing.assert_allclose(steps.step_length_m, full * np.minimum(1, k / (GAIT.ramp_steps + 1)),
                               rtol=1e-5)
    landing_x = steps.position_m[:, 0]
    np.testing.assert_allclose(np.diff(landing_x), steps.step_length_m[1:], rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(steps.swing_leg, np.where(k % 2 == 1, RIGHT, LEFT))
    # Plan ankles land on the footprints.
    for i, (leg, t_td) in enumerate(zip(steps.swing_leg, steps.touchdown_s)):
        j = int(round(t_td / GAIT.control_dt_s))
        if j < len(plan.time_s):
            np.testing.assert_allclose(plan.ankle_pos_m[j, leg, :2], steps.position_m[i], atol=1e-5)
            assert plan.support[j, leg] == 1.0 and plan.support[j - 1, leg] == 0.0
    # Steady state: footprints and CoM advance at the commanded speed.
    steady = k > GAIT.ramp_steps + 1
    slope = np.polyfit(steps.touchdown_s[steady], landing_x[steady], 1)[0]
    np.testing.assert_allclose(slope, speed_kmh / 3.6, rtol=SPEED_RTOL)
    n = 4 * GAIT.n_step
    com_speed = (plan.com_pos_m[-1, 0] - plan.com_pos_m[-1 - n, 0]) / (n * GAIT.control_dt_s)
    np.testing.assert_allclose(com_speed, speed_kmh / 3.6, rtol=SPEED_RTOL)


def test_leg_reach_at_full_speed(plans):
    plan = plans[4.09]
    hip = plan.pelvis_pos_m[:, None, :] + np.asarray(HIP_OFFSET_PELVIS)[None]
    dist = np.linalg.norm(plan.ankle_pos_m - hip, axis=-1)
    cos_inner = (THIGH_LENGTH_M ** 2 + SHANK_LENGTH_M ** 2 - dist ** 2) / (2 * THIGH_LENGTH_M * SHANK_LENGTH_M)
    flexion = np.pi - np.arccos(np.clip(cos_inner, -1, 1))
    assert dist.max() < LEG_REACH_M
    assert flexion.min() >= MIN_KNEE_FLEXION_RAD


def test_plan_shapes_and_traced_speed(plans):
    plan = plans[3.0]
    t = GAIT.n_samples(DURATION_S)
    shapes = dict(time_s=(t,), com_pos_m=(t, 3), com_vel_m_s=(t, 3), zmp_ref_m=(t, 2), zmp_plan_m=(t, 2),
                  pelvis_pos_m=(t, 3), ankle_pos_m=(t, 2, 3), ankle_height_m=(t, 2),
                  wrench_des=(t, 2, 3), support=(t, 2), swing_phase=(t, 2))
    for name, shape in shapes.items():
        assert getattr(plan, name).shape == shape, name
        assert np.all(np.isfinite(getattr(plan, name))), name
    np.testing.assert_allclose(plan.com_pos_m[:, 2], GAIT.com_height_m)
    np.testing.assert_allclose(plan.pelvis_pos_m[:, 2], GAIT.pelvis_height_m)
    offset = np.array([GAIT.com_ahead_of_pelvis_m, 0.0])
    np.testing.assert_allclose(plan.pelvis_pos_m[:, :2], plan.com_pos_m[:, :2] - offset, atol=1e-6)
    # Speed is traceable: one vmapped plan per world.
    batched = jax.vmap(lambda s: make_plan(GAIT, DURATION_S, MASS_KG, speed_kmh=s).ankle_pos_m)(
        jnp.array([1.0, 3.0]))
    np.testing.assert_allclose(batched[1], plan.ankle_pos_m, atol=1e-5)
    np.testing.assert_allclose(batched[0], plans[1.0].ankle_pos_m, atol=1e-5)


@pytest.mark.parametrize("field, value", [
    ("speed_kmh", -1.0), ("speed_kmh", 9.0), ("step_period_s", 0.0), ("single_support_ratio", 1.0),
    ("single_support_ratio", 0.0), ("step_width_m", -0.1), ("foot_lift_m", -0.01),
    ("com_height_m", 0.0), ("pelvis_height_m", 0.95), ("control_dt_s", 0.0), ("preview_s", 0.0),
    ("preview_q", 0.0), ("preview_r", -1e-6), ("stand_s", -0.1), ("ramp_steps", -1),
    ("ramp_steps", 1.5), ("speed_kmh", float("nan")),
])
def test_validate_rejects(field, value):
    with pytest.raises(ValueError, match=field):
        GaitConfig(**{field: value}).validate()


def test_validate_accepts_defaults_and_full_speed():
    GaitConfig().validate()
    GaitConfig(speed_kmh=4.09).validate()
    with pytest.raises(ValueError, match="speed_kmh"):
        make_plan(GaitConfig(speed_kmh=7.0), 1.0)


def test_grad_wrt_speed_is_finite():
    distance = jax.grad(lambda s: make_plan(GAIT, 2.0, MASS_KG, speed_kmh=s).com_pos_m[-1, 0])
    d = float(distance(jnp.float32(3.0)))
    assert np.isfinite(d) and d > 0.0
