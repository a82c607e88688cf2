"""The ``rough`` kind: a heightfield sampling a sum of random plane waves.

Per world, ``waves`` plane waves of one wavelength lambda (drawn), random directions and phases:
``raw(x, y) = sum_k cos(kx_k x + ky_k y + p_k)``.  The field is flat up to ``start_x_m``, ramps in
over one wavelength (a smoothstep in x) and is scaled so that its peak |height| beyond the ramp
is the drawn amplitude; heights are clipped to +-amplitude, so that is the peak everywhere.
"""
from __future__ import annotations

import numpy as np

from bhr6p_jax.terrain.spec import RoughParams, hfield_shape

BACK_M = 1.0
"""The heightfield starts this far behind x = 0 (the robot starts on its flat part)."""
BASE_M = 0.1
"""Heightfield base thickness below its lowest point (MuJoCo's size[3])."""
MIN_SCALE_M = 1e-3
"""Smallest elevation scale, so an all-zero amplitude spec still compiles."""
CHUNK_WORLDS = 256
"""Worlds per chunk of the field computation (bounds the temporary memory)."""


def elevation_scale(p: RoughParams) -> float:
    """Static elevation range of the heightfield (MuJoCo's size[2]): heights span +-scale/2."""
    return 2.0 * max(p.amplitude_m.hi, MIN_SCALE_M)


def hfield_size(p: RoughParams) -> list[float]:
    return [0.5 * p.length_m, 0.5 * p.width_m, elevation_scale(p), BASE_M]


def hfield_geom_pos(p: RoughParams) -> list[float]:
    """The heightfield geom's position: data 0.5 is height 0."""
    return [-BACK_M + 0.5 * p.length_m, 0.0, -0.5 * elevation_scale(p)]


def grid(p: RoughParams):
    """Sample coordinates: x (columns,), y (rows,)."""
    rows, cols = hfield_shape(p)
    x = -BACK_M + np.linspace(0.0, p.length_m, cols)
    y = np.linspace(-0.5 * p.width_m, 0.5 * p.width_m, rows)
    return x, y


def envelope(x, start_x, wavelength):
    """0 before ``start_x``, 1 from ``start_x + wavelength``, a smoothstep between."""
    s = np.clip((x - start_x) / wavelength, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def sample(p: RoughParams, draws) -> tuple[np.ndarray, dict]:
    """MuJoCo's normalized elevation per world and the world info (wave parameters included).

    The elevation is (worlds, rows * cols) float32, row-major with rows along y; a height of
    ``z`` metres is stored as ``z / elevation_scale(p) + 0.5``.
    """
    amp = draws.range(p.amplitude_m)
    lam = draws.range(p.wavelength_m)
    x0 = draws.range(p.start_x_m)
    theta = 2.0 * np.pi * draws.uniform((p.waves,))
    phase = 2.0 * np.pi * draws.uniform((p.waves,))
    k = 2.0 * np.pi / lam
    kx, ky = k[:, None] * np.cos(theta), k[:, None] * np.sin(theta)
    x, y = grid(p)
    env = envelope(x[None, :], x0[:, None], lam[:, None])  # (worlds, cols)
    full = env >= 1.0
    full = np.where(full.any(axis=1, keepdims=True), full, True)
    out = np.empty((draws.n, y.size, x.size), np.float32)
    norm = np.empty(draws.n)
    inv_scale = np.float32(1.0 / elevation_scale(p))
    for lo in range(0, draws.n, CHUNK_WORLDS):
        w = slice(lo, lo + CHUNK_WORLDS)
        # cos(a + b) = cos a cos b - sin a sin b with a = kx x + p, b = ky y: two batched matmuls.
        ax = (kx[w, None, :] * x[None, :, None] + phase[w, None, :]).transpose(0, 2, 1)
        by = ky[w, None, :] * y[None, :, None]  # (worlds, rows, waves)
        raw = (np.cos(by).astype(np.float32) @ np.cos(ax).astype(np.float32)
               - np.sin(by).astype(np.float32) @ np.sin(ax).astype(np.float32))
        peak = np.max(np.abs(raw) * full[w, None, :], axis=(1, 2))
        norm[w] = 1.0 / np.maximum(peak, 1e-9)
        raw *= (env[w] * norm[w, None]).astype(np.float32)[:, None, :]
        np.clip(raw, -1.0, 1.0, out=raw)
        raw *= (amp[w] * inv_scale).astype(np.float32)[:, None, None]
        raw += np.float32(0.5)
        out[w] = raw
    info = {
        "amplitude_m": amp,
        "wavelength_m": lam,
        "start_x_m": x0,
        "wave_kx": kx,
        "wave_ky": ky,
        "wave_phase": phase,
        "wave_norm": norm,
    }
    return out.reshape(draws.n, -1), info
