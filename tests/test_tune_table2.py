"""Gradient tuning with ``configs/tune/table2_cpu.yaml`` as shipped: a few steps of its tuner on
2 worlds of Table II's course.

Its forward-mode program (21 tangents) is the suite's largest compile, so it has a file of its
own: pytest-xdist (``--dist loadfile``) can then run it beside ``tests/test_tune.py`` on the
other worker instead of after it.
"""
import dataclasses
from pathlib import Path

import numpy as np

from bhr6p_jax import config as config_lib
from bhr6p_jax.tune import gradient

TABLE2_WORLDS, TABLE2_SECONDS, TABLE2_STEPS = 2, 1.2, 3


def test_table2_cpu_file_descends_its_loss_on_its_worlds(tmp_path):
    """``configs/tune/table2_cpu.yaml`` as shipped (21 parameters of the hierarchy and the
    stabilizer, Table II's course, the ``realistic`` robots, forward mode, its optimizer and
    loss) on 2 worlds x 1.2 s: its steps lower the loss on the training worlds they are taken on
    (each step on the same worlds here, so that the curve shows the gradient and not the worlds'
    spread), and every parameter's derivative is finite and some of the stabilizer's are not zero
    (the Jacobian of the first step: the shipped parameters on the training worlds)."""
    path = Path(__file__).resolve().parents[1] / "configs" / "tune" / "table2_cpu.yaml"
    data = config_lib.load_yaml(path)
    assert len(gradient.load(path).columns) >= 16
    data["train"] = {**data["train"], "worlds": TABLE2_WORLDS, "seconds": TABLE2_SECONDS}
    data["optimizer"] = {**data["optimizer"], "schedule": "constant"}
    t = gradient.parse(data, out=str(tmp_path))
    tuner = gradient.make_tuner(t, show_progress=False)
    calls = []  # (z, loss, Jacobian) of each call of the tuner's compiled program

    def program(z, weights, *args):
        loss_w, jac = tuner.program(z, weights, *args)
        calls.append((np.asarray(z), np.asarray(loss_w), np.asarray(jac)))
        return loss_w, jac

    recording = dataclasses.replace(tuner, program=program)
    state, losses = recording.init(), []
    z0 = np.asarray(state.z)
    for _ in range(TABLE2_STEPS + 1):
        state, row = recording.step(state._replace(iteration=0))  # the worlds of train.seed every time
        losses.append(row["loss"])
        assert row["finite_worlds"] == TABLE2_WORLDS
    assert losses[-1] < losses[0], losses
    assert len(calls) == TABLE2_STEPS + 1
    z, loss_w, jac = calls[0]
    np.testing.assert_array_equal(z, z0)
    np.testing.assert_array_equal(z0, gradient.initial_z(t))
    assert loss_w.shape == (TABLE2_WORLDS,) and jac.shape == (TABLE2_WORLDS, len(t.axes))
    assert np.all(np.isfinite(jac))
    stab = [i for i, c in enumerate(t.columns) if c.startswith("stabilizer.")]
    assert stab and np.abs(jac[:, stab]).max() > 0.0
