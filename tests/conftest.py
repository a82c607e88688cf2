"""The suite's process set-up, made before any test module is imported.

Importing :mod:`bhr6p_jax` sets nothing process-wide, and the test modules import the
controllers, which start JAX's backends: the CPU scheduler flag (without which the closed loop
can stall for good on a machine with few cores) and the compilation cache must be in place
first.  Every pytest-xdist worker imports this file too, and the command-line processes the
tests start inherit ``XLA_FLAGS`` from here (and set themselves up in ``bhr6p_jax.cli.main``).
"""
from bhr6p_jax import runtime

runtime.configure_process()
