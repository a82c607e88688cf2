"""Tuning: parameter sweeps and gradient tuning over the controllers' bounded parameters.

Modules: :mod:`~bhr6p_jax.tune.space` (the search space: axes, their parsing, candidate draws),
:mod:`~bhr6p_jax.tune.table` (the objective and the results table), :mod:`~bhr6p_jax.tune.sweep`
(sweep files and their run), :mod:`~bhr6p_jax.tune.tuning` (tuning files and the bounded
parameter map), :mod:`~bhr6p_jax.tune.gradient` (gradient tuning), :mod:`~bhr6p_jax.tune.search`
(its random-search and CMA-ES baselines), :mod:`~bhr6p_jax.tune.distributed` (chunks shared
among processes).  Batch evaluation (the chunk layout and the compiled programs) is
:mod:`bhr6p_jax.sim.batch`.

:func:`load` / :func:`parse` validate a sweep file into a :class:`Sweep`;
:func:`candidates` draws its candidate parameter sets (deterministic in the seed);
:func:`describe` gives its shape without compiling; :func:`run_sweep` (also :func:`run`)
evaluates every candidate on the same terrain worlds and writes ``results.csv``, ``sweep.yaml``,
``versions.json`` and ``best.yaml``.  See :mod:`bhr6p_jax.tune.sweep` for the file format.
:func:`run_tuning` runs a tuning file (:func:`bhr6p_jax.tune.gradient.load`).
"""
from bhr6p_jax.tune import gradient, search, space, sweep, table, tuning
from bhr6p_jax.tune.gradient import run as run_tuning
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
from bhr6p_jax.tune.sweep import run as run_sweep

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
    "gradient",
    "load",
    "parse",
    "rank",
    "run",
    "run_sweep",
    "run_tuning",
    "search",
    "space",
    "sweep",
    "table",
    "tuning",
]
