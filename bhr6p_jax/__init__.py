"""bhr6p_jax: batched, differentiable simulation and tuning of the hierarchical
compliance controller of a position-controlled biped (BHR-6P-like) in MuJoCo MJX.
"""
from __future__ import annotations

import contextlib
import io

from bhr6p_jax._cache import enable_compilation_cache

__version__ = "0.1.0"

# MJX 3.17 prints a notice to stdout when its optional Warp backend is absent;
# stdout belongs to the CLI's JSON output, so the import is made quietly here.
with contextlib.redirect_stdout(io.StringIO()):
    import mujoco.mjx  # noqa: F401

enable_compilation_cache()
