"""bhr6p_jax: batched, differentiable simulation and tuning of the hierarchical
compliance controller of a position-controlled biped (BHR-6P-like) in MuJoCo MJX.
"""
from __future__ import annotations

import contextlib
import io
import os

from bhr6p_jax._cache import enable_compilation_cache

CPU_THREADS_ENV = "BHR6P_CPU_THREADS"


def _limit_cpu_threads(environ=os.environ) -> None:
    """``$BHR6P_CPU_THREADS=N``: run this process on its first N CPUs (set before JAX starts).

    XLA's CPU runtime sizes its thread pools from the CPUs a process may use.  On a two-core
    machine some batch sizes of the closed loop (96 and 256 worlds, not 64 or 128) stalled for
    good inside XLA's thread pool; with one CPU they ran (and about as fast per world, while
    compiling took half as long again).  The scheduler flag below now avoids that stall on any
    number of CPUs; this setting remains a way to bound a process's CPUs.  Unset, nothing changes.
    """
    value = environ.get(CPU_THREADS_ENV, "").strip()
    if not value or not hasattr(os, "sched_setaffinity"):
        return
    if not value.isdigit() or int(value) < 1:
        import sys

        sys.stderr.write(f"error: {CPU_THREADS_ENV}: expected a whole number >= 1, got {value!r}\n")
        raise SystemExit(2)
    cpus = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, cpus[: int(value)])


_limit_cpu_threads()

# XLA's CPU scheduler that orders a program for concurrent execution stalled the closed loop for
# good on two cores (batches of 96 and 256 worlds waited forever in the thread pool; 64 and 128
# ran); with it off 96, 256 and 384 worlds ran.  Only a CPU-only jaxlib gets the flag, since XLA stops
# on a flag it does not know, and a flag the user set wins.
CPU_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"


def _cpu_xla_flags(environ=os.environ) -> None:
    import importlib.util

    flags = environ.get("XLA_FLAGS", "")
    if "xla_cpu_enable_concurrency_optimized_scheduler" in flags:
        return
    platforms = environ.get("JAX_PLATFORMS", "").strip().lower()
    if platforms and platforms != "cpu":
        return
    for plugin in ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin"):
        if importlib.util.find_spec(plugin) is not None:
            return
    environ["XLA_FLAGS"] = f"{flags} {CPU_SCHEDULER_FLAG}".strip()


_cpu_xla_flags()

__version__ = "0.1.0"

# MJX 3.17 prints a notice to stdout when its optional Warp backend is absent;
# stdout belongs to the CLI's JSON output, so the import is made quietly here.
with contextlib.redirect_stdout(io.StringIO()):
    import mujoco.mjx  # noqa: F401

enable_compilation_cache()
