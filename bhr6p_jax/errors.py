"""The package's error base classes.

They live in a module that imports nothing of the package, so that any layer (the simulation,
terrain, tuning, reports) can raise them without importing :mod:`bhr6p_jax.config`, which
itself imports those layers to build a run's settings.
"""
from __future__ import annotations


class ConfigError(ValueError):
    """A bad configuration value; the message is one line naming the key."""
