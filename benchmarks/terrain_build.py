"""Cost of drawing the terrain of many worlds against the cost of their rollout.

For each terrain: wall time of ``terrain.sample_worlds`` for N worlds (model
build excluded and reported apart), and of a rollout of those N worlds
(hierarchical controller, compiled ahead, run once).

    python benchmarks/terrain_build.py --worlds 4096 --seconds 2 --terrains flat stairs rough mixed
"""
from __future__ import annotations

import argparse
import json
import time

import jax

from bhr6p_jax import runtime

# Before the imports below: importing the controllers starts JAX's backends, and XLA reads
# XLA_FLAGS (the CPU scheduler flag) only when they start.
runtime.configure_process()

from bhr6p_jax import config as config_lib  # noqa: E402
from bhr6p_jax import terrain  # noqa: E402
from bhr6p_jax.sim import runner  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=4096)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--terrains", nargs="+", default=["flat", "stairs", "rough", "mixed"])
    ap.add_argument("--no-rollout", action="store_true")
    args = ap.parse_args()
    from mujoco import mjx

    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind}")
    rows = []
    for name in args.terrains:
        spec = terrain.load_spec(name)
        t0 = time.perf_counter()
        mj_model = terrain.build_model(spec)
        m = mjx.put_model(mj_model)
        build_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        mb, _, _ = terrain.sample_worlds(spec, mj_model, m, jax.random.PRNGKey(0), args.worlds)
        jax.block_until_ready(mb)
        sample_s = time.perf_counter() - t0
        row = {"terrain": name, "worlds": args.worlds, "model_build_s": build_s, "sample_worlds_s": sample_s}
        if not args.no_rollout:
            cfg = config_lib.build({}, {"run.terrain": name, "run.batch": args.worlds, "run.seconds": args.seconds,
                                        "gait.speed_kmh": 4.09})
            fn, fargs, _ = runner.prepare(cfg, info=False)
            t0 = time.perf_counter()
            compiled = fn.lower(*fargs).compile()
            row["rollout_compile_s"] = time.perf_counter() - t0
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(*fargs))
            row["rollout_s"] = time.perf_counter() - t0
            row["rollout_seconds_simulated"] = args.seconds
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(json.dumps({"device": f"{device.platform} {device.device_kind}", "rows": rows}))


if __name__ == "__main__":
    main()
