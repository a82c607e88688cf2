"""The objective and the results table of a sweep: its columns, rows, ranking and replay config.

:func:`candidate_metrics` turns one candidate's per-world metrics into the table's metric
columns (:data:`METRIC_COLUMNS`: rates with Wilson intervals, means with normal intervals, the
impact p95 and the :class:`Objective`'s score); :func:`rank` orders rows, feasible first.  A row
is written as text once (:func:`format_cell`: ``repr`` of the float, so that it parses back to
the same number) and a resumed sweep compares text (:func:`existing_rows`), so that a resumed
table equals an uninterrupted one byte for byte.  :func:`true_metrics` adds bootstrap intervals
of the impact p95 for the tuner's summaries.

YAML and the simulator are imported inside the functions that use them: this module is imported when a file is read, before anything needs them.
"""
from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from bhr6p_jax._io import atomic_write
from bhr6p_jax.errors import ConfigError
from bhr6p_jax.stats import wilson_interval
from bhr6p_jax.tune.space import format_g, number

RESULTS_CSV = "results.csv"
Z_95 = 1.96
BOOTSTRAP_RESAMPLES = 2000
MEAN_METRICS = ("impact_peak_n", "speed_kmh", "zmp_rms_m", "force_rms_n")
METRIC_COLUMNS = (
    "fall_rate", "fall_rate_lo", "fall_rate_hi",
    "diverged", "diverged_lo", "diverged_hi",
    "impact_peak_n_p95", "impact_peak_bw_p95",
    *(f"{m}_mean{s}" for m in MEAN_METRICS for s in ("", "_lo", "_hi")),
    "score", "feasible",
)


@dataclass(frozen=True)
class Objective:
    """``score = impact_p95_weight * p95(impact) / body weight + fall_rate_weight * (falls + diverged)``;
    above ``max_fall_rate`` of falls and diverged worlds a candidate is infeasible."""

    impact_p95_weight: float = 1.0
    fall_rate_weight: float = 10.0
    max_fall_rate: float | None = None


def parse_objective(obj) -> Objective:
    """A file's ``objective`` section; a one-line ConfigError naming the key otherwise."""
    if not isinstance(obj, Mapping):
        raise ConfigError(f"objective: expected a mapping, got {obj!r}")
    names = [f.name for f in dataclasses.fields(Objective)]
    kw = {}
    for k, v in obj.items():
        if k not in names:
            raise ConfigError(f"unknown key 'objective.{k}' (known: {', '.join(names)})")
        if k == "max_fall_rate" and v is None:
            kw[k] = None
            continue
        kw[k] = number(v, f"objective.{k}")
        if kw[k] < 0.0 or (k == "max_fall_rate" and kw[k] > 1.0):
            raise ConfigError(f"objective.{k}: {format_g(kw[k])} is outside [0, {'1' if k == 'max_fall_rate' else 'inf'})")
    return Objective(**kw)


# -- metrics ---------------------------------------------------------------------------------


def format_cell(x) -> str:
    """One table cell: ``repr`` of the float (it parses back to the same number), ``true``/``false``."""
    if isinstance(x, (bool, np.bool_)):
        return "true" if x else "false"
    return repr(float(x))


def mean_ci(x: np.ndarray) -> tuple[float, float, float]:
    """Mean and normal-approximation 95 % interval (NaN where too few values)."""
    if x.size == 0:
        return (math.nan, math.nan, math.nan)
    m = float(np.mean(x))
    if x.size < 2:
        return (m, math.nan, math.nan)
    half = Z_95 * float(np.std(x, ddof=1)) / math.sqrt(x.size)
    return (m, m - half, m + half)


def candidate_metrics(metrics: Mapping[str, np.ndarray], objective: Objective) -> dict[str, Any]:
    """The table's metric columns for one candidate from its per-world metrics."""
    from bhr6p_jax.sim.runner import weight_n

    diverged = np.asarray(metrics["diverged"], bool)
    ok = ~diverged
    fallen = np.asarray(metrics["fallen"], bool) & ok
    n = int(diverged.size)
    k_fall, k_div = int(fallen.sum()), int(diverged.sum())
    out: dict[str, Any] = {}
    out["fall_rate"] = k_fall / n
    out["fall_rate_lo"], out["fall_rate_hi"] = wilson_interval(k_fall, n)
    out["diverged"] = k_div / n
    out["diverged_lo"], out["diverged_hi"] = wilson_interval(k_div, n)
    impact = np.asarray(metrics["impact_peak_n"], np.float64)[ok]
    p95 = float(np.percentile(impact, 95)) if impact.size else math.nan
    out["impact_peak_n_p95"] = p95
    out["impact_peak_bw_p95"] = p95 / weight_n()
    for m in MEAN_METRICS:
        x = np.asarray(metrics[m], np.float64)[ok]
        out[f"{m}_mean"], out[f"{m}_mean_lo"], out[f"{m}_mean_hi"] = mean_ci(x)
    failed = (k_fall + k_div) / n
    score = objective.impact_p95_weight * out["impact_peak_bw_p95"] + objective.fall_rate_weight * failed
    out["score"] = score if math.isfinite(score) else math.inf
    out["feasible"] = objective.max_fall_rate is None or failed <= objective.max_fall_rate
    return out


def rank(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Feasible candidates first, then by score, then by id."""
    return sorted(rows, key=lambda r: (not r["feasible"], r["score"], r["candidate"]))


# -- true metrics ----------------------------------------------------------------------------


# Both bootstraps are written out rather than taken from scipy.stats.bootstrap (whose percentile
# method draws the same today): their intervals are part of summary.json, which must not change
# with scipy's version.
def bootstrap_p95_ci(x: np.ndarray, seed: int = 0) -> tuple[float, float]:
    """The percentile bootstrap's 95 % interval of the p95 of ``x`` (NaN for fewer than 2)."""
    if x.size < 2:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, x.size, (BOOTSTRAP_RESAMPLES, x.size))
    p = np.percentile(x[idx], 95, axis=1)
    return float(np.percentile(p, 2.5)), float(np.percentile(p, 97.5))


def true_metrics(metrics: Mapping[str, np.ndarray], objective: Objective) -> dict[str, Any]:
    """The sweep table's metrics plus a bootstrap 95 % interval of the impact p95 (body weights)."""
    from bhr6p_jax.sim.runner import weight_n

    row = candidate_metrics(metrics, objective)
    ok = ~np.asarray(metrics["diverged"], bool)
    impact = np.asarray(metrics["impact_peak_n"], np.float64)[ok] / weight_n()
    row["impact_peak_bw_p95_lo"], row["impact_peak_bw_p95_hi"] = bootstrap_p95_ci(impact)
    return {k: (bool(v) if isinstance(v, (bool, np.bool_)) else float(v)) for k, v in row.items()}


def paired_p95_difference(before: np.ndarray, after: np.ndarray, seed: int = 0) -> dict[str, float]:
    """p95(after) - p95(before) of impact peaks on the same worlds, with a paired bootstrap 95 % interval."""
    d = float(np.percentile(after, 95) - np.percentile(before, 95))
    if before.size < 2:
        return {"value": d, "lo": math.nan, "hi": math.nan}
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, before.size, (BOOTSTRAP_RESAMPLES, before.size))
    diffs = np.percentile(after[idx], 95, axis=1) - np.percentile(before[idx], 95, axis=1)
    return {"value": d, "lo": float(np.percentile(diffs, 2.5)), "hi": float(np.percentile(diffs, 97.5))}


def paired_rate_difference(before: np.ndarray, after: np.ndarray, seed: int = 0) -> dict[str, float]:
    """rate(after) - rate(before) of a per-world event (a fall) on the same worlds, with a paired
    bootstrap 95 % interval (the worlds resampled together, as for the p95 above).  Pairing
    leaves only the worlds where the two disagree to move it: two sets that fall on the same
    hard worlds differ by far less than their separate Wilson intervals would allow."""
    b, a = np.asarray(before, np.float64), np.asarray(after, np.float64)
    d = float(a.mean() - b.mean())
    if b.size < 2:
        return {"value": d, "lo": math.nan, "hi": math.nan}
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, b.size, (BOOTSTRAP_RESAMPLES, b.size))
    diffs = (a[idx] - b[idx]).mean(axis=1)
    return {"value": d, "lo": float(np.percentile(diffs, 2.5)), "hi": float(np.percentile(diffs, 97.5))}


# -- results files ---------------------------------------------------------------------------


def header(columns: list[str]) -> list[str]:
    """The table's columns: the candidate, its parameter ``columns``, the metrics."""
    return ["candidate", *columns, *METRIC_COLUMNS]


def write_table(path: Path, head: list[str], lines: Mapping[int, str]):
    """The table with its rows in candidate order, written atomically (a reader never sees half)."""
    text = ",".join(head) + "\n" + "".join(lines[k] + "\n" for k in sorted(lines))
    atomic_write(path, text.encode())


def parse_row(head: list[str], line: str) -> dict[str, Any]:
    """One row of text back to values (the candidate an int, ``feasible`` a bool, the rest floats)."""
    row: dict[str, Any] = {}
    for k, v in zip(head, line.split(",")):
        if k == "candidate":
            row[k] = int(v)
        elif k == "feasible":
            row[k] = v == "true"
        else:
            row[k] = float(v)
    return row


def diff_key(a, b, prefix="") -> str | None:
    """The first dotted key at which two resolved files differ (``None`` where they are equal)."""
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        for k in list(a) + [k for k in b if k not in a]:
            if k not in a or k not in b:
                return f"{prefix}{k}"
            d = diff_key(a[k], b[k], f"{prefix}{k}.")
            if d is not None:
                return d
        return None
    return None if a == b else (prefix[:-1] or "sweep")


def existing_rows(resolved: dict, columns: list[str], out: Path, resume: bool, overwrite: bool,
                  expected: list[str], needs_results: bool = False) -> dict[int, str]:
    """``{candidate: row text}`` of the table in ``out`` that a resume keeps, after checking that it
    is this sweep's (``resolved``: its ``sweep.yaml`` data; ``columns``: its parameter columns;
    ``expected``: each candidate's parameter cells as text).

    Raises:
      ConfigError: a table exists without ``resume`` or ``overwrite``; the saved sweep differs;
        a row is malformed or is not one of this sweep's candidates.
    """
    import yaml

    table, saved = out / RESULTS_CSV, out / "sweep.yaml"
    if resume and needs_results and not table.is_file():
        # A resume that silently started over would hide a mistyped folder and cost a whole sweep.
        raise ConfigError(f"--resume: {table} does not exist, so there is nothing to resume (drop --resume to start)")
    if not resume:
        if table.exists() and not overwrite:
            raise ConfigError(f"out: {table} exists (pass --resume to continue or --overwrite to start over)")
        return {}
    if not saved.is_file():
        if table.exists():
            raise ConfigError(f"--resume: {saved} is missing, so {table} cannot be checked")
        return {}
    try:
        old = yaml.safe_load(saved.read_text()) or {}
    except yaml.YAMLError:
        raise ConfigError(f"--resume: {saved} is not valid YAML") from None
    new = yaml.safe_load(yaml.safe_dump(resolved, sort_keys=False))
    old.pop("out", None)
    new.pop("out", None)
    key = diff_key(new, old)
    if key is not None:
        raise ConfigError(f"--resume: the sweep differs from {saved} (at '{key}'); pass --overwrite to start over")
    if not table.exists():
        return {}
    lines = table.read_text().splitlines()
    head = header(columns)
    if not lines or lines[0] != ",".join(head):
        raise ConfigError(f"--resume: {table} does not have this sweep's columns")
    rows = {}
    for line in lines[1:]:
        if not line:
            continue
        fields = line.split(",")
        if len(fields) != len(head):
            raise ConfigError(f"--resume: {table} has a malformed row: {line[:60]!r}")
        cid = int(fields[0])
        if not 0 <= cid < len(expected) or ",".join(fields[1:1 + len(columns)]) != expected[cid]:
            raise ConfigError(f"--resume: candidate {fields[0]} in {table} is not this sweep's")
        rows[cid] = line
    return rows


def versions() -> dict[str, str | None]:
    """The versions of the packages that produced a results folder (``versions.json``)."""
    from importlib import metadata

    import bhr6p_jax

    out: dict[str, str | None] = {"bhr6p_jax": bhr6p_jax.__version__}
    for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "scipy"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    out["python"] = sys.version.split()[0]
    return out


def controller_section(leaves: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """The ``controller`` section of a config file: each leaf as plain numbers, clipped to BOUNDS."""
    from bhr6p_jax.control.params import BOUNDS

    ctrl = {}
    for name, value in leaves.items():
        lo, hi, _ = BOUNDS[name]
        v = np.clip(np.asarray(value, np.float64), np.asarray(lo, np.float64), np.asarray(hi, np.float64))
        ctrl[name] = v.tolist()
    return ctrl


def replay_config(leaves: Mapping[str, np.ndarray], *, controller: str, terrain: str, worlds: int,
                  seconds: float, seed: int, speed_kmh: float, randomize: str,
                  gait: Mapping[str, Any] | None = None, engine: Mapping[str, Any] | None = None) -> dict:
    """A config file (run, gait, controller) that replays the parameter set ``leaves`` on the
    worlds ``worlds`` x ``seconds`` of ``seed`` (a sweep's best, a tuned set on the held-out worlds),
    with the file's ``gait`` and ``engine`` settings."""
    return {
        "run": {
            "controller": controller,
            "terrain": terrain,
            "batch": worlds,
            "seconds": seconds,
            "seed": seed,
        },
        "gait": {**(gait or {}), "speed_kmh": speed_kmh},
        **({"engine": dict(engine)} if engine else {}),
        "controller": controller_section(leaves),
        # the randomized robots too, so that the replay walks the same worlds
        **({"randomize": randomize} if randomize != "none" else {}),
    }
