"""Snapshots of a rollout, rendered offscreen with ``mujoco.Renderer``.

Poses come from the traces: the pelvis pose and the leg joints as simulated (``joint_pos_rad``;
folders traced before it was saved show the joints at their references, ``joint_ref_rad``,
which the position servos track closely until a fall).  Rendering runs in a child process
(:mod:`bhr6p_jax.report._render_frames`) because MuJoCo fixes its OpenGL backend at import:
``MUJOCO_GL`` from the environment if set, else ``egl`` where JAX has a GPU and ``osmesa``
otherwise.  Without a working backend :func:`render` returns the one-line reason instead.
"""
from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from bhr6p_jax.errors import ConfigError

WIDTH, HEIGHT = 400, 300
FRAMES = 5
AFTER_FALL_S = 0.4
"""Snapshots run on this long after a fall (or to the end of the traces)."""
CAMERA = {"distance": 2.6, "azimuth": 140.0, "elevation": -12.0}
LOOKAT_HEIGHT_M = 0.55
RENDER_TIMEOUT_S = 120.0
RENDER_TIMEOUT_PER_FRAME_S = 1.0  # a software renderer on a slow machine, with room to spare
INSTALL_HINT = "Debian: apt-get install libosmesa6, then MUJOCO_GL=osmesa"


def gl_backend() -> tuple[str | None, str | None]:
    """``(MUJOCO_GL value, None)`` or ``(None, reason)`` when no backend library is found."""
    chosen = os.environ.get("MUJOCO_GL")
    if chosen:
        return chosen, None
    import jax

    candidates = ["egl", "osmesa"] if jax.default_backend() == "gpu" else ["osmesa", "egl"]
    libs = {"egl": "EGL", "osmesa": "OSMesa"}
    for gl in candidates:
        if ctypes.util.find_library(libs[gl]):
            return gl, None
    return None, f"no offscreen OpenGL library (libOSMesa or libEGL) was found ({INSTALL_HINT})"


def frame_times(time_s: np.ndarray, fall_time_s: float, n: int = FRAMES) -> np.ndarray:
    """``n`` trace sample indices from the start to shortly after the fall (or the end)."""
    end = min(float(time_s[-1]), fall_time_s + AFTER_FALL_S) if np.isfinite(fall_time_s) else float(time_s[-1])
    wanted = np.linspace(float(time_s[0]), end, n)
    return np.unique(np.clip(np.searchsorted(time_s, wanted), 0, time_s.size - 1))


def poses(model, traces: dict, world: int, samples: np.ndarray) -> np.ndarray:
    """qpos (frames, nq) of ``world`` at trace ``samples``: the measured joints where the traces
    hold them (``joint_pos_rad``), else the joint references of older folders."""
    from bhr6p_jax.robot import constants as rc

    q = np.tile(np.asarray(model.qpos0, np.float64), (samples.size, 1))
    a = rc.ROOT_QPOS_ADR
    q[:, a:a + 3] = traces["pelvis_pos_m"][world, samples]
    q[:, a + 3:a + 7] = traces["pelvis_quat"][world, samples]
    legs = traces["joint_pos_rad"] if "joint_pos_rad" in traces else traces["joint_ref_rad"]
    q[:, np.asarray(rc.LEG_QPOS_ADR).ravel()] = legs[world, samples].reshape(samples.size, -1)
    return q


def render(model, qpos: np.ndarray, lookat: np.ndarray, mocap_pos=None, mocap_quat=None,
           width: int = WIDTH, height: int = HEIGHT):
    """``(images (frames, height, width, 3) uint8, None)`` or ``(None, one-line reason)``."""
    import mujoco

    gl, reason = gl_backend()
    if gl is None:
        return None, reason
    n = qpos.shape[0]
    mocap_pos = np.zeros((n, model.nmocap, 3)) if mocap_pos is None else mocap_pos
    mocap_quat = np.tile([1.0, 0, 0, 0], (n, model.nmocap, 1)) if mocap_quat is None else mocap_quat
    with tempfile.TemporaryDirectory(prefix="bhr6p-render-") as tmp:
        tmp = Path(tmp)
        mujoco.mj_saveModel(model, str(tmp / "model.mjb"), None)
        np.savez(tmp / "frames.npz", qpos=qpos, mocap_pos=mocap_pos, mocap_quat=mocap_quat, lookat=lookat,
                 width=width, height=height, **CAMERA)
        script = Path(__file__).with_name("_render_frames.py")
        env = {**os.environ, "MUJOCO_GL": gl}
        if gl == "osmesa":
            env.setdefault("PYOPENGL_PLATFORM", "osmesa")
        timeout_s = RENDER_TIMEOUT_S + RENDER_TIMEOUT_PER_FRAME_S * n
        try:
            proc = subprocess.run(
                [sys.executable, str(script), str(tmp / "frames.npz"), str(tmp / "model.mjb"), str(tmp / "out.npz")],
                env=env, capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None, f"offscreen rendering (MUJOCO_GL={gl}) took longer than {timeout_s:g} s"
        if proc.returncode != 0 or not (tmp / "out.npz").is_file():
            lines = [ln.strip() for ln in proc.stderr.splitlines() if ln.strip()]
            why = lines[-1] if lines else f"exit code {proc.returncode}"
            return None, f"offscreen rendering with MUJOCO_GL={gl} failed: {why[:200]} ({INSTALL_HINT})"
        with np.load(tmp / "out.npz") as z:
            return z["images"], None


def lookat(traces: dict, world: int, samples: np.ndarray) -> np.ndarray:
    p = np.asarray(traces["pelvis_pos_m"][world, samples], np.float64).copy()
    p[:, 2] = np.minimum(p[:, 2], LOOKAT_HEIGHT_M + np.asarray(traces["ankle_pos_m"][world, samples, :, 2]).min(-1))
    return p


def rollout_model(cfg, world: int, times_s: np.ndarray):
    """The rollout's C model with world ``world``'s terrain, and the platform pose at ``times_s``."""
    if cfg is None:
        raise ConfigError("config.yaml is missing")
    from mujoco import mjx

    from bhr6p_jax import terrain
    from bhr6p_jax.sim import runner

    spec = runner.terrain_spec(cfg.run.terrain)
    model = terrain.build_model(spec)
    if spec.kind == "flat":
        return model, None
    batched, _, info = terrain.sample_worlds(spec, model, mjx.put_model(model), runner.terrain_key(cfg.run.seed),
                                             cfg.run.batch)
    terrain.set_world(spec, model, batched, world)
    if not model.nmocap:
        return model, None
    one = {k: v[world] for k, v in info.items()}
    poses = [terrain.platform_motion(spec, one, float(t)) for t in times_s]
    return model, (np.stack([np.asarray(p) for p, _ in poses]), np.stack([np.asarray(q) for _, q in poses]))
