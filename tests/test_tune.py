"""Gradient tuning: the file's validation, the bounded parameter map, forward-mode derivatives of
a short closed-loop rollout against central finite differences, and a tiny tuning run that is
interrupted, resumed, and ends equal to an uninterrupted one.

The training and the held-out worlds share one shape (2 worlds x 0.2 s), so the gradient
program is compiled once and the true-metric rollout once (the held-out evaluation and the
random-search sweep load the same program from the persistent compilation cache).
"""
import json
import math

import jax.numpy as jnp
import numpy as np
import pytest

from bhr6p_jax import config as config_lib
from bhr6p_jax.config import ConfigError
from bhr6p_jax.control.params import BOUNDS
from bhr6p_jax.sim import runner
from bhr6p_jax.tune import gradient
from bhr6p_jax.tune import sweep as sweep_lib

# Central differences of a float32 contact simulation: steps of 3e-3 in the unconstrained
# coordinate are where truncation and rounding errors were smallest (measured: 1e-2 already
# crosses kinks of the contact dynamics, 1e-3 drowns in float32 rounding).  The loss is only
# piecewise smooth (contacts, clamps), so differences over +-3e-3 still straddle small kinks:
# measured, the larger entries (about 7e-3) agree within 10 %, the smallest (5e-4) within 7e-4.
FD_EPS = 3e-3
FD_RTOL = 0.15
FD_ATOL = 1e-3

TINY = {
    "parameters": {
        "holding.z.k1": {},
        "compliance.z.k1": {"low": 5.0e6, "high": 2.0e8},
        "compliance.pitch.k1": {},
    },
    "terrain": "flat",
    "speed_kmh": 4.09,
    "iterations": 3,
    "train": {"worlds": 2, "seconds": 0.2, "seed": 100},
    "heldout": {"worlds": 2, "seconds": 0.2, "seed": 9000},
    "heldout_every": 2,
    "gradient": {"mode": "forward"},
    "optimizer": {"name": "adam", "learning_rate": 0.2, "clip_norm": 1.0, "schedule": "cosine"},
    "loss": {"impact_weight": 1.0, "fall_weight": 20.0, "zmp_margin_weight": 20.0, "force_tracking_weight": 1.0},
    "cmaes": {"enabled": True, "population": 2},  # 2 candidates x 1 world: the held-out shape again
}


def _tune(out, **changes):
    return gradient.parse({**TINY, **changes}, out=str(out))


# -- validation ------------------------------------------------------------------------------


@pytest.mark.parametrize("change, message", [
    ({"iteratons": 3}, "unknown key 'iteratons' (did you mean iterations?"),
    ({"parameters": {"holding.z.k9": {}}}, "parameters.holding.z.k9: unknown parameter"),
    ({"parameters": {"holding.z.k1": [1.0e6, 2.0e6]}}, "needs a range"),
    ({"parameters": {"holding.z.k1": {"low": 8.0e6, "high": 1.0e6}}}, "reversed bounds"),
    ({"gradient": {"mode": "sideways"}}, "gradient.mode: unknown mode 'sideways'"),
    ({"gradient": {"windows": 3}}, "unknown key 'gradient.windows'"),
    ({"optimizer": {"name": "lbfgs"}}, "optimizer.name: unknown optimizer"),
    ({"optimizer": {"learning_rate": 0.0}}, "optimizer.learning_rate: expected > 0"),
    ({"heldout": {"worlds": 2, "seconds": 0.2, "seed": 100}}, "heldout.seed: must differ from train.seed"),
    ({"train": {"worlds": 0, "seconds": 0.2, "seed": 1}}, "train.worlds"),
    ({"loss": {"impact_weight": 0.0, "fall_weight": 0.0, "zmp_margin_weight": 0.0}}, "loss: every weight is 0"),
    ({"terrain": "moon"}, "terrain:"),
    ({"loss": {"tail_fraction": 0.0}}, "loss.tail_fraction: expected in (0, 1]"),
    ({"loss": {"tail_fraction": 1.5}}, "loss.tail_fraction: expected in (0, 1]"),
    ({"cmaes": {"enabled": True, "population": 1}}, "cmaes.population: 1 is outside [2, 4096]"),
    ({"cmaes": {"popsize": 4}}, "unknown key 'cmaes.popsize'"),
    ({"engine": {"stabilizer": {"dcm": {"gainn": 1.0}}}}, "unknown key 'engine.stabilizer.dcm.gainn'"),
    ({"gait": {"speed_kmh": 3.0}}, "gait.speed_kmh: give the speed as the top-level speed_kmh"),
])
def test_bad_tuning_files_get_one_line_errors(tmp_path, change, message):
    with pytest.raises(ConfigError) as err:
        _tune(tmp_path, **change)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="tuning file not found"):
        gradient.load(tmp_path / "nope.yaml")


def test_shipped_tuning_files_parse():
    from pathlib import Path

    files = sorted((Path(__file__).resolve().parents[1] / "configs" / "tune").glob("*.yaml"))
    assert {f.stem for f in files} >= {"quick", "impact"}
    for f in files:
        t = gradient.load(f)
        assert t.iterations >= 1 and t.columns


def test_gait_and_engine_sections_reach_training_and_the_tuned_config(tmp_path):
    """A tuning file's ``engine`` and ``gait`` sections set the rollouts it trains and validates
    on, and the tuned config replays them."""
    t = _tune(tmp_path, engine={"stabilizer": {"foot_damping": {"on": False}}}, gait={"foot_lift_m": 0.06})
    for worlds in (t.train, t.heldout):
        cfg = t.run_config(worlds)
        assert not cfg.engine.stabilizer.foot_damping.on and cfg.gait.foot_lift_m == 0.06
    replay = config_lib.build(gradient.tuned_config(t, {a.leaf: 2.0e6 for a in t.axes[:1]}))
    assert not replay.engine.stabilizer.foot_damping.on and replay.gait.foot_lift_m == 0.06
    assert gradient.parse(t.resolved(), out=str(tmp_path)) == t


# -- the parameter map -----------------------------------------------------------------------


def test_parameter_map_starts_at_the_defaults_and_stays_in_bounds(tmp_path):
    t = _tune(tmp_path)
    defaults = sweep_lib.tunable_leaves("hierarchical")
    start = gradient.numpy_values(t, gradient.initial_z(t))
    for a in t.axes:
        want = float(defaults[a.leaf] if a.index is None else defaults[a.leaf][a.index])
        got = float(start[a.leaf] if a.index is None else start[a.leaf][a.index])
        assert got == pytest.approx(min(max(want, a.low), a.high), rel=1e-4)
    for z in (-60.0, 60.0):
        v = gradient.numpy_values(t, np.full(len(t.axes), z, np.float32))
        for a in t.axes:
            x = float(v[a.leaf])
            assert a.low * (1 - 1e-6) <= x <= a.high * (1 + 1e-6)


def test_fuzzy_breakpoints_stay_ordered(tmp_path):
    t = _tune(tmp_path, parameters={"fuzzy.h_breakpoints": {}})
    rng = np.random.default_rng(0)
    for _ in range(20):
        v = gradient.numpy_values(t, rng.normal(0.0, 3.0, len(t.axes)).astype(np.float32))["fuzzy.h_breakpoints"]
        assert np.all(np.diff(v) >= 0.0)
        lo, hi, _ = BOUNDS["fuzzy.h_breakpoints"]
        assert np.all(v >= np.asarray(lo) - 1e-6) and np.all(v <= np.asarray(hi) + 1e-6)


# -- derivatives -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def compiled_gradient(tmp_path_factory):
    t = _tune(tmp_path_factory.mktemp("g"))
    cfg = t.run_config(t.train)
    fn, args, _ = runner.prepare(cfg, info=False)
    f = gradient.make_loss_and_jacobian(t, fn, "forward")
    z0 = jnp.asarray(gradient.initial_z(t))
    w = jnp.asarray(t.loss.weights())
    return t, f.lower(z0, w, *args).compile(), z0, w, args


def test_forward_mode_jacobian_matches_central_differences(compiled_gradient):
    t, f, z0, _, args = compiled_gradient
    # The impact and force-tracking terms (about 1 each): float32 rounding of a loss near 1
    # moves a central difference by about 1e-7 / FD_EPS, far below FD_ATOL.  (The weights are
    # an argument of the compiled program, so this reuses it.)
    w = jnp.asarray([1.0, 0.0, 0.0, 1.0, 0.0], jnp.float32)
    loss, jac = (np.asarray(x) for x in f(z0, w, *args))
    assert loss.shape == (2,) and jac.shape == (2, len(t.axes))
    assert np.all(np.isfinite(jac))
    fd = np.zeros_like(jac)
    for i in range(len(t.axes)):
        e = np.zeros(len(t.axes), np.float32)
        e[i] = FD_EPS
        lp = np.asarray(f(z0 + e, w, *args)[0])
        lm = np.asarray(f(z0 - e, w, *args)[0])
        fd[:, i] = (lp - lm) / (2 * FD_EPS)
    # Holding acts only on a swing leg: in 0.2 s of standing its gain cannot matter.
    assert np.all(jac[:, 0] == 0.0) and np.allclose(fd[:, 0], 0.0, atol=1e-6)
    assert np.abs(jac[:, 1:]).max() > 5 * FD_ATOL  # the support leg's gains do matter
    np.testing.assert_allclose(jac, fd, rtol=FD_RTOL, atol=FD_ATOL)


# Five windows of the 0.2 s rollout (50 control steps).  A divisor of the steps: a shorter last
# window would be a second copy of the control step in the program, about twice the compile.
WINDOW_STEPS = 10
# Measured 1.05 (0.92 with windows of 12 and a shorter last one); with windows of 12 and the
# accumulator cut at each window, 0.004.
WINDOW_NORM_RATIO_MIN = 0.5


def test_windowed_jacobian_keeps_every_windows_loss_terms(compiled_gradient):
    """``window_steps`` cuts the state's derivative between windows, not the loss terms': the
    windowed Jacobian of the 0.2 s rollout keeps the loss's value and most of the untruncated
    Jacobian's norm.  With the metrics' accumulator cut with the state, only the last window's
    terms had a derivative and the norm fell by a factor of about 300."""
    t, f, z0, _, args = compiled_gradient
    w = jnp.asarray([1.0, 0.0, 0.0, 1.0, 0.0], jnp.float32)
    loss, jac = (np.asarray(x) for x in f(z0, w, *args))
    cfg = t.run_config(t.train, engine={"window_steps": WINDOW_STEPS})
    fn, args_w, _ = runner.prepare(cfg, info=False)
    loss_w, jac_w = (np.asarray(x) for x in gradient.make_loss_and_jacobian(t, fn, "forward")(z0, w, *args_w))
    np.testing.assert_allclose(loss_w, loss, rtol=1e-6)
    assert np.all(np.isfinite(jac_w))
    assert np.linalg.norm(jac_w) >= WINDOW_NORM_RATIO_MIN * np.linalg.norm(jac)


# -- a tiny run, interrupted and resumed -----------------------------------------------------


def _curve(path):
    lines = (path / gradient.CURVE_CSV).read_text().splitlines()
    head = lines[0].split(",")
    keep = [i for i, k in enumerate(head) if k not in ("iteration_s", "peak_device_bytes")]
    return [[row.split(",")[i] for i in keep] for row in lines]


@pytest.fixture(scope="module")
def full_run(tmp_path_factory, compiled_gradient):
    out = tmp_path_factory.mktemp("full")
    t = _tune(out)
    return t, gradient.run(t, show_progress=False), out


def test_tuning_run_writes_its_results(full_run):
    t, res, out = full_run
    for name in ("learning_curve.csv", "learning_curve.png", "checkpoint.json", "tune.yaml", "tuned.yaml",
                 "summary.json", "versions.json", "random_search/results.csv", "random_search/best.yaml",
                 "cmaes/best.yaml"):
        assert (out / name).is_file(), name
    s = json.loads((out / "summary.json").read_text())
    for key in ("heldout_before", "heldout_after", "random_search", "iterations", "config", "wall_s"):
        assert key in s
    for part in ("heldout_before", "heldout_after", "random_search", "cmaes"):
        m = s[part]
        assert m["fall_rate_lo"] <= m["fall_rate"] <= m["fall_rate_hi"]
        assert m["impact_peak_bw_p95"] > 0.5
    assert s["random_search"]["candidates"] == t.iterations  # the same primal physics steps
    es = s["cmaes"]
    assert es["generations"] * es["population"] * es["worlds_per_candidate"] == t.iterations * t.train.worlds
    assert s["iterations"] == t.iterations
    # The tuned config is one that `bhr6p rollout --config` accepts, with the final parameters.
    cfg = config_lib.build(config_lib.load_yaml(out / "tuned.yaml"))
    last = dict(zip(_curve(out)[0], _curve(out)[-1]))
    for a in t.axes:
        assert cfg.controller[a.leaf] == pytest.approx(float(last[a.name]), rel=1e-6)
    assert cfg.run.seed == t.heldout.seed
    # CMA-ES's final mean is a config too, with the parameters its summary reports.
    es_cfg = config_lib.build(config_lib.load_yaml(out / "cmaes" / "best.yaml"))
    for a in t.axes:
        assert es_cfg.controller[a.leaf] == pytest.approx(s["cmaes"]["parameters"][a.name], rel=1e-6)
    # The held-out row of iteration 0 is the paper parameters' own.
    first = dict(zip(_curve(out)[0], _curve(out)[1]))
    assert float(first["heldout_impact_peak_bw_p95"]) == pytest.approx(s["heldout_before"]["impact_peak_bw_p95"])


def test_interrupted_run_resumes_to_the_same_curve(full_run, tmp_path):
    t, _, out_full = full_run
    t2 = _tune(tmp_path)
    assert gradient.run(t2, show_progress=False, stop_after=1) is None
    ck = json.loads((tmp_path / gradient.CHECKPOINT).read_text())
    assert ck["iteration"] == 1
    with pytest.raises(ConfigError, match="holds a tuning run"):
        gradient.run(t2, show_progress=False)
    gradient.run(t2, resume=True, show_progress=False)
    assert _curve(tmp_path) == _curve(out_full)
    changed = gradient.parse({**TINY, "iterations": 5}, out=str(tmp_path))
    with pytest.raises(ConfigError, match="differs"):
        gradient.run(changed, resume=True, show_progress=False)


def test_paired_p95_difference_is_the_difference_of_p95s():
    rng = np.random.default_rng(1)
    before = rng.normal(1.5, 0.05, 400)
    after = before - 0.1
    d = gradient.paired_p95_difference(before, after)
    assert d["value"] == pytest.approx(-0.1, abs=1e-12)
    assert d["lo"] <= -0.1 + 1e-9 and d["hi"] >= -0.1 - 1e-9
    assert math.isfinite(d["lo"]) and d["hi"] - d["lo"] < 1e-9  # a constant shift has no spread


PAIRED_CI_REL_TOL = 0.1  # bootstrap (2000 resamples) against the normal interval's half-width


def test_paired_fall_difference_matches_mcnemars_normal_interval():
    """Paired fall indicators on 1024 worlds: the difference of the rates, and a bootstrap
    interval within 10 % of the normal interval of McNemar's variance, (b + c - (b - c)^2 / n) / n^2
    with b, c the discordant worlds; identical sets differ by exactly nothing."""
    from bhr6p_jax.tune.table import paired_rate_difference

    rng = np.random.default_rng(3)
    n = 1024
    before = rng.random(n) < 0.4
    after = before.copy()
    flip = rng.random(n)
    after[before & (flip < 0.35)] = False  # the tuned set stands on a third of the falls...
    after[~before & (flip < 0.05)] = True  # ...and falls on a few new worlds
    r = paired_rate_difference(before, after)
    b, c = int(np.sum(before & ~after)), int(np.sum(~before & after))
    assert r["value"] == pytest.approx((c - b) / n)
    half = 1.96 * math.sqrt((b + c - (b - c) ** 2 / n) / n**2)
    assert r["lo"] == pytest.approx(r["value"] - half, abs=PAIRED_CI_REL_TOL * half)
    assert r["hi"] == pytest.approx(r["value"] + half, abs=PAIRED_CI_REL_TOL * half)
    same = paired_rate_difference(before, before)
    assert same["value"] == same["lo"] == same["hi"] == 0.0


def test_a_world_with_a_non_finite_gradient_is_dropped_and_counted():
    loss = np.asarray([1.0, 2.0, np.nan, 4.0])
    jac = np.asarray([[1.0, 0.0], [3.0, 2.0], [5.0, 5.0], [np.inf, 1.0]])
    mean_loss, grad, n_ok = gradient.reduce_worlds(loss, jac)
    assert n_ok == 2
    assert mean_loss == pytest.approx(1.5)
    np.testing.assert_allclose(grad, [2.0, 1.0])
    mean_loss, grad, n_ok = gradient.reduce_worlds(np.full(2, np.nan), np.ones((2, 3)))
    assert n_ok == 0 and math.isnan(mean_loss) and np.all(grad == 0.0)


# -- CMA-ES ----------------------------------------------------------------------------------

CMAES_TOL = 1e-8


def _rosenbrock(x):
    return float(np.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (1.0 - x[:-1]) ** 2))


@pytest.mark.parametrize("n", [2, 4])
def test_cmaes_finds_the_minimum_of_the_rosenbrock_function(n):
    from bhr6p_jax.tune.cmaes import CMAES

    es = CMAES(np.full(n, -1.0), sigma=0.5, seed=3)
    for _ in range(600):
        x = es.ask()
        es.tell([_rosenbrock(v) for v in x])
    assert _rosenbrock(es.mean) < CMAES_TOL
    np.testing.assert_allclose(es.mean, np.ones(n), atol=1e-3)


def test_cmaes_is_deterministic_and_ranks_failures_last():
    from bhr6p_jax.tune.cmaes import CMAES

    runs = []
    for _ in range(2):
        es = CMAES(np.zeros(3), sigma=1.0, population=6, seed=7)
        for _ in range(5):
            x = es.ask()
            f = np.sum((x - 2.0) ** 2, axis=1)
            f[0] = np.nan  # a failed evaluation
            es.tell(f)
        runs.append(es.mean.copy())
    np.testing.assert_array_equal(runs[0], runs[1])
    with pytest.raises(ValueError, match="expected 6 fitness values"):
        es.ask()
        es.tell([1.0, 2.0])


def test_tail_fraction_averages_the_worst_worlds_only():
    """CVaR of the loss: the mean over the ceil(a n) finite worlds of largest loss, and their gradient."""
    loss = np.array([0.5, 3.0, np.nan, 2.0, 1.0, 4.0])
    jac = np.array([[1.0, 0.0], [0.0, 1.0], [9.0, 9.0], [2.0, 2.0], [3.0, 0.0], [0.0, 4.0]])
    counts = {}
    tail_loss, tail_grad, n_ok = gradient.reduce_worlds(loss, jac, counts=counts, tail_fraction=0.5)
    assert n_ok == 5 and counts["tail"] == 3  # ceil(0.5 * 5) of the five finite worlds
    worst = [5, 1, 3]  # losses 4, 3, 2
    assert tail_loss == pytest.approx(loss[worst].mean())
    np.testing.assert_allclose(tail_grad, jac[worst].mean(axis=0), rtol=1e-6)
    # Against a sorted reference for many random draws: the tail mean is at least the mean.
    rng = np.random.default_rng(0)
    for _ in range(20):
        lw, jw = rng.normal(size=37), rng.normal(size=(37, 3))
        t, g, _ = gradient.reduce_worlds(lw, jw, tail_fraction=0.1)
        idx = np.sort(np.argsort(lw)[-4:])  # ceil(3.7) = 4
        assert t == pytest.approx(np.sort(lw)[-4:].mean()) and t >= lw.mean()
        np.testing.assert_allclose(g, jw[idx].mean(axis=0), rtol=1e-5, atol=1e-7)
    all_loss, _, _ = gradient.reduce_worlds(loss, jac, counts=counts)
    assert counts["tail"] == 5 and all_loss == pytest.approx(np.nanmean(loss))


def test_world_clip_caps_an_outlier_world_at_a_multiple_of_the_median_norm():
    jac = np.array([[0.1, 0.0], [0.0, 0.2], [0.15, 0.0], [30.0, -40.0]])  # norms 0.1, 0.2, 0.15, 50
    loss = np.ones(4)
    _, plain, _ = gradient.reduce_worlds(loss, jac)
    counts = {}
    _, clipped, n_ok = gradient.reduce_worlds(loss, jac, world_clip=2.0, counts=counts)
    assert n_ok == 4 and counts["clipped"] == 1
    cap = 2.0 * np.median([0.1, 0.2, 0.15, 50.0])  # 0.35
    expect = (jac[0] + jac[1] + jac[2] + jac[3] * cap / 50.0) / 4
    np.testing.assert_allclose(clipped, expect, rtol=1e-6)
    np.testing.assert_allclose(plain, jac.mean(axis=0), rtol=1e-6)
