"""JAX's persistent compilation cache, on by default for every entry point.

The cache lives in ``$BHR6P_JAX_CACHE_DIR`` (default: the user cache folder,
``~/.cache/bhr6p_jax/xla``); set that variable to ``off`` to disable it.
A second run of the same rollout then loads its compiled program instead of
compiling again.
"""
from __future__ import annotations

import os
from pathlib import Path

ENV_VAR = "BHR6P_JAX_CACHE_DIR"


def cache_dir() -> Path | None:
    value = os.environ.get(ENV_VAR)
    if value is not None and value.strip().lower() in ("", "off", "0", "none"):
        return None
    if value:
        return Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "bhr6p_jax" / "xla"


def enable_compilation_cache() -> Path | None:
    import jax

    path = cache_dir()
    if path is None:
        return None
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path
