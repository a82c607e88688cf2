"""Tuned parameter sets against the shipped defaults, on fresh worlds none of the searches saw.

Each config (a ``tuned.yaml`` of ``bhr6p tune``, a ``best.yaml`` of ``bhr6p sweep`` or of the
tuner's CMA-ES, or any ``rollout --config`` file) and the defaults (the first config without its
``controller`` section: the paper's parameters, and the stabilizer's configured gains) run the
same ``--worlds`` worlds drawn from ``--seed`` (use one that differs from every training and
held-out seed), with the terrain, speed, horizon, gait, engine and randomization of the first
config unless given.  Printed per config: falls (Wilson 95 % interval) and their paired change
from the defaults on the same worlds, the impact p95 in body weights (bootstrap 95 % interval)
and its paired change (:func:`bhr6p_jax.tune.table.paired_p95_difference`,
:func:`~bhr6p_jax.tune.table.paired_rate_difference`), and the mean impact peak.

    python benchmarks/confirm_tuning.py results/tune/impact/tuned.yaml --worlds 1024 --seconds 6 --seed 7000
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from bhr6p_jax import runtime

# Before the imports below: importing the controllers starts JAX's backends, and XLA reads
# XLA_FLAGS (the CPU scheduler flag) only when they start.
runtime.configure_process()

from bhr6p_jax import config as config_lib  # noqa: E402
from bhr6p_jax.stats import wilson_interval  # noqa: E402
from bhr6p_jax.sim import runner  # noqa: E402
from bhr6p_jax.tune.table import bootstrap_p95_ci, paired_p95_difference, paired_rate_difference  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("configs", type=Path, nargs="+", help="rollout config files with tuned controller parameters")
    ap.add_argument("--worlds", type=int, default=64)
    ap.add_argument("--seconds", type=float, help="simulated seconds per world (default: the first config's)")
    ap.add_argument("--seed", type=int, required=True, help="seed of the fresh worlds")
    ap.add_argument("--out", type=Path, help="also write the JSON summary here")
    args = ap.parse_args()
    try:
        datas = [config_lib.load_yaml(p) for p in args.configs]
        first = datas[0].get("run", {})  # load_yaml returns a mapping or raises ConfigError
        over = {"run.batch": args.worlds, "run.seed": args.seed}
        if args.seconds is not None:
            over["run.seconds"] = args.seconds
        defaults = {k: v for k, v in datas[0].items() if k != "controller"}
        cfgs = [("defaults", config_lib.build(defaults, over))]
        for p, d in zip(args.configs, datas):
            d = dict(d)
            d["run"] = {**d.get("run", {}), **{k: first[k] for k in ("terrain", "seconds") if k in first}}
            for section in ("gait", "engine", "randomize"):  # the first config's worlds and robots
                if section in datas[0]:
                    d[section] = datas[0][section]
                else:
                    d.pop(section, None)
            cfgs.append((str(p), config_lib.build(d, over)))
    except config_lib.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    weight = runner.weight_n()
    rows, base = [], None
    for name, cfg in cfgs:
        res = runner.run(cfg, show_progress=False)
        m = {k: np.asarray(v) for k, v in res.metrics.items()}
        if base is None:
            base = m
        ok = ~(np.asarray(base["diverged"], bool) | np.asarray(m["diverged"], bool))
        before = np.asarray(base["impact_peak_n"], np.float64)[ok] / weight
        after = np.asarray(m["impact_peak_n"], np.float64)[ok] / weight
        # a diverged world counts as a fall (it is flagged, and its peaks are frozen)
        fell = np.asarray(m["fallen"], bool) | np.asarray(m["diverged"], bool)
        fell_base = np.asarray(base["fallen"], bool) | np.asarray(base["diverged"], bool)
        falls = int(fell.sum())
        lo, hi = wilson_interval(falls, int(fell.size))
        p_lo, p_hi = bootstrap_p95_ci(after)
        row = {"config": name, "worlds": int(fell.size), "falls": falls, "fall_rate_lo": lo, "fall_rate_hi": hi,
               "fall_rate_change_vs_defaults": paired_rate_difference(fell_base, fell),
               "impact_peak_bw_p95": float(np.percentile(after, 95)), "impact_peak_bw_p95_lo": p_lo,
               "impact_peak_bw_p95_hi": p_hi, "impact_peak_bw_mean": float(after.mean()),
               "p95_change_vs_defaults": paired_p95_difference(before, after), "compile_s": res.compile_s,
               "run_s": res.run_s}
        rows.append(row)
        d, f = row["p95_change_vs_defaults"], row["fall_rate_change_vs_defaults"]
        print(f"{name}: falls {falls}/{row['worlds']} [{100 * lo:.1f} %, {100 * hi:.1f} %], change "
              f"{100 * f['value']:+.1f} [{100 * f['lo']:+.1f}, {100 * f['hi']:+.1f}] points; impact p95 "
              f"{row['impact_peak_bw_p95']:.3f} bw [{p_lo:.3f}, {p_hi:.3f}], change {d['value']:+.3f} "
              f"[{d['lo']:+.3f}, {d['hi']:+.3f}]; mean {row['impact_peak_bw_mean']:.3f} bw ({res.run_s:.0f} s)",
              flush=True)
    text = json.dumps({"seed": args.seed, "worlds": args.worlds, "rows": rows}, default=float)
    if args.out:
        args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
