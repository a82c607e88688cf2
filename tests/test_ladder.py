"""A small version of the blind-walking ladder (``benchmarks/ladder.py``): ``hierarchical`` walks
gentle waves, 5 deg plates up and down and a 4 cm step up and down at 4.09 km/h without a fall,
on seeds the controllers were not developed on; and its bad arguments are one-line errors.

Two worlds per course, 6 s each (the courses start 0.6-1 m ahead: the walk reaches them after
about 1.5 s and covers 4 m of them).  A course kind is one compiled program: the plates share
the slope program and the steps the stairs program (the second of each comes from the
persistent compilation cache), so three programs serve the five courses.
"""
from pathlib import Path

import numpy as np
import pytest

from bhr6p_jax import config as config_lib
from bhr6p_jax.sim import runner

TERRAIN_DIR = Path(__file__).resolve().parents[1] / "configs" / "terrain"
WORLDS = 2
SECONDS = 6.0
SEED = 50001
SPEED_KMH = 4.09
MIN_DISTANCE_M = 3.5  # the walk went on over the course, not only stood: 4.09 km/h after the ramp


@pytest.mark.parametrize("course", ["waves_3mm", "slope_up_5deg", "slope_down_5deg", "step_up", "step_down"])
def test_hierarchical_walks_the_course_blind(course):
    cfg = config_lib.build({
        "run": {"terrain": str(TERRAIN_DIR / f"{course}.yaml"), "batch": WORLDS, "seconds": SECONDS,
                "seed": SEED, "controller": "hierarchical"},
        "gait": {"speed_kmh": SPEED_KMH},
    })
    m = runner.run(cfg, show_progress=False).metrics
    assert not np.asarray(m["fallen"]).any(), np.asarray(m["fall_time_s"])
    assert not np.asarray(m["diverged"]).any()
    assert np.all(np.asarray(m["distance_m"]) > MIN_DISTANCE_M), np.asarray(m["distance_m"])


def _ladder_module():
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "benchmarks" / "ladder.py"
    spec = importlib.util.spec_from_file_location("ladder_benchmark", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("argv,needle", [
    (["--gait", "foot_lift_m"], "error: --gait wants KEY=VALUE, got 'foot_lift_m'"),
    (["--engine", "stabilizer.dcm.gain"], "error: --engine wants KEY=VALUE"),
    (["--gait", "bogus_key=1"], "error: unknown key 'gait.bogus_key'"),
    (["--randomize", "bogus"], "error: unknown randomize preset 'bogus'"),
])
def test_the_ladders_bad_arguments_are_one_line_errors(argv, needle):
    with pytest.raises(SystemExit) as exit_info:
        _ladder_module().main(argv + ["--rungs", "flat", "--batch", "1", "--seconds", "0.1"])
    message = str(exit_info.value.code)
    assert message.startswith(needle) and "\n" not in message
