"""A video of one world of a rollout folder: its traced poses rendered offscreen, the fall marked.

The frames are the folder's trace samples (``traces.npz``: the pelvis pose and the measured leg
joints) taken at the video's frame rate, rendered by :func:`bhr6p_jax.report.snapshots.render`
(``mujoco.Renderer`` in a child process, so that ``MUJOCO_GL`` is set before MuJoCo loads) with
a camera that follows the pelvis.  Every frame carries the world and the time; from the fall
on, frames are tinted red and say when it fell (or that the physics diverged).

GIFs are written with Pillow (which matplotlib already needs); MP4 needs ``imageio`` with its
ffmpeg plugin, which this package does not install.
"""
from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from bhr6p_jax.errors import ConfigError

FPS = 25.0
WIDTH, HEIGHT = 480, 360
MIN_SIZE, MAX_SIZE = 16, 4096
MAX_FPS = 200.0
MAX_GIF_FPS = 50.0  # GIF frames under 20 ms are slowed down by browsers
FORMATS = (".gif", ".mp4")
FALL_TINT = np.array([220.0, 20.0, 20.0])
FALL_TINT_SHARE = 0.35
TEXT_COLOUR = (255, 255, 255)
TEXT_SHADOW = (0, 0, 0)


def check_options(out: Path, fps: float, width: int, height: int) -> None:
    """Refuse, before rendering, what could not be written: one line naming the flag."""
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise ConfigError(f"--out: expected a file name ending in .gif or .mp4, got {out.name}")
    if out.is_dir():
        raise ConfigError(f"--out: {out} is a folder")
    if suffix == ".mp4" and not _has_mp4_writer():
        raise ConfigError("--out: writing .mp4 needs imageio with ffmpeg (pip install 'imageio[ffmpeg]'); "
                          ".gif needs nothing more")
    if not (math.isfinite(fps) and 0.0 < fps <= MAX_FPS):
        raise ConfigError(f"--fps: expected a number in (0, {MAX_FPS:g}], got {fps:g}")
    for flag, v in (("--width", width), ("--height", height)):
        if not MIN_SIZE <= v <= MAX_SIZE:
            raise ConfigError(f"{flag}: expected {MIN_SIZE} to {MAX_SIZE} pixels, got {v}")
    if suffix == ".mp4" and (width % 2 or height % 2):
        raise ConfigError("--width/--height: an MP4 needs an even frame size")


def _has_mp4_writer() -> bool:
    try:
        import imageio.v3  # noqa: F401
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return False
    return True


def frame_samples(time_s: np.ndarray, fps: float, start_s: float | None = None,
                  end_s: float | None = None) -> np.ndarray:
    """Trace sample indices one frame period apart (at most every sample), from ``start_s``
    (default the first sample) to ``end_s`` (default the last)."""
    t = np.asarray(time_s, np.float64)
    t0 = t[0] if start_s is None else max(float(t[0]), start_s)
    t1 = t[-1] if end_s is None else min(float(t[-1]), end_s)
    wanted = np.arange(t0, t1 + 0.01 / fps, 1.0 / fps)  # t1 itself where it falls on a frame
    hi = np.clip(np.searchsorted(t, wanted), 1, t.size - 1)
    nearest = np.where(np.abs(t[hi - 1] - wanted) <= np.abs(t[hi] - wanted), hi - 1, hi)
    return np.unique(nearest if t.size > 1 else np.zeros(1, int))


def marked(images: np.ndarray, times_s: np.ndarray, caption: str, fall_time_s: float,
           fall_text: str) -> np.ndarray:
    """``images`` with the caption and time on each frame; from ``fall_time_s`` on, a red tint
    and ``fall_text``."""
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default()
    out = []
    for img, t in zip(images, times_s):
        fell = t >= fall_time_s
        if fell:
            img = ((1.0 - FALL_TINT_SHARE) * img + FALL_TINT_SHARE * FALL_TINT).astype(np.uint8)
        pil = Image.fromarray(np.ascontiguousarray(img))
        draw = ImageDraw.Draw(pil)
        lines = [f"{caption}   t = {t:5.2f} s"] + ([fall_text] if fell else [])
        for k, text in enumerate(lines):
            xy = (6, 4 + 14 * k)
            draw.text((xy[0] + 1, xy[1] + 1), text, fill=TEXT_SHADOW, font=font)
            draw.text(xy, text, fill=TEXT_COLOUR, font=font)
        out.append(np.asarray(pil))
    return np.stack(out)


def gif_durations_ms(n: int, fps: float) -> list[int]:
    """Frame times of a GIF at ``fps``: GIF counts whole hundredths of a second, so the times
    alternate (30, 40, 30 ms at 30 fps) to keep the pace; browsers slow frames under 20 ms."""
    edges = np.round(np.arange(n + 1) * (100.0 / fps)) * 10
    return [max(20, int(d)) for d in np.diff(edges)]


def write(images: np.ndarray, fps: float, out: Path) -> None:
    """The frames as a looping GIF (Pillow) or an MP4 (imageio with ffmpeg) at ``out``, written
    atomically."""
    import os
    import tempfile

    from bhr6p_jax._io import atomic_write

    out = Path(out)
    if out.suffix.lower() == ".mp4":
        import imageio.v2 as imageio

        fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.stem}.", suffix=".mp4")
        os.close(fd)
        try:
            imageio.mimwrite(tmp, list(images), fps=fps, macro_block_size=1)
            os.replace(tmp, out)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return
    from PIL import Image

    frames = [Image.fromarray(np.ascontiguousarray(f)) for f in images]
    buf = io.BytesIO()
    # Pillow drops a frame identical to the one before; the time caption makes every frame differ
    # (down to a few dozen pixels wide), so the video keeps its pace.
    frames[0].save(buf, format="GIF", save_all=True, append_images=frames[1:], loop=0,
                   duration=gif_durations_ms(len(frames), fps), optimize=False)
    atomic_write(out, buf.getvalue())


def fall_of(metrics: dict, world: int) -> tuple[float, str]:
    """When world ``world`` fell (inf if it did not) and the text that marks it."""
    if bool(metrics["diverged"][world]):
        t = float(metrics["fall_time_s"][world]) if bool(metrics["fallen"][world]) else math.inf
        return t, "the physics diverged"
    if bool(metrics["fallen"][world]):
        t = float(metrics["fall_time_s"][world])
        return t, f"FELL at {t:.2f} s"
    return math.inf, ""


def render_frames(model, mocap, traces: dict, metrics: dict, world: int, samples: np.ndarray, caption: str,
                  width: int = WIDTH, height: int = HEIGHT):
    """``(frames (n, height, width, 3) uint8, None)`` of ``world`` at trace ``samples`` in
    ``model`` (``mocap``: the platform's poses, or None), marked; or ``(None, one-line reason)``
    where offscreen rendering cannot run."""
    from bhr6p_jax.report import snapshots

    qpos = snapshots.poses(model, traces, world, samples)
    images, reason = snapshots.render(model, qpos, snapshots.lookat(traces, world, samples),
                                      *(mocap or (None, None)), width=width, height=height)
    if images is None:
        return None, reason
    fall_t, fall_text = fall_of(metrics, world)
    if bool(metrics["diverged"][world]) and not math.isfinite(fall_t):
        caption += " (its physics diverged)"
    times = np.asarray(traces["time_s"][world])[samples]
    return marked(images, times, caption, fall_t, fall_text), None


def render_world(config, traces: dict, metrics: dict, world: int, fps: float = FPS, width: int = WIDTH,
                 height: int = HEIGHT, start_s: float | None = None, end_s: float | None = None):
    """``(frames, times_s, None)`` of ``world`` of a rollout run with ``config`` (its terrain
    rebuilt), from ``start_s`` to ``end_s`` at ``fps``; or ``(None, None, one-line reason)``."""
    from bhr6p_jax.report import snapshots

    time_s = np.asarray(traces["time_s"][world])
    samples = frame_samples(time_s, fps, start_s, end_s)
    model, mocap = snapshots.rollout_model(config, world, time_s[samples])
    caption = f"world {world}: {config.run.controller} on {Path(config.run.terrain).stem}"
    frames, reason = render_frames(model, mocap, traces, metrics, world, samples, caption, width, height)
    return (None, None, reason) if frames is None else (frames, time_s[samples], None)


CLIP_S = 4.0
"""The report's clip: the last seconds up to shortly after the fall (or the end of the walk)."""
CLIP_FPS = 10.0
CLIP_WIDTH, CLIP_HEIGHT = 320, 240


def clip_samples(time_s: np.ndarray, fall_time_s: float) -> np.ndarray:
    from bhr6p_jax.report.snapshots import AFTER_FALL_S

    end = min(float(time_s[-1]), fall_time_s + AFTER_FALL_S) if math.isfinite(fall_time_s) else float(time_s[-1])
    return frame_samples(time_s, CLIP_FPS, end - CLIP_S, end)
