"""bhr6p_jax: batched, differentiable simulation and tuning of the hierarchical
compliance controller of a position-controlled biped (BHR-6P-like) in MuJoCo MJX.
"""
from __future__ import annotations

import contextlib
import io

__version__ = "0.1.0"

# MJX 3.17 prints a notice to stdout when its optional Warp backend is absent.  stdout belongs
# to the caller (the CLI's JSON output, a library user's own), so mujoco.mjx is imported here,
# quietly, before any module of the package imports it.  This stays at import rather than in
# runtime.configure_process: library use need not call that, and would print otherwise; it sets
# nothing process-wide.  The process-wide settings (CPU affinity, XLA_FLAGS, the compilation
# cache) are runtime.configure_process's, which entry points call: importing the package leaves
# the caller's process as it is.
with contextlib.redirect_stdout(io.StringIO()):
    import mujoco.mjx  # noqa: F401
