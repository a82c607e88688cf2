"""Worlds over several devices and in memory-sized chunks, against one batch on one device.

Several CPU devices exist only if ``--xla_force_host_platform_device_count`` is set before JAX
starts, so the four-device run is a fresh Python process.  Over a 3 s walk:

* On one device, chunks of 2 worlds and one batch of 6 run the same worlds through programs
  compiled for different batch sizes, and XLA does not promise that those round alike: a world
  can differ in its last bits after a few hundred steps (one of the six did, from 1.4 s on), and
  a walk is chaotic, so the roundoff grows over the seconds.  The per-world metrics agree within
  :data:`ROUNDOFF_TOLERANCES` (outcomes exactly), whichever way the chunks were planned; the
  same 6-world program, planned from the 2-world one, is bitwise the unchunked run.
* Over four devices (two worlds each) it is the same: each device runs the one-device program on
  its own worlds, but XLA's partitioning of it over a mesh of four rounds differently (a mesh
  of one of the four devices, in the same process, is bitwise one device).  The per-world
  metrics agree within :data:`ROUNDOFF_TOLERANCES` (outcomes exactly), which is what the
  README states.

The sweep of 0.5 s walks (candidates x worlds in chunks over the devices) gives the same table to
:data:`TABLE_RTOL`.

Compiled programs (hierarchical, flat): 6 worlds x 3 s on one device (the unchunked reference),
2 worlds x 3 s on one device (the chunks), 2 worlds x 0.5 s (every chunk of the reference sweep),
and in the subprocess 8 worlds x 3 s over four devices (the padded rollout), 6 worlds x 3 s on
the first of them alone, and the sweep's 8-world chunks.
"""
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from bhr6p_jax import cli
from bhr6p_jax import config as config_lib
from bhr6p_jax import tune
from bhr6p_jax.sim import runner, sharding

REPO = Path(__file__).resolve().parents[1]
# Chunks or four devices against one batch on one device over OVERRIDES' 3 s walk: (rtol, atol)
# per metric, the outcomes exact.
ROUNDOFF_TOLERANCES = {
    "fallen": (0.0, 0.0), "diverged": (0.0, 0.0), "fall_time_s": (0.0, 0.0),
    "impact_peak_n": (0.0, 50.0), "peak_fz_n": (0.0, 50.0), "soft_impact_peak_n": (0.0, 50.0),
    "window_peak_fz_n": (0.0, 50.0),
    "distance_m": (3e-3, 0.0), "speed_kmh": (3e-3, 0.0),
    "lateral_drift_m": (0.0, 5e-3), "heading_error_rad": (0.0, 0.015),
    "zmp_rms_m": (0.0, 5e-3), "force_rms_n": (0.0, 5.0),
    "zmp_margin_loss_m": (0.1, 1e-5), "fall_margin_loss_m": (0.1, 1e-7),
}
DEFAULT_TOLERANCE = (0.1, 1e-6)  # a metric not listed above
TABLE_RTOL = 1e-3  # the sweep's 0.5 s walks over four devices against one
TABLE_ATOL = 1e-7  # for numbers that are zero in one table and roundoff in the other
SUBPROCESS_TIMEOUT_S = 480.0
DEVICES = 4
OVERRIDES = {"run.batch": 6, "run.seconds": 3.0, "run.seed": 0, "run.terrain": "flat",
             "run.controller": "hierarchical", "gait.speed_kmh": 4.09}
SWEEP = {
    "parameters": {"holding.z.k1": {"low": 5.0e5, "high": 8.0e6, "scale": "log"},
                   "compliance.z.k1": {"low": 1.0e7, "high": 1.0e8}},
    "method": "sobol", "candidates": 5, "worlds": 2, "seconds": 0.5, "seed": 0, "terrain": "flat",
    "speed_kmh": 4.09, "controller": "hierarchical", "chunk_worlds": 2,
}
SWEEP_FOUR_DEVICES = {**SWEEP, "chunk_worlds": 5}  # rounded up to 8: two worlds per device

pytestmark = pytest.mark.skipif(jax.default_backend() != "cpu", reason="compares against CPU runs")


def _assert_same_metrics(a: dict, b: dict):
    """Bitwise equal per-world metrics."""
    assert set(a) == set(b)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _assert_close_metrics(a: dict, b: dict):
    """Per-world metrics within :data:`ROUNDOFF_TOLERANCES`."""
    assert set(a) == set(b)
    for k in a:
        rtol, atol = ROUNDOFF_TOLERANCES.get(k, DEFAULT_TOLERANCE)
        np.testing.assert_allclose(a[k], b[k], rtol=rtol, atol=atol, err_msg=k)


# -- units -----------------------------------------------------------------------------------


def test_padding_repeats_the_last_world():
    assert sharding.padded(3, 4) == 4 and sharding.padded(8, 4) == 8 and sharding.padded(9, 1) == 9
    assert sharding.padded_index(3, 4).tolist() == [0, 1, 2, 2]
    assert sharding.padded_index(5, 2, start=4).tolist() == [4, 4]
    model = {"shared": np.arange(3.0), "per_world": np.arange(6.0).reshape(3, 2)}
    model_axes = {"shared": None, "per_world": 0}
    args = (model, np.ones(7), {"k": np.arange(3)}, np.arange(3) * 10)
    axes = sharding.rollout_axes(model_axes)
    out = sharding.select(args, axes, sharding.padded_index(3, 4))
    np.testing.assert_array_equal(out[0]["shared"], model["shared"])
    np.testing.assert_array_equal(out[0]["per_world"][:, 0], [0, 2, 4, 4])
    np.testing.assert_array_equal(out[1], np.ones(7))
    np.testing.assert_array_equal(out[2]["k"], [0, 1, 2, 2])
    np.testing.assert_array_equal(out[3], [0, 10, 20, 20])
    assert sharding.world_count(args, axes) == 3
    assert sharding.replicated_bytes(args, axes) == 3 * 8 + 7 * 8
    mesh = sharding.local_mesh()
    placed = sharding.place(out, axes, mesh)
    assert placed[3].sharding.spec == jax.sharding.PartitionSpec(sharding.WORLD_AXIS)
    assert placed[1].sharding.spec == jax.sharding.PartitionSpec()


def test_an_extrapolated_chunk_keeps_a_margin():
    # The H100 case of benchmarks/RESULTS.md: a chunk planned from the 65536-world program
    # needed a little more than its estimate; 1 % less fits.
    assert sharding.less_margin(2_182_932, 1, sharding.EXTRAPOLATION_MARGIN) == 2_161_103
    assert sharding.less_margin(800, 4, 0.01) == 792  # whole worlds per device
    assert sharding.less_margin(2, 1, 0.01) == 2  # small batches keep every world
    assert sharding.less_margin(396, 4, 0.01) == 396  # under 100 worlds per device


def test_largest_batch_and_budget():
    assert sharding.largest_batch(100.0, 50, 1050, 4) == 40
    assert sharding.largest_batch(100.0, 50, 149, 4) == 0
    plan = sharding.MemoryPlan(worlds=8, devices=4, program_bytes=1050, replicated_bytes=50, budget_bytes=800)
    assert plan.per_world_bytes == 500.0 and not plan.fits and plan.largest_batch() == 4
    mesh = sharding.local_mesh()
    assert sharding.memory_budget_bytes(mesh, {sharding.BUDGET_ENV: "12345"}) == 12345
    assert sharding.memory_budget_bytes(mesh, {}) > 0
    for bad in ("0", "-5", "1e9", "lots"):
        with pytest.raises(config_lib.ConfigError, match=sharding.BUDGET_ENV):
            sharding.memory_budget_bytes(mesh, {sharding.BUDGET_ENV: bad})


# -- the four-device run starts first: it compiles while this process compiles its own ----------

FOUR_DEVICES = r"""
import json, sys
from bhr6p_jax import runtime
runtime.configure_process()  # before the controllers' import starts JAX's backends
import numpy as np
import jax
from bhr6p_jax import config as config_lib, tune
from bhr6p_jax.sim import runner, sharding

out, overrides, sweep_data = sys.argv[1], json.loads(sys.argv[2]), json.loads(sys.argv[3])
result = runner.run(config_lib.build({}, overrides), show_progress=False)
np.savez(out + "/metrics.npz", **result.metrics)
# the same worlds on a mesh of the first device alone, in this process of four devices
alone = runner.run(config_lib.build({}, overrides), show_progress=False, mesh=sharding.local_mesh(jax.local_devices()[:1]))
np.savez(out + "/metrics_one_of_four.npz", **alone.metrics)
sweep = tune.parse(sweep_data, out=out + "/sweep")
tune.run(sweep, show_progress=False)
info = {"devices": jax.local_device_count(), "memory": result.memory,
        "describe": tune.format_description(tune.describe(sweep))}
with open(out + "/info.json", "w") as f:
    json.dump(info, f)
"""


@pytest.fixture(scope="module")
def four_devices(tmp_path_factory):
    """The running four-device process and its output folder."""
    out = tmp_path_factory.mktemp("four_devices")
    env = {**os.environ, "PYTHONPATH": str(REPO), "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={DEVICES}".strip()}
    with open(out / "stderr.txt", "w") as stderr:
        proc = subprocess.Popen(
            [sys.executable, "-c", FOUR_DEVICES, str(out), json.dumps(OVERRIDES), json.dumps(SWEEP_FOUR_DEVICES)],
            env=env, stdout=subprocess.DEVNULL, stderr=stderr)
    yield proc, out
    if proc.poll() is None:
        proc.kill()
        proc.wait()


# -- one device, one batch or chunks ---------------------------------------------------------


@pytest.fixture(scope="module")
def unchunked(four_devices):
    return runner.run(config_lib.build({}, OVERRIDES), show_progress=False)


@pytest.fixture(scope="module")
def reference_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sharding") / "one_device"
    tune.run(tune.parse(SWEEP, out=str(out)), show_progress=False)
    return out


@pytest.fixture(scope="module")
def two_world_bytes(reference_sweep):
    """What the 2-world program of the 3 s walk needs per device."""
    result = runner.run(config_lib.build({}, {**OVERRIDES, "run.batch": 2}), show_progress=False)
    return result.memory["program_bytes_per_device"]


def test_memory_plan_of_a_batch(unchunked):
    m = unchunked.memory
    assert m["devices"] == 1 and m["chunks"] == 1 and m["chunk_worlds"] == 6
    assert m["estimated_from_worlds"] is None  # compiled whole: far below the probe size
    assert 0 < m["replicated_bytes_per_device"] < m["program_bytes_per_device"] <= m["budget_bytes_per_device"]
    assert m["largest_batch"] >= 6


def test_chunks_equal_one_batch(unchunked, two_world_bytes):
    # A budget of exactly what 2 worlds need: the 6-world program's per-world estimate (which
    # spreads its fixed temporaries over 6 worlds) allows 2, and their program fits.
    chunked = runner.run(config_lib.build({}, OVERRIDES), show_progress=False, memory_budget_bytes=two_world_bytes)
    assert chunked.memory["chunks"] == 3 and chunked.memory["chunk_worlds"] == 2
    _assert_close_metrics(chunked.metrics, unchunked.metrics)


def test_a_batch_above_the_probe_size_is_planned_from_a_smaller_program(unchunked, two_world_bytes, monkeypatch):
    # Above PROBE_WORLDS_PER_DEVICE the whole batch is never compiled: the 2-world program is,
    # its bytes per world scale the 6-world plan, and its chunks run the same worlds.
    monkeypatch.setattr(sharding, "PROBE_WORLDS_PER_DEVICE", 2)
    planned = runner.run(config_lib.build({}, OVERRIDES), show_progress=False, memory_budget_bytes=two_world_bytes)
    m = planned.memory
    assert m["estimated_from_worlds"] == 2 and m["chunks"] == 3 and m["chunk_worlds"] == 2
    assert m["program_bytes_per_device"] > two_world_bytes  # the estimate of all 6 worlds
    _assert_close_metrics(planned.metrics, unchunked.metrics)
    # with room for all of them, one program of the 6 worlds runs, planned from the 2-world one
    roomy = runner.run(config_lib.build({}, OVERRIDES), show_progress=False,
                       memory_budget_bytes=4 * unchunked.memory["program_bytes_per_device"])
    assert roomy.memory["estimated_from_worlds"] == 2 and roomy.memory["chunks"] == 1
    _assert_same_metrics(roomy.metrics, unchunked.metrics)


def test_scaled_plan_is_linear_in_worlds():
    plan = sharding.MemoryPlan(worlds=8, devices=2, program_bytes=1000, replicated_bytes=200, budget_bytes=5000)
    assert plan.per_world_bytes == 200.0
    big = plan.scaled(60)  # 30 worlds per device
    assert (big.program_bytes, big.replicated_bytes, big.per_world_bytes) == (200 + 200 * 30, 200, 200.0)
    assert not big.fits and big.largest_batch() == 2 * ((5000 - 200) // 200)
    assert plan.scaled(40).fits


def test_cli_rollout_chunks_under_the_budget_variable(unchunked, two_world_bytes, monkeypatch, capsys):
    monkeypatch.setenv(sharding.BUDGET_ENV, str(two_world_bytes))
    assert cli.main(["rollout", "--batch", "6", "--seconds", "3", "--seed", "0", "--terrain", "flat",
                     "--speed-kmh", "4.09", "--json", "--quiet"]) == 0
    s = json.loads(capsys.readouterr().out)
    ref = runner.summarize(unchunked)
    assert s["chunks"] == 3 and s["chunk_worlds"] == 2 and s["devices"] == 1
    assert s["fall_rate"] == ref["fall_rate"] and s["diverged"] == ref["diverged"]
    for k in ("impact_peak_n", "speed_kmh", "zmp_rms_m", "force_rms_n"):
        rtol, atol = ROUNDOFF_TOLERANCES[k]
        got, want = (s[k], ref[k]) if isinstance(ref[k], dict) else ({"": s[k]}, {"": ref[k]})
        assert set(got) == set(want), k
        for q in want:
            np.testing.assert_allclose(got[q], want[q], rtol=rtol, atol=atol, err_msg=f"{k} {q}")


def test_a_budget_below_one_world_is_one_error(unchunked, monkeypatch, capsys):
    monkeypatch.setenv(sharding.BUDGET_ENV, str(unchunked.memory["replicated_bytes_per_device"]))
    assert cli.main(["rollout", "--batch", "6", "--seconds", "3", "--seed", "0", "--terrain", "flat",
                     "--speed-kmh", "4.09", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: memory: one world per device needs") and err.count("\n") == 1
    assert sharding.BUDGET_ENV in err


# -- four devices ----------------------------------------------------------------------------


def test_four_devices_equal_one(four_devices, unchunked, reference_sweep):
    proc, out = four_devices
    assert proc.wait(timeout=SUBPROCESS_TIMEOUT_S) == 0, (out / "stderr.txt").read_text()[-3000:]
    info = json.loads((out / "info.json").read_text())
    assert info["devices"] == DEVICES
    # 6 worlds padded to 8, two per device.
    assert info["memory"]["devices"] == DEVICES and info["memory"]["chunk_worlds"] == 8
    with np.load(out / "metrics.npz") as f:
        _assert_close_metrics(dict(f), unchunked.metrics)
    # what differs is the program partitioned over four devices, not the process that has them
    with np.load(out / "metrics_one_of_four.npz") as f:
        _assert_same_metrics(dict(f), unchunked.metrics)
    # chunk_worlds 5 becomes 8: 10 worlds in 2 chunks, 6 of them padding; the chunks differ
    # from the reference's (2 worlds each), the table does not.
    assert "8 worlds x 125 control steps over 4 devices" in info["describe"]
    assert "2 (6 padded worlds in the last)" in info["describe"]
    _assert_same_table(out / "sweep" / "results.csv", reference_sweep / "results.csv")
    assert (out / "sweep" / "best.yaml").read_bytes() == (reference_sweep / "best.yaml").read_bytes()


def _assert_same_table(path_a: Path, path_b: Path):
    """Two results tables: the same rows and columns, numbers equal to :data:`TABLE_RTOL`."""
    import csv

    rows_a = list(csv.reader(path_a.open()))
    rows_b = list(csv.reader(path_b.open()))
    assert rows_a[0] == rows_b[0] and len(rows_a) == len(rows_b)
    for ra, rb in zip(rows_a[1:], rows_b[1:]):
        for col, va, vb in zip(rows_a[0], ra, rb):
            try:
                fa, fb = float(va), float(vb)
            except ValueError:
                assert va == vb, col
                continue
            np.testing.assert_allclose(fa, fb, rtol=TABLE_RTOL, atol=TABLE_ATOL, err_msg=col)
