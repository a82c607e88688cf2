"""``bhr6p render``: a video of one world of a rollout folder, decoded back (frames, size, the fall).

The folder is made up (a robot standing, then tipping over, in traces of the shape a rollout
writes), so nothing is simulated or compiled; rendering needs an offscreen OpenGL (OSMesa on a
CPU machine) and skips without one unless ``BHR6P_REQUIRE_RENDERING=1``.
"""
import ctypes.util
import json
import math
import os

import numpy as np
import pytest

from bhr6p_jax import cli
from bhr6p_jax import config as config_lib
from bhr6p_jax.robot import constants as rc
from bhr6p_jax.sim import runner

REQUIRE_RENDERING = os.environ.get("BHR6P_REQUIRE_RENDERING") == "1"
HAS_GL = bool(os.environ.get("MUJOCO_GL") or ctypes.util.find_library("OSMesa") or ctypes.util.find_library("EGL"))
needs_gl = pytest.mark.skipif(not HAS_GL and not REQUIRE_RENDERING, reason="no offscreen OpenGL (libOSMesa)")

TRACE_DT_S = 0.02
SAMPLES = 20  # 0.4 s of traces
FALL_TIME_S = 0.2
WORLDS = 2


def _traces() -> dict:
    """World 0 stands; world 1 tips forward from FALL_TIME_S - 0.1 s and lies down."""
    t = np.arange(SAMPLES) * TRACE_DT_S
    pitch = np.clip((t - (FALL_TIME_S - 0.1)) / 0.2, 0.0, 1.0) * (math.pi / 2)
    pos = np.zeros((WORLDS, SAMPLES, 3))
    pos[:, :, 0] = 0.3 * t
    pos[:, :, 2] = rc.STAND_PELVIS_HEIGHT_M
    pos[1, :, 2] -= 0.6 * np.sin(pitch)
    quat = np.zeros((WORLDS, SAMPLES, 4))
    quat[:, :, 0] = 1.0
    quat[1, :, 0], quat[1, :, 2] = np.cos(pitch / 2), np.sin(pitch / 2)
    legs = np.broadcast_to(np.asarray(rc.STAND_LEG_Q, np.float32), (WORLDS, SAMPLES, 2, 6))
    ankles = np.zeros((WORLDS, SAMPLES, 2, 3))
    ankles[..., 1] = [0.1, -0.1]
    ankles[..., 2] = 0.1
    flat = lambda *shape: np.zeros((WORLDS, SAMPLES, *shape), np.float32)  # what the report plots
    return {"time_s": np.tile(t, (WORLDS, 1)).astype(np.float32), "pelvis_pos_m": pos.astype(np.float32),
            "pelvis_quat": quat.astype(np.float32), "joint_pos_rad": legs.copy(), "joint_ref_rad": legs.copy(),
            "ankle_pos_m": ankles.astype(np.float32), "wrench": flat(2, 6), "wrench_des": flat(2, 6),
            "zmp_m": flat(2), "zmp_des_on_feet_m": flat(2), "adjustment": flat(2, 6)}


@pytest.fixture(autouse=True)
def osmesa_unless_chosen(monkeypatch):
    """OSMesa, which a CPU machine has, unless the environment chose a backend."""
    if not os.environ.get("MUJOCO_GL") and ctypes.util.find_library("OSMesa"):
        monkeypatch.setenv("MUJOCO_GL", "osmesa")


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("render") / "rollout"
    cfg = config_lib.build({}, {"run.batch": WORLDS, "run.seconds": SAMPLES * TRACE_DT_S})
    metrics = {"fallen": np.array([False, True]), "diverged": np.zeros(WORLDS, bool),
               "fall_time_s": np.array([np.inf, FALL_TIME_S]), "impact_peak_n": np.array([500.0, 700.0]),
               "speed_kmh": np.full(WORLDS, 1.0), "distance_m": np.full(WORLDS, 0.1),
               "lateral_drift_m": np.zeros(WORLDS), "heading_error_rad": np.zeros(WORLDS),
               "zmp_rms_m": np.full(WORLDS, 0.01), "force_rms_n": np.full(WORLDS, 10.0)}
    result = runner.Result(metrics, _traces(), 0.0, 0.0, cfg, {}, None)
    runner.save(result, runner.summarize(result), cfg, out)
    return out


def _decode(path):
    """Format, size, frames and their durations (ms) of an animated image."""
    from PIL import Image, ImageSequence

    with Image.open(path) as im:
        frames, durations = [], []
        for f in ImageSequence.Iterator(im):
            frames.append(np.asarray(f.convert("RGB"), np.float64))
            durations.append(f.info["duration"])
        return im.format, im.size, frames, durations


@needs_gl
def test_render_writes_a_gif_of_the_worst_world_with_its_fall_marked(folder, tmp_path, capsys):
    out = tmp_path / "walk.gif"
    code = cli.main(["render", str(folder), "--worst", "--out", str(out), "--fps", "25", "--width", "96",
                     "--height", "64", "--json", "--quiet"])
    assert code == 0, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out)
    assert summary["world"] == 1 and summary["fallen"] and summary["fall_time_s"] == FALL_TIME_S
    fmt, size, frames, durations = _decode(out)
    # 0.38 s of traces at 25 frames per second: samples 0.00, 0.04, ..., 0.36
    assert fmt == "GIF" and size == (96, 64) and len(frames) == summary["frames"] == 10
    assert durations == [40] * 10
    before = [f for k, f in enumerate(frames) if 0.04 * k < FALL_TIME_S]
    after = [f for k, f in enumerate(frames) if 0.04 * k >= FALL_TIME_S]
    redness = lambda f: float(np.mean(f[..., 0] - f[..., 1:].mean(-1)))
    assert min(redness(f) for f in after) > max(redness(f) for f in before) + 20.0  # tinted from the fall on
    assert not np.array_equal(frames[0], frames[-1])  # the robot moved


@needs_gl
def test_render_a_chosen_world_at_the_trace_rate(folder, tmp_path, capsys):
    out = tmp_path / "standing.gif"
    # more frames per second than traced: one frame per trace sample
    assert cli.main(["render", str(folder), "--world", "0", "--out", str(out), "--fps", "100", "--width", "96",
                     "--height", "48", "--quiet"]) == 0
    _, size, frames, durations = _decode(out)
    assert size == (96, 48) and len(frames) == SAMPLES and durations == [20] * SAMPLES
    assert "world 0" in capsys.readouterr().out


@needs_gl
def test_the_report_embeds_a_clip_of_the_worst_world(folder, tmp_path, capsys):
    html = tmp_path / "report.html"
    assert cli.main(["report", str(folder), "--out", str(html), "--no-envelope", "--json", "--quiet"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["clip"]["world"] == 1 and "report_clip.gif" in data["figures"]
    fmt, size, frames, _ = _decode(tmp_path / "report_clip.gif")
    # the whole 0.38 s (shorter than the clip) at 10 frames per second
    assert fmt == "GIF" and len(frames) == data["clip"]["frames"] == 4
    assert "data:image/gif;base64," in html.read_text()


def test_gif_frame_times_keep_the_pace():
    from bhr6p_jax.report import video

    assert video.gif_durations_ms(4, 25.0) == [40, 40, 40, 40]
    thirty = video.gif_durations_ms(30, 30.0)
    assert set(thirty) == {30, 40} and sum(thirty) == 1000  # 30 frames, one second
    assert video.gif_durations_ms(3, 50.0) == [20, 20, 20]


@pytest.mark.parametrize("args, words", [
    (["--world", "2"], ["--world", "0 to 1"]),
    (["--world", "-1"], ["--world"]),
    (["--fps", "0"], ["--fps"]),
    (["--fps", "nan"], ["--fps"]),
    (["--width", "8"], ["--width"]),
    (["--out", "walk.avi"], ["--out", ".gif"]),
    (["--world", "0", "--worst"], ["--worst", "--world"]),
])
def test_bad_render_options_are_one_line_before_rendering(folder, tmp_path, monkeypatch, capsys, args, words):
    from bhr6p_jax.report import snapshots

    monkeypatch.setattr(snapshots, "render", lambda *a, **k: pytest.fail("rendered despite bad options"))
    monkeypatch.chdir(tmp_path)
    try:
        code = cli.main(["render", str(folder), *args])
    except SystemExit as exit_:  # argparse's own errors
        code = exit_.code
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("error: ") and err.count("\n") == 1, err
    assert all(w in err for w in words), err


def test_render_refuses_what_is_not_a_traced_rollout(tmp_path, capsys):
    (tmp_path / "sweep").mkdir()
    (tmp_path / "sweep" / "results.csv").write_text("candidate\n")
    (tmp_path / "sweep" / "sweep.yaml").write_text("worlds: 1\n")
    for path, word in ((tmp_path / "missing", "not found"), (tmp_path / "sweep", "rollout folder")):
        assert cli.main(["render", str(path)]) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1 and word in err, err
