"""Cost and agreement of the tuner's two gradient modes on one closed-loop rollout.

For each mode, the per-world Jacobian of the tuning loss with respect to the unconstrained
parameters of ``configs/tune/quick.yaml`` (or ``--file``): compile time, time per evaluation
(the mean of ``--repeats`` runs after a warm-up), and the device's peak memory where the
backend reports it.  Forward mode runs the shipped model (two solver iterations); reverse mode
needs one solver iteration, so forward mode is also run on that model and the two Jacobians are
compared there (they must agree to float32 rounding: same function, two ways of differentiating
it).  ``--fd`` adds central differences of the shipped model's loss (step 3e-3).

    python benchmarks/gradient_check.py --worlds 256 --seconds 1.0 --window-steps 50
"""
from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from bhr6p_jax import runtime

# Before the imports below: importing the controllers starts JAX's backends, and XLA reads
# XLA_FLAGS (the CPU scheduler flag) only when they start.
runtime.configure_process()

from bhr6p_jax.sim import runner  # noqa: E402
from bhr6p_jax.tune import gradient  # noqa: E402


def _peak_bytes():
    try:
        stats = jax.devices()[0].memory_stats() or {}
    except Exception:  # noqa: BLE001 - CPU has none
        return None
    return stats.get("peak_bytes_in_use")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--file", default="configs/tune/quick.yaml")
    ap.add_argument("--worlds", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=0.2)
    ap.add_argument("--window-steps", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--modes", nargs="+", default=["forward", "forward-1", "reverse"],
                    help="forward (shipped model), forward-1 (one solver iteration), reverse (one iteration)")
    ap.add_argument("--fd", action="store_true")
    ap.add_argument("--scan", metavar="PARAMETER", help="also print the loss of world 0 at 17 offsets of "
                    "PARAMETER's unconstrained coordinate in [-0.05, 0.05], per mode")
    args = ap.parse_args()
    t = gradient.load(args.file, out="unused")
    worlds = gradient.Worlds(args.worlds, args.seconds, t.train.seed)
    z0 = jnp.asarray(gradient.initial_z(t))
    w = jnp.asarray(t.loss.weights())
    dev = jax.devices()[0]
    print(json.dumps({"device": f"{dev.platform} {dev.device_kind}", "worlds": args.worlds, "seconds": args.seconds,
                      "window_steps": args.window_steps, "parameters": t.columns}), flush=True)
    jacs = {}
    for mode in args.modes:
        reverse = mode == "reverse"
        iters = None if mode == "forward" else 1
        cfg = t.run_config(worlds, engine={"window_steps": args.window_steps, "checkpoint_steps": reverse})
        fn, fargs, _ = runner.prepare(cfg, info=False, solver_iterations=iters)
        f = gradient.make_loss_and_jacobian(t, fn, "reverse" if reverse else "forward")
        t0 = time.perf_counter()
        c = f.lower(z0, w, *fargs).compile()
        compile_s = time.perf_counter() - t0
        jax.block_until_ready(c(z0, w, *fargs))
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            loss, jac = jax.block_until_ready(c(z0, w, *fargs))
        run_s = (time.perf_counter() - t0) / args.repeats
        jac = np.asarray(jac)
        jacs[mode] = jac
        from bhr6p_jax.sim import engine

        substeps = engine.substeps_for(runner.terrain_model(runner.terrain_spec(t.terrain)), cfg.gait.control_dt_s)
        steps = args.worlds * int(round(args.seconds / cfg.gait.control_dt_s)) * substeps
        row = {"mode": mode, "compile_s": compile_s, "jacobian_s": run_s, "physics_steps_per_s": steps / run_s,
               "peak_device_bytes": _peak_bytes(), "finite_worlds": int(np.all(np.isfinite(jac), axis=1).sum()),
               "mean_loss": float(np.nanmean(np.asarray(loss))), "mean_jacobian": np.nanmean(jac, axis=0).tolist()}
        if args.fd and mode == "forward":
            fd = np.zeros_like(jac)
            for i in range(jac.shape[1]):
                e = np.zeros(jac.shape[1], np.float32)
                e[i] = 3e-3
                fd[:, i] = (np.asarray(c(z0 + e, w, *fargs)[0]) - np.asarray(c(z0 - e, w, *fargs)[0])) / 6e-3
            row["mean_central_difference"] = np.nanmean(fd, axis=0).tolist()
        if args.scan:
            i = t.columns.index(args.scan)
            offsets = np.linspace(-0.05, 0.05, 17)
            losses = []
            for off in offsets:
                e = np.zeros(len(t.columns), np.float32)
                e[i] = off
                losses.append(float(np.asarray(c(z0 + e, w, *fargs)[0])[0]))
            jumps = np.abs(np.diff(losses))
            row["scan"] = {"parameter": args.scan, "offsets": offsets.tolist(), "loss_world0": losses,
                           "largest_step_change": float(jumps.max()), "median_step_change": float(np.median(jumps))}
        print(json.dumps(row), flush=True)
    if "reverse" in jacs and "forward-1" in jacs:
        d = np.abs(jacs["reverse"] - jacs["forward-1"])
        scale = np.abs(jacs["forward-1"]).max()
        print(json.dumps({"reverse_vs_forward_1_max_abs_diff": float(np.nanmax(d)),
                          "relative_to_largest_entry": float(np.nanmax(d) / scale) if scale > 0 else None}))


if __name__ == "__main__":
    main()
