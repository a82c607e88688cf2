"""``bhr6p sweep --distributed``: launch settings, bad flags, a missing coordinator, and two
processes on loopback whose table equals a one-process run's byte for byte.

Both runs resume the same results folder, which holds candidates 1 and 3 of five (with made-up
metrics: a resume keeps finished rows as they are).  The three chunks left go round-robin:
process 0 takes chunks 0 and 4, process 1 chunk 2 and then sends an empty round; process 0
alone writes.  The two processes compile side by side (process 1 always compiles: its program
is for its own device, and JAX writes the persistent cache from process 0 only); the
one-process run after them loads process 0's program from the persistent cache.
"""
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import jax
import numpy as np
import pytest
import yaml

from bhr6p_jax import cli
from bhr6p_jax import config as config_lib
from bhr6p_jax import tune
from bhr6p_jax.tune import distributed

REPO = Path(__file__).resolve().parents[1]
PROCESS_TIMEOUT_S = 480.0
MISSING_COORDINATOR_TIMEOUT_S = 1.0
SWEEP = {
    "parameters": {"holding.z.k1": {"low": 5.0e5, "high": 8.0e6, "scale": "log"},
                   "compliance.z.k1": {"low": 1.0e7, "high": 1.0e8}},
    "method": "sobol", "candidates": 5, "worlds": 2, "seconds": 0.5, "seed": 0, "terrain": "flat",
    "speed_kmh": 4.09, "controller": "hierarchical", "chunk_worlds": 2,
}
DONE_BEFORE = (1, 3)  # candidates already in the table that the distributed run resumes


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(**extra):
    env = {k: v for k, v in os.environ.items()
           if k not in (distributed.ENV_COORDINATOR, distributed.ENV_NUM_PROCESSES, distributed.ENV_PROCESS_ID)}
    return {**env, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu", **extra}


def _sweep_cmd(*args):
    return [sys.executable, "-m", "bhr6p_jax.cli", "sweep", *map(str, args)]


# -- launch settings -------------------------------------------------------------------------


def test_flags_win_over_the_environment():
    env = {distributed.ENV_COORDINATOR: "head:1234", distributed.ENV_NUM_PROCESSES: "4",
           distributed.ENV_PROCESS_ID: "3"}
    assert distributed.resolve(environ=env) == distributed.Launch("head:1234", 4, 3)
    launch = distributed.resolve("10.0.0.1:9000", None, 1, environ=env)
    assert launch == distributed.Launch("10.0.0.1:9000", 4, 1)
    assert (launch.host, launch.port) == ("10.0.0.1", 9000)
    assert distributed.Launch("[::1]:9000", 2, 0).host == "::1"


@pytest.mark.parametrize(
    "flags, env, key",
    [
        ((None, None, None), {}, "--coordinator (or JAX_COORDINATOR_ADDRESS)"),
        (("head:1", 2, None), {}, "--process-id (or JAX_PROCESS_ID)"),
        (("head", 2, 0), {}, "--coordinator: expected HOST:PORT"),
        (("head:99999", 2, 0), {}, "--coordinator: expected HOST:PORT"),
        ((":80", 2, 0), {}, "--coordinator: expected HOST:PORT"),
        (("head:1", 0, 0), {}, "--num-processes: expected an integer >= 1"),
        (("head:1", 2, 2), {}, "--process-id: 2 is outside [0, 1]"),
        (("head:1", None, 0), {distributed.ENV_NUM_PROCESSES: "two"}, "JAX_NUM_PROCESSES: expected an integer"),
        (("head:1", 2, None), {distributed.ENV_PROCESS_ID: "-1"}, "JAX_PROCESS_ID: expected an integer >= 0"),
    ],
)
def test_bad_launch_settings_name_the_setting(flags, env, key):
    with pytest.raises(config_lib.ConfigError) as err:
        distributed.resolve(*flags, environ=env)
    assert key in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    "args, start",
    [
        (["--coordinator", "head:1"], "error: --coordinator: only with --distributed"),
        (["--process-id", "0"], "error: --process-id: only with --distributed"),
        (["--distributed", "--dry-run", "--coordinator", "head:1", "--num-processes", "1", "--process-id", "0"],
         "error: --dry-run: runs in one process"),
        (["--distributed", "--coordinator", "head:1", "--num-processes", "2"], "error: --distributed: missing"),
        (["--distributed", "--coordinator", "head", "--num-processes", "2", "--process-id", "1"],
         "error: --coordinator: expected HOST:PORT"),
        (["--distributed", "--coordinator", "head:1", "--num-processes", "2", "--process-id", "0",
          "--init-timeout-s", "0"], "error: --init-timeout-s: expected a number > 0"),
        (["--distributed", "--num-processes", "two"], "error: argument --num-processes: invalid int value"),
    ],
)
def test_cli_bad_flags_exit_2_with_one_line(tmp_path, monkeypatch, capsys, args, start):
    for name in (distributed.ENV_COORDINATOR, distributed.ENV_NUM_PROCESSES, distributed.ENV_PROCESS_ID):
        monkeypatch.delenv(name, raising=False)
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(SWEEP, sort_keys=False))
    try:
        code = cli.main(["sweep", str(path), *args])
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    err = capsys.readouterr().err
    assert code == 2 and err.startswith(start) and err.count("\n") == 1, err


def _meet(launches, timeout_s=10.0, coordinator_timeout_s=None):
    """Run :func:`distributed.rendezvous` for each launch in its own thread; their errors."""
    errors = {}

    def one(launch):
        try:
            wait = coordinator_timeout_s if launch.process_id == 0 and coordinator_timeout_s else timeout_s
            distributed.rendezvous(launch, wait)
        except distributed.DistributedError as err:
            errors[launch.process_id] = str(err)

    threads = [threading.Thread(target=one, args=(launch,)) for launch in launches]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return errors


def test_rendezvous_meets_every_process():
    address = f"127.0.0.1:{_free_port()}"
    assert _meet([distributed.Launch(address, 3, i) for i in (2, 0, 1)]) == {}


def test_rendezvous_refuses_inconsistent_processes():
    address = f"127.0.0.1:{_free_port()}"
    errors = _meet([distributed.Launch(address, 2, 0), distributed.Launch(address, 3, 1)])
    assert errors[0] == "process 1 counts 3 processes, process 0 counts 2"
    assert errors[1] == "process 0: process 1 counts 3 processes, process 0 counts 2"
    address = f"127.0.0.1:{_free_port()}"
    errors = _meet([distributed.Launch(address, 3, 0), distributed.Launch(address, 3, 1),
                    distributed.Launch(address, 3, 1)])
    assert errors[0] == "two processes say they are process 1"
    assert errors[1] == "process 0: two processes say they are process 1"  # both of them are told


def test_rendezvous_names_a_missing_process():
    address = f"127.0.0.1:{_free_port()}"
    errors = _meet([distributed.Launch(address, 3, 0), distributed.Launch(address, 3, 2)],
                   coordinator_timeout_s=1.0)
    assert errors == {0: f"process 1 of 3 did not join {address} in time",
                      2: "process 0: process 0 stopped waiting for the others"}


def test_missing_coordinator_is_one_line(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(SWEEP, sort_keys=False))
    port = _free_port()
    proc = subprocess.run(
        _sweep_cmd(path, "--out", tmp_path / "out", "--distributed", "--coordinator", f"127.0.0.1:{port}",
                   "--num-processes", "2", "--process-id", "1", "--init-timeout-s", MISSING_COORDINATOR_TIMEOUT_S),
        env=_env(), capture_output=True, text=True, timeout=PROCESS_TIMEOUT_S)
    assert proc.returncode == 1
    assert proc.stderr == f"error: no process 0 listening at 127.0.0.1:{port} in time\n"
    assert not (tmp_path / "out").exists()


# -- two processes ---------------------------------------------------------------------------


def _seed(out: Path) -> None:
    """``out`` as a killed run of SWEEP leaves it: ``sweep.yaml`` and rows for DONE_BEFORE."""
    sweep = tune.parse(SWEEP, out=str(out))
    out.mkdir(parents=True)
    (out / "sweep.yaml").write_text(yaml.safe_dump(sweep.resolved(), sort_keys=False))
    fake = {"fallen": np.array([False, True]), "diverged": np.array([False, False]),
            "impact_peak_n": np.array([500.0, 650.0]), "speed_kmh": np.array([4.0, 3.5]),
            "zmp_rms_m": np.array([0.05, 0.08]), "force_rms_n": np.array([40.0, 60.0])}
    row = tune.candidate_metrics(fake, sweep.objective)
    metrics = [("true" if row[k] else "false") if k == "feasible" else repr(float(row[k])) for k in tune.METRIC_COLUMNS]
    cands = tune.candidates(sweep)
    lines = [",".join(["candidate", *sweep.columns, *tune.METRIC_COLUMNS])]
    for c in DONE_BEFORE:
        lines.append(",".join([str(c), *(repr(float(cands[c][name])) for name in sweep.columns), *metrics]))
    (out / "results.csv").write_text("\n".join(lines) + "\n")


def test_two_processes_resume_like_one_process(tmp_path):
    if jax.default_backend() != "cpu":
        pytest.skip("compares against a CPU run")
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(SWEEP, sort_keys=False))
    one, out0, out1 = tmp_path / "one_process", tmp_path / "process0", tmp_path / "process1"
    _seed(one)
    _seed(out0)

    port = _free_port()
    common = ["--resume", "--quiet", "--distributed", "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
    logs = [open(tmp_path / f"process{i}.err", "w") for i in range(2)]
    procs = [
        subprocess.Popen(_sweep_cmd(path, "--out", out, *common, "--process-id", i), env=_env(),
                         stdout=subprocess.PIPE, stderr=logs[i], text=True)
        for i, out in ((0, out0), (1, out1))
    ]
    try:
        stdouts = [p.communicate(timeout=PROCESS_TIMEOUT_S)[0] for p in procs]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in logs:
            f.close()
    for i, p in enumerate(procs):
        assert p.returncode == 0, f"process {i}: " + (tmp_path / f"process{i}.err").read_text()[-3000:]
    tune.run(tune.parse(SWEEP, out=str(one)), resume=True, show_progress=False)
    assert "5 of 5 candidates" in stdouts[0]
    assert stdouts[1] == ""  # process 0 prints the table
    for name in ("results.csv", "best.yaml"):
        assert (out0 / name).read_bytes() == (one / name).read_bytes(), name
    assert not out1.exists()  # only process 0 writes
