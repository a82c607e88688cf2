"""Sweeps: validation, candidate draws, the dry run, a sweep killed and resumed, best.yaml.

One tiny sweep (3 candidates x 2 worlds x 0.5 s in chunks of 5 worlds, so that one candidate
spans both chunks and the last chunk is padded) is compiled once in this process; the CLI run
in a subprocess (killed after its first chunk) loads the same program from the persistent
compilation cache.
"""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from bhr6p_jax import cli
from bhr6p_jax import config as config_lib
from bhr6p_jax import tune
from bhr6p_jax.tune import sweep as sweep_lib
from bhr6p_jax.control.params import BOUNDS

REPO = Path(__file__).resolve().parents[1]
FIRST_ROW_TIMEOUT_S = 240.0

TINY = {
    "parameters": {
        "holding.z.k1": {"low": 5.0e5, "high": 8.0e6, "scale": "log"},
        "compliance.z.k1": {"low": 1.0e7, "high": 1.0e8},
    },
    "method": "sobol",
    "candidates": 3,
    "worlds": 2,
    "seconds": 0.5,
    "seed": 0,
    "terrain": "flat",
    "speed_kmh": 4.09,
    "controller": "hierarchical",
    "chunk_worlds": 5,
}


def _sweep(out, **changes):
    data = {**TINY, **changes}
    return tune.parse(data, out=str(out))


def _write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _cli(*args):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return [sys.executable, "-m", "bhr6p_jax.cli", *map(str, args)], env


def _rows(path: Path) -> list[str]:
    return path.read_text().splitlines()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "reference"
    result = tune.run(_sweep(out), show_progress=False)
    return result, out


# -- validation ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "changes, key",
    [
        ({"candidatez": 3}, "candidatez"),
        ({"method": "bayes"}, "method"),
        ({"parameters": {"holding.z.kk1": {}}}, "parameters.holding.z.kk1"),
        ({"parameters": {"holding.z.k1": {"low": 8e6, "high": 5e5}}}, "parameters.holding.z.k1.low"),
        ({"parameters": {"holding.z.k1": {"high": 1e9}}}, "parameters.holding.z.k1.high"),
        ({"parameters": {"holding.z.k1": {"scale": "cubic"}}}, "parameters.holding.z.k1.scale"),
        ({"parameters": {"holding.z.k1": {"step": 2}}}, "parameters.holding.z.k1.step"),
        ({"parameters": {"holding.z.q[3]": {}}}, "parameters.holding.z.q[3]"),
        ({"parameters": {"holding.z.q": {}, "holding.z.q[1]": {}}}, "parameters.holding.z.q[1]"),
        ({"parameters": {"balance.pitch.t_s": [0.1, 5.0]}}, "parameters.balance.pitch.t_s[1]"),
        ({"parameters": {"holding.z.k1": {}}, "method": "grid", "candidates": None}, "parameters.holding.z.k1"),
        ({"method": "grid", "parameters": {"holding.z.k1": [1e6, 2e6]}}, "candidates"),
        ({"objective": {"fall_weight": 1.0}}, "objective.fall_weight"),
        ({"objective": {"max_fall_rate": 2.0}}, "objective.max_fall_rate"),
        ({"worlds": 0}, "worlds"),
        ({"seconds": "long"}, "seconds"),
        ({"terrain": "moon"}, "terrain"),
        ({"controller": "pid"}, "controller"),
        ({"engine": {"heading": {"gain_per_sec": 3.0}}}, "engine.heading.gain_per_sec"),
        ({"engine": 3}, "engine"),
        ({"controller": "paper", "parameters": {"stabilizer.dcm_gain_scale": {}}}, "parameters.stabilizer.dcm_gain_scale"),
        ({"gait": {"speed_kmh": 3.0}}, "gait.speed_kmh"),
        ({"gait": {"foot_lift_m": -0.1}}, "gait.foot_lift_m"),
    ],
)
def test_bad_sweeps_name_the_key(changes, key):
    data = {**TINY, **changes}
    data = {k: v for k, v in data.items() if v is not None}
    with pytest.raises(config_lib.ConfigError) as err:
        tune.parse(data)
    msg = str(err.value)
    assert key in msg and "\n" not in msg


def test_shipped_sweeps_and_configs_parse():
    """Every file under sweeps/ parses, and every config under configs/ builds."""
    sweeps = sorted((REPO / "sweeps").glob("*.yaml"))
    assert {f.stem for f in sweeps} >= {"quick", "fig10_stairs_cpu", "step_up_clamps_cpu"}
    for f in sweeps:
        s = tune.load(f)
        assert len(tune.candidates(s)) >= 1, f.name
    for f in sorted((REPO / "configs").glob("*.yaml")):
        config_lib.build(config_lib.load_yaml(f))
    step_up = config_lib.build(config_lib.load_yaml(REPO / "configs" / "step_up.yaml"))
    assert step_up.controller["holding.clamp_z_m"] == 0.056 and step_up.gait.speed_kmh == 4.09


def test_gait_and_engine_sections_reach_the_rollouts_and_the_best_config():
    """A sweep file's ``gait`` and ``engine`` sections are those of a rollout config: the heading
    hold on, a higher foot lift; they reach the sweep's rollouts, its resolved file and the
    config that replays its best candidate."""
    data = {**TINY, "gait": {"foot_lift_m": 0.06}, "engine": {"heading": {"gain_per_s": 3.0}}}
    sw = tune.parse(data)
    cfg = sw.run_config()
    assert cfg.engine.heading.on and cfg.engine.heading.gain_per_s == 3.0
    assert cfg.gait.foot_lift_m == 0.06 and cfg.gait.speed_kmh == sw.speed_kmh
    assert tune.parse(sw.resolved()) == sw
    best = config_lib.build(sweep_lib.best_config(sw, sweep_lib.candidates(sw)[0]))
    assert best.engine.heading.gain_per_s == 3.0 and best.gait.foot_lift_m == 0.06
    # without them, the resolved file is as before (earlier sweeps' folders still match)
    assert "engine" not in tune.parse(TINY).resolved() and "gait" not in tune.parse(TINY).resolved()


def test_unknown_parameter_names_the_closest():
    with pytest.raises(config_lib.ConfigError, match=r"closest: holding\.z\.k1, "):
        tune.parse({**TINY, "parameters": {"holding.z.kk1": {}}})


def test_cli_bad_sweep_exits_2_with_one_line(tmp_path, capsys):
    path = _write(tmp_path / "bad.yaml", {**TINY, "method": "bayes"})
    assert cli.main(["sweep", str(path), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: method") and err.count("\n") == 1
    assert cli.main(["sweep", str(tmp_path / "missing.yaml")]) == 2
    assert capsys.readouterr().err.startswith("error: sweep file not found")


# -- candidates ------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["random", "sobol", "lhs"])
def test_candidates_are_deterministic_and_within_bounds(method):
    params = {"holding.z.k1": {}, "compliance.z.q[0]": {"low": 1.0, "high": 100.0},
              "fuzzy.k_breakpoints": {}, "balance.pitch.t_s": [0.05, 0.1, 0.2]}
    sweep = tune.parse({**TINY, "method": method, "candidates": 32, "parameters": params})
    a, b = tune.candidates(sweep), tune.candidates(sweep)
    assert len(a) == 32
    for ca, cb in zip(a, b):
        for name in ca:
            np.testing.assert_array_equal(ca[name], cb[name])
    other = tune.candidates(tune.parse({**TINY, "method": method, "candidates": 32, "parameters": params, "seed": 1}))
    assert not np.array_equal(a[0]["holding.z.k1"], other[0]["holding.z.k1"])
    for c in a:
        for name, value in c.items():
            lo, hi, _ = BOUNDS[name]
            assert np.all(value >= np.asarray(lo)) and np.all(value <= np.asarray(hi)), name
        assert np.all(np.diff(c["fuzzy.k_breakpoints"]) >= 0.0)
        assert 1.0 <= c["compliance.z.q"][0] <= 100.0
        assert float(c["balance.pitch.t_s"]) in (0.05, 0.1, 0.2)


def test_grid_is_the_product_of_its_axes():
    sweep = tune.parse({**{k: v for k, v in TINY.items() if k != "candidates"}, "method": "grid",
                        "parameters": {"holding.z.k1": [1e6, 2e6, 4e6],
                                       "compliance.z.k1": {"low": 1e7, "high": 1e8, "levels": 2}}})
    assert sweep.candidates == 6
    got = [(float(c["holding.z.k1"]), float(c["compliance.z.k1"])) for c in tune.candidates(sweep)]
    assert got == [(a, b) for a in (1e6, 2e6, 4e6) for b in (1e7, 1e8)]


def test_resolved_sweep_parses_back_to_itself():
    sweep = tune.parse({**TINY, "parameters": {"holding.z.q": {}, "fuzzy.h_breakpoints[2]": [0.2, 0.3]}})
    again = tune.parse(yaml.safe_load(yaml.safe_dump(sweep.resolved(), sort_keys=False)))
    assert again == sweep


def test_chunk_layout_pads_the_last_chunk():
    chunks = tune.chunk_layout(3, 2, 5)
    assert [n for *_, n in chunks] == [5, 1]
    cand = np.concatenate([c[:n] for c, _, n in chunks])
    world = np.concatenate([w[:n] for _, w, n in chunks])
    assert cand.tolist() == [0, 0, 1, 1, 2, 2] and world.tolist() == [0, 1, 0, 1, 0, 1]
    assert all(len(c) == 5 for c, _, _ in chunks)


def test_metrics_intervals_and_ranking():
    m = {
        "fallen": np.array([True, False, False, False]),
        "diverged": np.array([False, False, False, True]),
        "impact_peak_n": np.array([600.0, 500.0, 550.0, np.nan]),
        "speed_kmh": np.array([1.0, 4.0, 4.1, 0.0]),
        "zmp_rms_m": np.array([0.02, 0.01, 0.015, 0.0]),
        "force_rms_n": np.array([40.0, 30.0, 35.0, 0.0]),
    }
    row = tune.candidate_metrics(m, tune.Objective(1.0, 10.0, 0.25))
    assert row["fall_rate"] == 0.25 and row["diverged"] == 0.25
    assert row["fall_rate_lo"] < 0.25 < row["fall_rate_hi"]
    assert row["impact_peak_n_mean"] == pytest.approx(550.0)
    assert row["impact_peak_n_mean_lo"] < 550.0 < row["impact_peak_n_mean_hi"]
    assert row["score"] == pytest.approx(row["impact_peak_bw_p95"] + 10.0 * 0.5)
    assert not row["feasible"]  # half the worlds failed, more than max_fall_rate
    ranked = tune.rank([{"candidate": 0, "score": 0.1, "feasible": False},
                        {"candidate": 1, "score": 2.0, "feasible": True}])
    assert [r["candidate"] for r in ranked] == [1, 0]


def test_wilson_interval_is_scipys_to_the_rounding_of_z():
    from scipy import stats

    from bhr6p_jax.stats import wilson_interval

    assert wilson_interval(0, 0) == (0.0, 1.0)
    for n in (1, 2, 5, 8, 32, 100, 4096):
        for k in sorted({0, 1, n // 2, n - 1, n}):
            ci = stats.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
            lo, hi = wilson_interval(k, n)
            # 1.96 against the exact 0.975 quantile moves the endpoints by less than 1e-5
            assert lo == pytest.approx(ci.low, abs=1e-5) and hi == pytest.approx(ci.high, abs=1e-5)
            assert 0.0 <= lo <= hi <= 1.0


# -- running ---------------------------------------------------------------------------------


def test_dry_run_prints_the_shape(tmp_path, capsys):
    path = _write(tmp_path / "tiny.yaml", {**TINY, "out": str(tmp_path / "never")})
    assert cli.main(["sweep", str(path), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert "3 (sobol) x 2 worlds" in text
    assert "5 worlds x 125 control steps" in text
    assert "2 (4 padded worlds in the last)" in text
    assert "MiB" in text
    assert not (tmp_path / "never").exists()


def test_sweep_writes_its_folder(reference):
    result, out = reference
    assert result.completed == result.candidates == 3
    lines = _rows(out / "results.csv")
    head = lines[0].split(",")
    assert head[:3] == ["candidate", "holding.z.k1", "compliance.z.k1"]
    assert head[3:] == list(tune.METRIC_COLUMNS)
    assert len(lines) == 4 and all(len(line.split(",")) == len(head) for line in lines)
    for r in result.rows:
        assert r["fall_rate_lo"] <= r["fall_rate"] <= r["fall_rate_hi"]
    assert tune.parse(yaml.safe_load((out / "sweep.yaml").read_text())) == _sweep(out)
    assert {"bhr6p_jax", "jax", "mujoco", "numpy"} <= set(yaml.safe_load((out / "versions.json").read_text()))


def test_best_yaml_is_a_rollout_config(reference):
    result, out = reference
    cfg = config_lib.build(config_lib.load_yaml(out / "best.yaml"))
    assert cfg.run.batch == TINY["worlds"] and cfg.run.seconds == TINY["seconds"]
    assert cfg.gait.speed_kmh == TINY["speed_kmh"]
    for name, value in result.best["parameters"].items():
        assert cfg.controller[name] == pytest.approx(value, rel=1e-12)


def test_same_seed_same_table(reference, tmp_path):
    _, out = reference
    tune.run(_sweep(tmp_path / "again"), show_progress=False)
    assert (tmp_path / "again" / "results.csv").read_bytes() == (out / "results.csv").read_bytes()


def test_existing_results_need_resume_or_overwrite(reference):
    _, out = reference
    with pytest.raises(config_lib.ConfigError, match="--resume"):
        tune.run(_sweep(out), show_progress=False)
    with pytest.raises(config_lib.ConfigError, match="seed") as err:
        tune.run(_sweep(out, seed=1), resume=True, show_progress=False)
    assert "\n" not in str(err.value)


def test_killed_sweep_resumes_to_the_same_table(reference, tmp_path, capsys):
    _, ref_out = reference
    path = _write(tmp_path / "tiny.yaml", TINY)
    out = tmp_path / "killed"
    table = out / "results.csv"
    cmd, env = _cli("sweep", path, "--out", out, "--quiet", "--chunk-delay-s", 60)
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + FIRST_ROW_TIMEOUT_S
        while time.monotonic() < deadline and proc.poll() is None:
            if table.exists() and len(_rows(table)) >= 2:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    partial = _rows(table)
    head = partial[0].split(",")
    assert 2 <= len(partial) < 4 and all(len(line.split(",")) == len(head) for line in partial)

    # The rerun goes through the CLI in this process, which holds the compiled rollout already.
    assert cli.main(["sweep", str(path), "--out", str(out), "--resume", "--quiet", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["candidates"] == summary["completed"] == 3
    assert set(summary) >= {"candidates", "completed", "table", "best", "wall_s"}
    assert table.read_bytes() == (ref_out / "results.csv").read_bytes()
