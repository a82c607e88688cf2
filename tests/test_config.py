"""Configuration validation: one clear error line naming the key, exit code 2."""
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from bhr6p_jax import config as config_lib
from bhr6p_jax.planning import GaitConfig


def _cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "bhr6p_jax.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def test_defaults_build():
    cfg = config_lib.build({})
    assert cfg.gait == GaitConfig(speed_kmh=4.09)  # the paper's speed, not the planner's default
    assert cfg.run.controller == "hierarchical"


@pytest.mark.parametrize(
    "data, key",
    [
        ({"gait": {"speed": 3.0}}, "gait.speed"),
        ({"gaits": {}}, "gaits"),
        ({"run": {"batch": 0}}, "batch"),
        ({"run": {"batch": config_lib.MAX_BATCH + 1}}, "batch"),
        ({"run": {"batch": 2.5}}, "run.batch"),
        ({"gait": {"speed_kmh": "fast"}}, "gait.speed_kmh"),
        ({"gait": {"speed_kmh": -1.0}}, "speed_kmh"),
        ({"run": {"controller": "pid"}}, "controller"),
        ({"controller": {"holding.z.nope": 1.0}}, "controller.holding.z.nope"),
        ({"engine": {"control_dt_s": 0.002}}, "engine.control_dt_s"),
        ({"engine": {"scan_unroll": 0}}, "engine.scan_unroll"),
        ({"engine": {"window_steps": -1}}, "engine.window_steps"),
        ({"engine": {"ft_noise_n": -0.1}}, "engine.ft_noise_n"),
    ],
)
def test_bad_values_name_the_key(data, key):
    with pytest.raises(config_lib.ConfigError) as err:
        config_lib.build(data)
    msg = str(err.value)
    assert key in msg and "\n" not in msg


def test_paper_controller_and_its_overrides():
    from bhr6p_jax.control import params as params_lib
    from bhr6p_jax.sim import runner

    cfg = config_lib.build({"run": {"controller": "paper"}, "controller": {"holding.z.k1": 2.0e6}})
    assert cfg.run.controller == "paper" and cfg.controller == {"holding.z.k1": 2.0e6}
    assert config_lib.build({}, {"run.controller": "paper"}).run.controller == "paper"
    for name in ("hierarchical", "paper"):
        _, params, _ = runner.controller_and_params(name, cfg.controller)
        assert float(params_lib.flatten_dotted(params)["holding.z.k1"]) == 2.0e6
    for name in ("spring_damper", "position"):
        with pytest.raises(config_lib.ConfigError) as err:
            runner.controller_and_params(name, cfg.controller)
        msg = str(err.value)
        assert "\n" not in msg and "holding.z.k1" in msg and "paper" in msg and repr(name) in msg


def test_unknown_controller_is_one_line_naming_the_choices():
    with pytest.raises(config_lib.ConfigError) as err:
        config_lib.build({"run": {"controller": "papers"}})
    msg = str(err.value)
    assert "\n" not in msg and "controller" in msg
    assert all(name in msg for name in config_lib.CONTROLLERS)


def test_cli_unknown_controller_exits_2_with_one_line():
    res = _cli("rollout", "--controller", "pid", "--json")
    assert res.returncode == 2 and res.stdout == ""
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "paper" in lines[0], res.stderr


def test_batch_bound_is_inclusive():
    # a GPU holds millions of worlds at once (chunks above that), so the bound is far above 1 M
    assert config_lib.MAX_BATCH > 4_000_000
    assert config_lib.build({"run": {"batch": config_lib.MAX_BATCH}}).run.batch == config_lib.MAX_BATCH


def test_controller_value_out_of_bounds():
    from bhr6p_jax.control.params import BOUNDS

    name, (lo, hi, _) = next(iter(BOUNDS.items()))
    with pytest.raises(config_lib.ConfigError, match=name):
        config_lib.build({"controller": {name: hi * 10 + 1}})


def test_cli_bad_key_exits_2_with_one_line(tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(textwrap.dedent("""
        gait:
          speed_kmh: 3.0
          stepp_period_s: 0.4
    """))
    res = _cli("rollout", "--config", str(cfg), "--json")
    assert res.returncode == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "gait.stepp_period_s" in lines[0], res.stderr
    assert res.stdout == ""


def test_cli_missing_file_and_bad_flag(tmp_path):
    res = _cli("rollout", "--config", str(tmp_path / "nope.yaml"))
    assert res.returncode == 2 and "not found" in res.stderr and "Traceback" not in res.stderr
    res = _cli("rollout", "--batch", "many")
    assert res.returncode == 2 and res.stderr.startswith("error:")
    res = _cli("rollout", "--speed-kmh", "-3")
    assert res.returncode == 2 and "speed_kmh" in res.stderr and "Traceback" not in res.stderr


def test_memory_probe_bad_limits_are_one_line():
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "memory_probe.py"
    # a CPU reports no allocator limit: verifying the largest batch there needs one stated
    for flag, value in (("--limit-bytes", "-1"), ("--fraction", "1.5"), ("--verify-seconds", "0.1")):
        res = subprocess.run([sys.executable, str(script), flag, value], capture_output=True, text=True, timeout=120,
                             env={**os.environ, "JAX_PLATFORMS": "cpu"})
        assert res.returncode == 2 and res.stderr.startswith(f"error: {flag}") and "Traceback" not in res.stderr


def test_paper_config_is_valid_and_matches_defaults():
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "configs" / "paper.yaml"
    cfg = config_lib.build(config_lib.load_yaml(path))
    assert cfg.gait.speed_kmh == pytest.approx(4.09)
    assert cfg.run.controller == "hierarchical"
    import dataclasses

    from bhr6p_jax.control import hierarchy, params

    assert dataclasses.replace(cfg.gait, speed_kmh=3.0) == GaitConfig()
    defaults = params.flatten_dotted(hierarchy.default_hierarchy_params())
    assert set(cfg.controller) == set(defaults)
    for name, value in cfg.controller.items():
        np.testing.assert_allclose(value, np.asarray(defaults[name]), rtol=1e-5, err_msg=name)


def test_yaml_exponent_without_dot_is_a_number():
    cfg = config_lib.build({"gait": {"preview_r": "1e-6"}, "controller": {"holding.z.k1": "2e6"}})
    assert cfg.gait.preview_r == pytest.approx(1e-6)


def test_bad_cpu_threads_setting_is_one_line_and_exit_2():
    from bhr6p_jax import runtime

    env = {runtime.CPU_THREADS_ENV: "two"}
    with pytest.raises(ValueError, match=runtime.CPU_THREADS_ENV) as err:
        runtime.configure_process(env)
    assert "\n" not in str(err.value) and env == {runtime.CPU_THREADS_ENV: "two"}  # nothing set
    if hasattr(os, "sched_getaffinity"):
        cpus = os.sched_getaffinity(0)
        runtime.configure_process({})  # unset: the affinity stays
        assert os.sched_getaffinity(0) == cpus
    # the command line turns it into its one error line and exit code 2
    res = subprocess.run([sys.executable, "-m", "bhr6p_jax.cli", "params"], capture_output=True, text=True,
                         timeout=120, env={**os.environ, runtime.CPU_THREADS_ENV: "two"})
    assert res.returncode == 2 and res.stderr == f"error: {err.value}\n", res.stderr


def test_cpu_scheduler_flag_is_added_once_and_never_over_the_users():
    import importlib.util

    from bhr6p_jax import runtime

    flag = runtime.CPU_SCHEDULER_FLAG
    gpu = any(importlib.util.find_spec(p) for p in ("jax_cuda12_plugin", "jax_cuda13_plugin"))
    env = {"XLA_FLAGS": "--xla_dump_to=/dev/null"}
    runtime.configure_process(env)
    assert env["XLA_FLAGS"] == ("--xla_dump_to=/dev/null" if gpu else f"--xla_dump_to=/dev/null {flag}")
    runtime.configure_process(env)  # a second call adds nothing
    assert env["XLA_FLAGS"].count("concurrency_optimized") == (0 if gpu else 1)
    mine = {"XLA_FLAGS": "--xla_cpu_enable_concurrency_optimized_scheduler=true"}
    runtime.configure_process(mine)
    assert mine["XLA_FLAGS"] == "--xla_cpu_enable_concurrency_optimized_scheduler=true"
    other = {"JAX_PLATFORMS": "cuda"}
    runtime.configure_process(other)
    assert "XLA_FLAGS" not in other


def test_importing_the_package_sets_nothing_process_wide():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    code = "import os, bhr6p_jax, jax; print(os.environ.get('XLA_FLAGS'), jax.config.jax_compilation_cache_dir)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, env=env)
    assert res.returncode == 0 and res.stdout == "None None\n", (res.stdout, res.stderr[-2000:])
