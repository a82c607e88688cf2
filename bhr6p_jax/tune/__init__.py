"""Tuning: parameter sweeps over the controllers' bounded parameters.

:func:`load` / :func:`parse` validate a sweep file into a :class:`Sweep`;
:func:`candidates` draws its candidate parameter sets (deterministic in the seed);
:func:`describe` gives its shape without compiling; :func:`run` evaluates every
candidate on the same terrain worlds and writes ``results.csv``, ``sweep.yaml``,
``versions.json`` and ``best.yaml``.  See :mod:`bhr6p_jax.tune.sweep` for the file format.
"""
from bhr6p_jax.tune.sweep import (
    METHODS,
    METRIC_COLUMNS,
    Axis,
    Objective,
    Sweep,
    SweepResult,
    candidate_metrics,
    candidates,
    chunk_layout,
    describe,
    format_description,
    format_top,
    load,
    parse,
    rank,
    run,
)

__all__ = [
    "METHODS",
    "METRIC_COLUMNS",
    "Axis",
    "Objective",
    "Sweep",
    "SweepResult",
    "candidate_metrics",
    "candidates",
    "chunk_layout",
    "describe",
    "format_description",
    "format_top",
    "load",
    "parse",
    "rank",
    "run",
]
