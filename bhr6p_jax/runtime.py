"""Process-wide settings for the programs that run this package's computations.

Importing :mod:`bhr6p_jax` changes nothing outside the package: a library user's own CPU
affinity, ``XLA_FLAGS`` and JAX configuration stay theirs.  An entry point that runs rollouts
(the ``bhr6p`` command, the benchmark scripts, the test suite) calls :func:`configure_process`
first, before anything starts JAX's backends: XLA reads ``XLA_FLAGS`` and sizes its CPU thread
pools once, when the first backend starts, and importing the controllers already makes JAX
arrays, which starts it.
"""
from __future__ import annotations

import importlib.util
import os
from collections.abc import MutableMapping

from bhr6p_jax._cache import enable_compilation_cache

CPU_THREADS_ENV = "BHR6P_CPU_THREADS"

# XLA's CPU scheduler that orders a program for concurrent execution can leave the closed loop
# waiting forever in XLA's thread pool on a machine with few cores, at some batch sizes and not
# others (benchmarks/RESULTS.md, "A stall on two cores"); with it off every batch runs, with
# bit-identical results, since the schedule changes no arithmetic.
CPU_SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
# XLA stops on a flag it does not know, so only a CPU-only jaxlib gets the flag.
_GPU_PLUGINS = ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin")


def configure_process(environ: MutableMapping[str, str] = os.environ) -> None:
    """Set this process up to run rollouts; call it before JAX starts its backends.

    * ``$BHR6P_CPU_THREADS=N``: the process runs on its first N CPUs (XLA's CPU runtime sizes
      its thread pools from the CPUs a process may use); unset, the affinity is left alone.
    * With a CPU-only jaxlib, :data:`CPU_SCHEDULER_FLAG` is added to ``XLA_FLAGS`` unless
      ``XLA_FLAGS`` already names that flag (a flag the user set wins).
    * JAX's persistent compilation cache is turned on (:mod:`bhr6p_jax._cache`).

    Idempotent: each step leaves a process it has already set up as it is, so every entry point
    may call it.  ``environ`` is the environment to read and write (tests pass a dict).  Raises
    :class:`ValueError` with a one-line message for a ``$BHR6P_CPU_THREADS`` that is not a whole
    number >= 1, before changing anything.
    """
    _limit_cpu_threads(environ)
    _cpu_xla_flags(environ)
    enable_compilation_cache()


def _limit_cpu_threads(environ: MutableMapping[str, str]) -> None:
    value = environ.get(CPU_THREADS_ENV, "").strip()
    if not value:
        return
    if not value.isdigit() or int(value) < 1:
        raise ValueError(f"{CPU_THREADS_ENV}: expected a whole number >= 1, got {value!r}")
    if not hasattr(os, "sched_setaffinity"):
        return
    # The first N of the CPUs allowed now: a second call keeps the same set.
    cpus = sorted(os.sched_getaffinity(0))
    os.sched_setaffinity(0, cpus[: int(value)])


def _cpu_xla_flags(environ: MutableMapping[str, str]) -> None:
    flags = environ.get("XLA_FLAGS", "")
    if "xla_cpu_enable_concurrency_optimized_scheduler" in flags:
        return
    platforms = environ.get("JAX_PLATFORMS", "").strip().lower()
    if platforms and platforms != "cpu":
        return
    if any(importlib.util.find_spec(plugin) is not None for plugin in _GPU_PLUGINS):
        return
    environ["XLA_FLAGS"] = f"{flags} {CPU_SCHEDULER_FLAG}".strip()
