"""Results folders: which kind a folder is, and its contents as plain data.

* ``rollout`` (``bhr6p rollout --out``): ``result.json`` (kind rollout) or ``summary.json`` with
  ``metrics.json``; ``config.yaml``; ``traces.npz`` if traced.
* ``sweep`` (``bhr6p sweep``): ``results.csv`` and ``sweep.yaml``; ``best.yaml`` once finished.
* ``tune``: ``learning_curve.csv`` (``iteration`` and numeric columns), ``summary.json``,
  ``tuned.yaml`` (a config file, or a mapping of dotted parameter names to values).
* ``reproduce`` (``bhr6p reproduce``): ``results.json`` with one entry per experiment, PNGs.

Anything unreadable raises :class:`ReportError`, one line naming the file.
"""
from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bhr6p_jax.errors import ConfigError

KINDS = ("rollout", "sweep", "tune", "reproduce")
SWEEP_REQUIRED = ("candidate", "fall_rate", "diverged", "impact_peak_bw_p95", "score", "feasible")


class ReportError(ConfigError):
    """A results folder that cannot be reported on; one line naming the file."""


@dataclass
class Folder:
    kind: str
    path: Path
    files: dict[str, Any] = field(default_factory=dict)  # parsed contents by file name
    chosen_label: str | None = None  # label of the folder's own parameters
    controller: str = "hierarchical"
    overrides: dict = field(default_factory=dict)
    gait: Any = None  # GaitConfig of the folder's runs
    config: Any = None  # RunConfig, where the folder has one
    notes: list[str] = field(default_factory=list)


def detect(path: Path) -> str:
    path = Path(path)
    if not path.exists():
        raise ReportError(f"results folder not found: {path}")
    if not path.is_dir():
        raise ReportError(f"{path}: not a folder")
    has = lambda name: (path / name).is_file()
    if has("results.csv") and has("sweep.yaml"):
        return "sweep"
    if has("learning_curve.csv"):
        return "tune"
    if has("result.json"):
        stamp = _json(path / "result.json")
        if isinstance(stamp, dict) and stamp.get("kind") in KINDS:
            return stamp["kind"]
    if has("summary.json") and has("metrics.json"):
        return "rollout"
    if has("results.json"):
        return "reproduce"
    found = ", ".join(sorted(p.name for p in path.iterdir())[:8]) or "nothing"
    raise ReportError(f"{path}: not a rollout, sweep, tune or reproduce results folder (it holds: {found})")


def _json(path: Path):
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise ReportError(f"{path.name}: not valid JSON") from None


def _yaml(path: Path):
    from bhr6p_jax import config as config_lib

    try:
        return config_lib.load_yaml(path)
    except ConfigError as err:
        raise ReportError(str(err).replace(str(path), path.name)) from None


def _number(text: str, where: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ReportError(f"{where}: not a number: {text[:30]!r}") from None


def read_csv(path: Path) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a CSV file whose rows all have the header's length."""
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise ReportError(f"{path.name}: not a text file") from None
    try:
        rows = list(csv.reader(io.StringIO(text)))
    except csv.Error as err:
        raise ReportError(f"{path.name}: not valid CSV ({err})") from None
    rows = [r for r in rows if r]
    if not rows:
        raise ReportError(f"{path.name}: empty (no header)")
    head = [h.strip() for h in rows[0]]
    if len(set(head)) != len(head) or any(not h for h in head):
        raise ReportError(f"{path.name}: the header has empty or repeated column names")
    for i, r in enumerate(rows[1:], 2):
        if len(r) != len(head):
            raise ReportError(f"{path.name}: line {i} has {len(r)} field{'s' * (len(r) != 1)}, the header {len(head)}")
    return head, rows[1:]


def sweep_rows(path: Path) -> tuple[list[str], list[dict[str, Any]]]:
    head, rows = read_csv(path)
    missing = [c for c in SWEEP_REQUIRED if c not in head]
    if missing:
        raise ReportError(f"{path.name}: missing column {missing[0]}")
    out = []
    for i, r in enumerate(rows, 2):
        row: dict[str, Any] = {}
        for k, v in zip(head, r):
            where = f"{path.name}: line {i}, column {k}"
            if k == "feasible":
                if v not in ("true", "false"):
                    raise ReportError(f"{where}: expected true or false, got {v[:30]!r}")
                row[k] = v == "true"
            elif k == "candidate":
                x = _number(v, where)
                if not x.is_integer():
                    raise ReportError(f"{where}: expected an integer, got {v[:30]!r}")
                row[k] = int(x)
            else:
                row[k] = _number(v, where)
        out.append(row)
    if not out:
        raise ReportError(f"{path.name}: no candidates yet")
    return head, out


def numeric_columns(path: Path) -> dict[str, np.ndarray]:
    """Every column of a CSV file whose values are all numbers (empty cells are NaN)."""
    head, rows = read_csv(path)
    if not rows:
        raise ReportError(f"{path.name}: no rows")
    cols = {}
    for j, name in enumerate(head):
        vals = []
        for r in rows:
            v = r[j].strip()
            try:
                vals.append(float(v) if v else math.nan)
            except ValueError:
                break
        else:
            cols[name] = np.asarray(vals, np.float64)
    if not cols:
        raise ReportError(f"{path.name}: no numeric column")
    return cols


def _per_world(key: str, values) -> np.ndarray:
    """A per-world list of metrics.json as an array; null (a non-finite number) as inf or NaN."""
    missing = math.inf if key == "fall_time_s" else math.nan
    try:
        if isinstance(values, list) and values and isinstance(values[0], bool):
            return np.asarray(values, bool)
        return np.asarray([missing if x is None else x for x in values], np.float64)
    except (TypeError, ValueError):
        raise ReportError(f"metrics.json: {key}: expected a list of numbers per world") from None


def load(path: Path) -> Folder:
    """Detect the folder's kind and read what a report needs from it."""
    from bhr6p_jax import config as config_lib

    path = Path(path)
    kind = detect(path)
    f = Folder(kind, path)
    if kind == "rollout":
        for name in ("summary.json", "metrics.json"):
            if not (path / name).is_file():
                raise ReportError(f"{path}: a rollout folder needs {name}")
            f.files[name] = _json(path / name)
        metrics = f.files["metrics.json"]
        if not isinstance(metrics, dict) or not all(k in metrics for k in ("fallen", "diverged", "impact_peak_n",
                                                                           "fall_time_s")):
            raise ReportError("metrics.json: expected per-world lists fallen, diverged, impact_peak_n, fall_time_s")
        f.files["metrics"] = {k: _per_world(k, v) for k, v in metrics.items() if not k.startswith("terrain.")}
        if (path / "config.yaml").is_file():
            f.config = config_lib.build(_yaml(path / "config.yaml"))
            f.controller, f.overrides, f.gait = f.config.run.controller, dict(f.config.controller), f.config.gait
            f.chosen_label = "rollout config"
        else:
            f.notes.append("config.yaml is missing: the envelope shows the paper's parameters and the baselines only")
        if (path / "traces.npz").is_file():
            try:
                with np.load(path / "traces.npz") as z:
                    f.files["traces"] = {k: z[k] for k in z.files}
            except (OSError, ValueError) as err:
                raise ReportError(f"traces.npz: not a readable NumPy archive ({type(err).__name__})") from None
    elif kind == "sweep":
        head, rows = sweep_rows(path / "results.csv")
        f.files["columns"], f.files["rows"] = head, rows
        f.files["sweep.yaml"] = _yaml(path / "sweep.yaml")
        if (path / "best.yaml").is_file():
            f.config = config_lib.build(_yaml(path / "best.yaml"))
            f.controller, f.overrides, f.gait = f.config.run.controller, dict(f.config.controller), f.config.gait
            f.chosen_label = "best (sweep)"
        else:
            f.notes.append("best.yaml is missing (an unfinished sweep): the envelope shows the paper's parameters "
                           "and the baselines only")
            speed = f.files["sweep.yaml"].get("speed_kmh")
            f.gait = config_lib.build({}, {"gait.speed_kmh": speed} if speed is not None else {}).gait
    elif kind == "tune":
        f.files["learning_curve"] = numeric_columns(path / "learning_curve.csv")
        if (path / "summary.json").is_file():
            f.files["summary.json"] = _json(path / "summary.json")
        if (path / "tuned.yaml").is_file():
            data = _yaml(path / "tuned.yaml")
            if not any(k in data for k in config_lib.SECTIONS):
                data = {"controller": data}
            f.config = config_lib.build(data)
            f.controller, f.overrides, f.gait = f.config.run.controller, dict(f.config.controller), f.config.gait
            f.chosen_label = "tuned"
        else:
            f.notes.append("tuned.yaml is missing: the envelope shows the paper's parameters and the baselines only")
    else:
        results = _json(path / "results.json")
        if not isinstance(results, dict) or not all(isinstance(v, dict) and "ours" in v for v in results.values()):
            raise ReportError("results.json: expected one entry per experiment with paper, ours, reached")
        f.files["results.json"] = results
        f.files["pngs"] = sorted(p.name for p in path.glob("*.png") if not p.name.startswith("report"))
        f.gait = config_lib.build({}, {"gait.speed_kmh": 4.09}).gait
    if f.gait is None:
        f.gait = config_lib.build({}).gait
    return f
