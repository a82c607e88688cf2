"""Bad input on the command line: one ``error:`` line naming the flag or key, exit code 2, and
nothing compiled; a rollout folder written whole or not at all.

Every case runs through :func:`bhr6p_jax.cli.main` in this process, with every entry point that
compiles a program replaced by one that fails the test, so that the corpus takes seconds.
"""
import json
import os
from pathlib import Path

import jax
import numpy as np
import pytest
import yaml

from bhr6p_jax import cli
from bhr6p_jax import config as config_lib
from bhr6p_jax.sim import engine, runner

SWEEP = {
    "parameters": {"holding.z.k1": {"low": 5.0e5, "high": 8.0e6, "scale": "log"}},
    "method": "sobol", "candidates": 2, "worlds": 2, "seconds": 0.5, "seed": 0, "terrain": "flat",
    "speed_kmh": 4.09, "controller": "hierarchical", "chunk_worlds": 2,
}
TUNE = {
    "parameters": {"holding.z.k1": {}},
    "terrain": "flat", "speed_kmh": 4.09, "iterations": 1,
    "train": {"worlds": 2, "seconds": 0.5, "seed": 100}, "heldout": {"worlds": 2, "seconds": 0.5, "seed": 9000},
}
SECRET = "hunter2-do-not-echo"  # in a file that is not a terrain: no error may quote it


class Compiled(AssertionError):
    pass


@pytest.fixture
def no_compile(monkeypatch):
    """Fail on any compile: the rollout's preparation, the engine's rollout, an AOT compile."""
    def refuse(*args, **kwargs):
        raise Compiled("bad input reached a compile")

    monkeypatch.setattr(runner, "prepare_sharded", refuse)
    monkeypatch.setattr(engine, "make_rollout", refuse)
    monkeypatch.setattr(jax.stages.Lowered, "compile", refuse)


def _files(d: Path) -> dict:
    """The corpus's files in ``d``, by name."""
    def dump(name, data):
        (d / name).write_text(yaml.safe_dump(data, sort_keys=False))

    (d / "binary.yaml").write_bytes(bytes(range(256)) * 4)
    (d / "nul.yaml").write_bytes(b"run:\n  batch: 2\x00\n")
    (d / "empty.yaml").write_text("")
    (d / "a_folder").mkdir()
    (d / "not_yaml.yaml").write_text("run: [1, 2\n")
    (d / "deep.yaml").write_text("[" * 20000)
    (d / "a_file").write_text("x")
    with open(d / "huge.yaml", "wb") as f:  # sparse: its size, not its reading, is what is refused
        f.truncate(60 << 20)
    (d / "secret").write_text(f"root:x:0:0:{SECRET}:/root:/bin/sh\n")
    full = d / "full"
    full.mkdir()
    (full / "notes.txt").write_text("keep me")
    dump("list.yaml", [1, 2])
    dump("run_not_mapping.yaml", {"run": 5})
    dump("unknown_section.yaml", {"gaits": {}})
    dump("speed_high.yaml", {"gait": {"speed_kmh": 30.0}})
    dump("bool_param.yaml", {"controller": {"holding.z.r": True}})
    dump("bool_vector.yaml", {"controller": {"balance.pitch.q": [True, 1.0, 1.0]}})
    dump("bool_batch.yaml", {"run": {"batch": True}})
    dump("derived.yaml", {"engine": {"control_dt_s": 0.004}})
    dump("engine_unknown.yaml", {"engine": {"scan_unrol": 2}})
    dump("vector_size.yaml", {"controller": {"balance.pitch.q": [1.0, 2.0]}})
    dump("seed_huge.yaml", {"run": {"seed": 2**70}})
    dump("terrain_kind.yaml", {"kind": "lava"})
    dump("terrain_list.yaml", [1])
    dump("terrain_range.yaml", {"kind": "stairs", "height_m": [0.05, 0.01]})
    dump("sweep_empty_params.yaml", {**SWEEP, "parameters": {}})
    dump("sweep_bool_low.yaml", {**SWEEP, "parameters": {"holding.z.k1": {"low": True}}})
    dump("sweep_bool_candidates.yaml", {**SWEEP, "candidates": True})
    dump("sweep_seed.yaml", {**SWEEP, "seed": 2**70})
    dump("sweep_method.yaml", {**SWEEP, "method": "bayes"})
    dump("sweep_passwd.yaml", {**SWEEP, "terrain": "../../etc/passwd"})
    dump("sweep_secret.yaml", {**SWEEP, "terrain": "secret"})
    dump("sweep_secret_path.yaml", {**SWEEP, "terrain": "./secret"})
    (d / "sub").mkdir()
    dump("sub/sweep_relative.yaml", {**SWEEP, "terrain": "missing_course.yaml"})
    dump("sweep.yaml", SWEEP)
    dump("tune_empty_params.yaml", {**TUNE, "parameters": {}})
    dump("tune_passwd.yaml", {**TUNE, "terrain": "../../etc/passwd"})
    dump("tune_bool.yaml", {**TUNE, "iterations": True})
    dump("tune.yaml", TUNE)
    dump("config_terrain.yaml", {"run": {"terrain": "../etc/passwd"}})
    return {p.relative_to(d).as_posix(): p for p in d.rglob("*")}


# (arguments, words the one line must hold); "{name}" is the corpus file ``name``.
CASES = [
    # rollout flags
    (["rollout", "--seed", str(2**70)], ["run.seed"]),
    (["rollout", "--seed", "-1"], ["run.seed"]),
    (["rollout", "--batch", "0"], ["run.batch"]),
    (["rollout", "--batch", "many"], ["--batch"]),
    (["rollout", "--seconds", "nan"], ["run.seconds"]),
    (["rollout", "--seconds", "inf"], ["run.seconds"]),
    (["rollout", "--seconds", "0"], ["run.seconds"]),
    (["rollout", "--speed-kmh", "-3"], ["gait.speed_kmh"]),
    (["rollout", "--speed-kmh", "40"], ["gait.speed_kmh"]),
    (["rollout", "--trace-every", "-1"], ["engine.trace_every"]),
    (["rollout", "--controller", "pid"], ["run.controller", "paper"]),
    (["rollout", "--terrain", "no_such_course"], ["no_such_course", "known"]),
    (["rollout", "--terrain", "../../etc/passwd"], ["../../etc/passwd", ".yaml"]),
    (["rollout", "--terrain", "{secret}"], [".yaml"]),
    (["rollout", "--terrain", "{binary.yaml}"], ["binary.yaml", "not a text file"]),
    (["rollout", "--terrain", "{empty.yaml}"], ["empty.yaml", "empty"]),
    (["rollout", "--terrain", "{terrain_kind.yaml}"], ["terrain.kind"]),
    (["rollout", "--terrain", "{terrain_list.yaml}"], ["terrain_list.yaml", "mapping"]),
    (["rollout", "--terrain", "{terrain_range.yaml}"], ["terrain.height_m"]),
    (["rollout", "--terrain", "{missing.yaml}"], ["missing.yaml", "not found"]),
    (["rollout", "--overwrite"], ["--overwrite", "--out"]),
    # rollout --out
    (["rollout", "--out", "{a_file}"], ["--out", "a_file", "is a file"]),
    (["rollout", "--out", "{a_file}/sub"], ["--out", "a_file", "is a file"]),
    (["rollout", "--out", "{full}"], ["--out", "not empty", "--overwrite"]),
    (["rollout", "--out", "{full}", "--overwrite"], ["--out", "not a rollout's"]),
    # config files
    (["rollout", "--config", "{missing.yaml}"], ["missing.yaml", "not found"]),
    (["rollout", "--config", "{a_folder}"], ["a_folder", "folder"]),
    (["rollout", "--config", "{binary.yaml}"], ["binary.yaml", "not a text file"]),
    (["rollout", "--config", "{nul.yaml}"], ["nul.yaml", "not a text file"]),
    (["rollout", "--config", "{huge.yaml}"], ["huge.yaml", "MiB"]),
    (["rollout", "--config", "{not_yaml.yaml}"], ["not_yaml.yaml", "not valid YAML"]),
    (["rollout", "--config", "{deep.yaml}"], ["deep.yaml", "nested"]),
    (["rollout", "--config", "{list.yaml}"], ["list.yaml", "mapping"]),
    (["rollout", "--config", "{run_not_mapping.yaml}"], ["run", "mapping"]),
    (["rollout", "--config", "{unknown_section.yaml}"], ["gaits", "known"]),
    (["rollout", "--config", "{speed_high.yaml}"], ["gait.speed_kmh"]),
    (["rollout", "--config", "{bool_param.yaml}"], ["controller.holding.z.r", "number"]),
    (["rollout", "--config", "{bool_vector.yaml}"], ["controller.balance.pitch.q", "number"]),
    (["rollout", "--config", "{bool_batch.yaml}"], ["run.batch", "integer"]),
    (["rollout", "--config", "{derived.yaml}"], ["engine.control_dt_s"]),
    (["rollout", "--config", "{vector_size.yaml}"], ["controller.balance.pitch.q"]),
    (["rollout", "--config", "{seed_huge.yaml}"], ["run.seed"]),
    (["rollout", "--config", "{config_terrain.yaml}"], ["../etc/passwd", ".yaml"]),
    # sweeps
    (["sweep", "{missing.yaml}"], ["missing.yaml", "not found"]),
    (["sweep", "{a_folder}"], ["a_folder", "folder"]),
    (["sweep", "{binary.yaml}"], ["binary.yaml", "not a text file"]),
    (["sweep", "{huge.yaml}"], ["huge.yaml", "MiB"]),
    (["sweep", "{sweep_empty_params.yaml}"], ["parameters", "empty"]),
    (["sweep", "{sweep_bool_low.yaml}"], ["parameters.holding.z.k1.low"]),
    (["sweep", "{sweep_bool_candidates.yaml}"], ["candidates", "integer"]),
    (["sweep", "{sweep_seed.yaml}"], ["seed"]),
    (["sweep", "{sweep_method.yaml}"], ["method", "bayes"]),
    (["sweep", "{sweep_passwd.yaml}"], ["terrain", ".yaml"]),
    (["sweep", "{sweep_secret.yaml}"], ["terrain", "secret"]),
    (["sweep", "{sweep_secret_path.yaml}"], ["terrain", ".yaml"]),
    (["sweep", "{sub/sweep_relative.yaml}"], ["terrain", "sub", "missing_course.yaml", "not found"]),
    (["sweep", "{sweep.yaml}", "--dry-run", "--out", "{a_file}"], ["--out", "is a file"]),
    (["sweep", "{sweep.yaml}", "--out", "{a_file}"], ["--out", "is a file"]),
    (["sweep", "{sweep.yaml}", "--out", "{a_folder}", "--resume"], ["--resume", "nothing to resume"]),
    (["sweep", "{sweep.yaml}", "--resume", "--overwrite"], ["--resume", "--overwrite"]),
    # tuning
    (["tune", "{binary.yaml}"], ["binary.yaml", "not a text file"]),
    (["tune", "{tune_empty_params.yaml}"], ["parameters", "empty"]),
    (["tune", "{tune_passwd.yaml}"], ["terrain", ".yaml"]),
    (["tune", "{tune_bool.yaml}"], ["iterations"]),
    (["tune", "{tune.yaml}", "--out", "{a_file}"], ["--out", "is a file"]),
    (["tune", "{tune.yaml}", "--out", "{a_folder}", "--resume"], ["--resume", "nothing to resume"]),
    # reproduce and report
    (["reproduce", "fig9", "--out", "{a_file}"], ["--out", "is a file"]),
    (["reproduce", "table2", "--config", "{binary.yaml}"], ["binary.yaml", "not a text file"]),
    (["report", "{missing_folder}"], ["missing_folder"]),
    (["report", "{a_file}"], ["a_file"]),
    (["report", "{full}", "--out", "{a_file}/r.html"], ["--out", "is a file"]),
    (["report", "{full}", "--out", "{a_folder}"], ["--out", "folder"]),
    (["render", "{missing_folder}"], ["missing_folder", "not found"]),
    (["render", "{a_folder}"], ["a_folder", "not a rollout"]),
    (["render", "{full}"], ["full"]),
]


def _expand(arg: str, files: dict, d: Path) -> str:
    if arg.startswith("{") and "}" in arg:
        name, rest = arg[1:].split("}", 1)
        return str(files.get(name, d / name)) + rest
    return arg


def test_every_bad_input_is_one_line_exit_2_before_any_compile(tmp_path, monkeypatch, capsys, no_compile):
    assert len(CASES) >= 30
    files = _files(tmp_path)
    monkeypatch.chdir(tmp_path)  # default output folders of the sweep and tuning files land here
    failures = []
    for args, words in CASES:
        argv = [_expand(a, files, tmp_path) for a in args]
        try:
            code = cli.main(argv)
        except SystemExit as exit_:  # argparse's own errors
            code = exit_.code
        out, err = capsys.readouterr()
        lines = err.splitlines()
        ok = (code == 2 and out == "" and len(lines) == 1 and lines[0].startswith("error: ")
              and all(w in lines[0] for w in words) and SECRET not in err and "Traceback" not in err)
        if not ok:
            failures.append(f"{' '.join(args)} -> exit {code}: {err.strip()[:300]!r} (wanted {words})")
    assert not failures, "\n".join(failures)
    assert (files["full"] / "notes.txt").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no probe left


def test_the_engine_lists_only_keys_it_accepts():
    with pytest.raises(config_lib.ConfigError) as err:
        config_lib.build({"engine": {"scan_unrol": 2}})
    known = str(err.value).split("known: ", 1)[1].rstrip(")").split(", ")
    assert "control_dt_s" not in known and "walk_start_s" not in known and "scan_unroll" in known
    for key in known:  # each listed key is taken (with its default value)
        from bhr6p_jax.sim.engine import EngineConfig

        value = getattr(EngineConfig(), key)
        config_lib.build({"engine": {key: value if not hasattr(value, "__dataclass_fields__") else {}}})


def test_messages_name_the_files_keys_not_classes():
    with pytest.raises(config_lib.ConfigError) as err:
        config_lib.build({"gait": {"speed_kmh": 30.0}})
    assert "gait.speed_kmh" in str(err.value) and "GaitConfig" not in str(err.value)


def test_a_terrain_file_named_by_a_sweep_is_read_beside_it(tmp_path, monkeypatch):
    from bhr6p_jax import tune

    (tmp_path / "courses").mkdir()
    (tmp_path / "courses" / "step.yaml").write_text("kind: stairs\nheight_m: 0.03\n")
    (tmp_path / "sweeps").mkdir()
    path = tmp_path / "sweeps" / "s.yaml"
    path.write_text(yaml.safe_dump({**SWEEP, "terrain": "../courses/step.yaml"}))
    monkeypatch.chdir(tmp_path / "courses")  # not where the sweep file is
    sweep = tune.load(path)
    assert Path(sweep.terrain) == (tmp_path / "courses" / "step.yaml").resolve()
    assert runner.terrain_spec(sweep.terrain).params.height_m.lo == 0.03


def test_the_default_speed_is_the_papers():
    assert config_lib.build({}).gait.speed_kmh == 4.09
    assert config_lib.build({}, {"gait.speed_kmh": 3.0}).gait.speed_kmh == 3.0


# -- a rollout folder: whole or not at all -----------------------------------------------------


def _fake_result(seed: int, batch: int = 2) -> runner.Result:
    """A rollout's result without simulating (the folder's writing is what is tested)."""
    cfg = config_lib.build({}, {"run.batch": batch, "run.seed": seed, "run.seconds": 1.0})
    metrics = {"fallen": np.zeros(batch, bool), "diverged": np.zeros(batch, bool),
               "fall_time_s": np.full(batch, np.inf), "impact_peak_n": np.full(batch, 500.0 + seed),
               "speed_kmh": np.full(batch, 4.0), "distance_m": np.ones(batch), "lateral_drift_m": np.zeros(batch),
               "heading_error_rad": np.zeros(batch), "zmp_rms_m": np.full(batch, 0.01),
               "force_rms_n": np.full(batch, 10.0)}
    traces = {"time_s": np.tile(np.arange(3) * 0.02, (batch, 1))}
    return runner.Result(metrics, traces, 0.0, 0.0, cfg, {}, None)


@pytest.fixture
def fake_run(monkeypatch):
    """``runner.run`` that returns a made-up result for the config's seed."""
    monkeypatch.setattr(runner, "run", lambda cfg, show_progress=True: _fake_result(cfg.run.seed, cfg.run.batch))


def _rollout(out, *extra) -> int:
    return cli.main(["rollout", "--batch", "2", "--seconds", "1", "--quiet", "--json", "--out", str(out), *extra])


def test_a_rollout_killed_between_two_files_leaves_the_old_folder(tmp_path, fake_run, monkeypatch, capsys):
    from bhr6p_jax import _io

    out = tmp_path / "run"
    assert _rollout(out, "--seed", "0") == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert set(before) == {"metrics.json", "summary.json", "config.yaml", "traces.npz", "result.json"}

    real, written = _io._write_file, []

    def write_then_die(path, data):
        if written:
            raise KeyboardInterrupt  # as a Ctrl-C between the first file and the second
        written.append(path.name)
        real(path, data)

    monkeypatch.setattr(_io, "_write_file", write_then_die)
    assert _rollout(out, "--seed", "1", "--overwrite") == 130
    assert written == ["metrics.json"]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # no half-written folder beside it

    monkeypatch.setattr(_io, "_write_file", real)
    assert _rollout(out, "--seed", "1") == 2  # not empty: refused without --overwrite
    assert "--overwrite" in capsys.readouterr().err
    assert _rollout(out, "--seed", "1", "--overwrite") == 0
    assert json.loads((out / "metrics.json").read_text())["impact_peak_n"] == [501.0, 501.0]
    assert yaml.safe_load((out / "config.yaml").read_text())["run"]["seed"] == 1
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_a_rollout_into_a_new_or_empty_folder(tmp_path, fake_run):
    (tmp_path / "empty").mkdir()
    assert _rollout(tmp_path / "empty") == 0 and (tmp_path / "empty" / "result.json").is_file()
    assert _rollout(tmp_path / "new" / "deeper") == 0 and (tmp_path / "new" / "deeper" / "metrics.json").is_file()
    mode = os.stat(tmp_path / "new" / "deeper").st_mode & 0o777
    assert mode == 0o777 & ~_umask()  # as a plain mkdir makes it, not a private temporary folder


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# -- what a run reports ------------------------------------------------------------------------


def test_a_sweep_table_shows_diverged_worlds_and_counts_them_as_failures():
    from bhr6p_jax import tune
    from bhr6p_jax.tune import sweep as sweep_lib

    objective = sweep_lib.Objective(max_fall_rate=0.25)
    n = 4
    base = {"fallen": np.zeros(n, bool), "impact_peak_n": np.full(n, 600.0), "speed_kmh": np.full(n, 4.0),
            "zmp_rms_m": np.full(n, 0.01), "force_rms_n": np.full(n, 10.0)}
    stood = sweep_lib.candidate_metrics({**base, "diverged": np.zeros(n, bool)}, objective)
    diverged = sweep_lib.candidate_metrics({**base, "diverged": np.ones(n, bool)}, objective)
    assert diverged["fall_rate"] == 0.0 and diverged["diverged"] == 1.0 and not diverged["feasible"]
    rows = tune.rank([{"candidate": 0, **diverged}, {"candidate": 1, **stood}])
    result = sweep_lib.SweepResult(2, 2, Path("results.csv"), rows, None, None, 0.0)
    lines = tune.format_top(result).splitlines()
    head = lines[0].split()
    assert "diverged" in head
    # the candidate that diverged everywhere ranks last, infeasible: no falls, all diverged
    rank, cand, score, flag, fall, _, _, div = lines[3].split()[:8]
    assert (rank, cand, flag, fall, div) == ("2", "0", "(x)", "0.00", "1.00"), lines[3]


CACHE_PROBE = r"""
import sys
import jax
import jax.numpy as jnp
from bhr6p_jax import progress

jax.config.update("jax_compilation_cache_dir", sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
with progress.compiling("a small program", True):
    jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.0).lower(jnp.ones(7)).compile()
"""


def test_a_program_from_the_persistent_cache_is_not_reported_as_compiled(tmp_path):
    import subprocess
    import sys

    env = {**os.environ, "JAX_PLATFORMS": "cpu", "BHR6P_JAX_CACHE_DIR": "off"}
    lines = []
    for _ in range(2):
        proc = subprocess.run([sys.executable, "-c", CACHE_PROBE, str(tmp_path / "cache")], env=env,
                              capture_output=True, text=True, timeout=120)
        assert proc.returncode == 0, proc.stderr[-2000:]
        lines.append(proc.stderr.strip().splitlines()[-1])
    assert lines[0].startswith("preparing a small program ... compiled in "), lines
    assert lines[1].startswith("preparing a small program ... loaded from the compilation cache in "), lines
