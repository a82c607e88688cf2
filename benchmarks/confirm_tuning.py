"""Tuned parameter sets against the paper's, on fresh worlds none of the searches saw.

Each config (a ``tuned.yaml`` of ``bhr6p tune``, a ``best.yaml`` of ``bhr6p sweep``, or any
``rollout --config`` file) and the paper's parameters run the same ``--worlds`` worlds drawn from
``--seed`` (use one that differs from every training and held-out seed), with the terrain, speed and
horizon of the first config unless given.  Printed per config: falls (Wilson 95 % interval), the
impact p95 in body weights, and its paired change from the paper's parameters on the same worlds
(bootstrap 95 % interval, :func:`bhr6p_jax.tune.gradient.paired_p95_difference`), and the mean
impact peak.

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
from bhr6p_jax.tune.gradient import paired_p95_difference  # noqa: E402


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
        paper = {k: v for k, v in datas[0].items() if k != "controller"}
        cfgs = [("paper", config_lib.build(paper, over))]
        for p, d in zip(args.configs, datas):
            d = dict(d)
            d["run"] = {**d.get("run", {}), **{k: first[k] for k in ("terrain", "seconds") if k in first}}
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
        falls = int(np.asarray(m["fallen"], bool).sum())
        lo, hi = wilson_interval(falls, int(m["fallen"].size))
        row = {"config": name, "worlds": int(m["fallen"].size), "falls": falls, "fall_rate_lo": lo, "fall_rate_hi": hi,
               "impact_peak_bw_p95": float(np.percentile(after, 95)), "impact_peak_bw_mean": float(after.mean()),
               "p95_change_vs_paper": paired_p95_difference(before, after), "compile_s": res.compile_s,
               "run_s": res.run_s}
        rows.append(row)
        d = row["p95_change_vs_paper"]
        print(f"{name}: falls {falls}/{row['worlds']} [{100 * lo:.1f} %, {100 * hi:.1f} %], impact p95 "
              f"{row['impact_peak_bw_p95']:.3f} bw, change {d['value']:+.3f} [{d['lo']:+.3f}, {d['hi']:+.3f}], "
              f"mean {row['impact_peak_bw_mean']:.3f} bw ({res.run_s:.0f} s)", flush=True)
    text = json.dumps({"seed": args.seed, "worlds": args.worlds, "rows": rows}, default=float)
    if args.out:
        args.out.write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
