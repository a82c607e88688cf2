"""The blind-walking ladder: fall rates and tracking of a controller on each rung's terrain.

Each rung is a terrain (a named course or a file) walked at a speed by ``--batch`` worlds for
``--seconds`` from ``--seed`` (seeds 50000 and up were never used to develop the controllers).
Prints one JSON line per rung and controller: falls with their Wilson 95 % interval, impact peak
median and p95 (N and body weights), ZMP tracking RMS (median over worlds), sideways drift (max),
mean speed, compile and run time; then a JSON list of all lines.

    python benchmarks/ladder.py --batch 1024 --seconds 10
    python benchmarks/ladder.py --rungs flat waves_3mm --controllers hierarchical paper --batch 64

Rung names: ``flat`` (4.09 km/h), ``speeds`` (flat ground at 0.5 ... 4.5 km/h), and any terrain
name or file that ``bhr6p rollout --terrain`` takes (``waves_3mm``, ``slope_up_2_5deg``,
``slope_up_5deg``, ``slope_down_5deg``, ``slope``, ``step_up``, ``step_down``, ``fig10``,
``mixed``).  ``--engine KEY=VALUE`` sets an ``engine`` key (dotted, e.g.
``stabilizer.dcm.on=false``) for every rung: the ablations; ``--randomize realistic`` walks the
randomized robot of ``configs/randomize/realistic.yaml``; ``--gait KEY=VALUE`` a ``gait`` key
(``foot_lift_m=0.06``): a working point (a rung's speed still sets ``speed_kmh``).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import yaml

from bhr6p_jax import runtime

# Before the imports below: importing the controllers starts JAX's backends, and XLA reads
# XLA_FLAGS (the CPU scheduler flag) only when they start.
runtime.configure_process()

from bhr6p_jax import config as config_lib  # noqa: E402
from bhr6p_jax.robot import constants as rc  # noqa: E402
from bhr6p_jax.sim import runner  # noqa: E402
from bhr6p_jax.stats import wilson_interval  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RUNGS = ("flat", "speeds", "waves_3mm", "slope_up_2_5deg", "slope_up_5deg", "slope_down_5deg",
                 "slope", "step_up", "step_down", "fig10", "mixed")
SPEEDS_KMH = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5)
PAPER_SPEED_KMH = 4.09
WILSON_Z = 1.959964


def terrain_arg(name: str) -> str:
    path = ROOT / "configs" / "terrain" / f"{name}.yaml"
    return str(path) if path.is_file() else name


def nested(dotted: dict) -> dict:
    out: dict = {}
    for key, value in dotted.items():
        d = out
        parts = key.split(".")
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = value
    return out


def measure(rung: str, terrain: str, speed_kmh: float, controller: str, args, engine: dict,
            gait: dict | None = None) -> dict:
    data = {"run": {"terrain": terrain_arg(terrain), "batch": args.batch, "seconds": args.seconds,
                    "seed": args.seed, "controller": controller},
            "gait": {**(gait or {}), "speed_kmh": speed_kmh}, "engine": engine, "randomize": args.randomize}
    cfg = config_lib.build(data)
    t0 = time.perf_counter()
    res = runner.run(cfg, show_progress=False)
    m = res.metrics
    fallen = np.asarray(m["fallen"]).astype(bool)
    diverged = np.asarray(m["diverged"]).astype(bool)
    bad = int((fallen | diverged).sum())
    peak = np.asarray(m["impact_peak_n"])
    weight = float(rc.ROBOT_WEIGHT_N)
    lo, hi = wilson_interval(bad, args.batch, WILSON_Z)
    return {
        "rung": rung, "terrain": terrain, "speed_kmh": speed_kmh, "controller": controller,
        "worlds": args.batch, "seconds": args.seconds, "seed": args.seed, "randomize": args.randomize,
        "falls": bad, "fall_rate": bad / args.batch, "fall_rate_ci95": [round(lo, 4), round(hi, 4)],
        "diverged": int(diverged.sum()),
        "impact_median_n": round(float(np.median(peak)), 1), "impact_p95_n": round(float(np.percentile(peak, 95)), 1),
        "impact_p95_bw": round(float(np.percentile(peak, 95)) / weight, 3),
        "zmp_rms_median_mm": round(1e3 * float(np.median(m["zmp_rms_m"])), 1),
        "drift_max_m": round(float(np.max(np.abs(m["lateral_drift_m"]))), 3),
        "speed_kmh_median": round(float(np.median(m["speed_kmh"])), 3),
        "compile_s": round(res.compile_s, 1), "run_s": round(res.run_s, 1),
        "wall_s": round(time.perf_counter() - t0, 1),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rungs", nargs="+", default=list(DEFAULT_RUNGS))
    ap.add_argument("--controllers", nargs="+", default=["hierarchical"])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=50000)
    ap.add_argument("--engine", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--gait", nargs="*", default=[], metavar="KEY=VALUE")
    ap.add_argument("--randomize", default="none", metavar="NAME|FILE",
                    help="randomized robots, sensors and pushes (a preset of configs/randomize or a file)")
    ap.add_argument("--out", type=Path, default=None, help="also write the JSON list here")
    args = ap.parse_args(argv)
    try:
        engine = nested(pairs(args.engine, "--engine"))
        gait = pairs(args.gait, "--gait")
    except ValueError as err:
        raise SystemExit(f"error: {err}") from None
    rows = []
    try:
        run_rungs(args, engine, rows, gait)
    except config_lib.ConfigError as err:  # a bad rung name, terrain file or engine key: one line
        raise SystemExit(f"error: {err}") from None
    print(json.dumps(rows))


def pairs(items, flag: str) -> dict:
    """``KEY=VALUE`` strings -> {key: YAML value}; a malformed one is a ValueError naming the flag."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"{flag} wants KEY=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        out[key] = yaml.safe_load(value)
    return out


def run_rungs(args, engine: dict, rows: list, gait: dict | None = None) -> None:
    for rung in args.rungs:
        cases = [(f"flat@{v}", "flat", v) for v in SPEEDS_KMH] if rung == "speeds" else [(rung, rung, PAPER_SPEED_KMH)]
        for name, terrain, speed in cases:
            for controller in args.controllers:
                row = measure(name, terrain, speed, controller, args, engine, gait)
                if args.engine:
                    row["engine"] = args.engine
                if args.gait:
                    row["gait"] = args.gait
                rows.append(row)
                print(json.dumps(row), flush=True)
                if args.out is not None:
                    args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
