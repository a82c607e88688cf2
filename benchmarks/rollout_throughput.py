"""Closed-loop physics throughput against bare ``mjx.step`` of the same model.

For each batch size: compile time and physics steps per second of (a) the full
closed loop (planner samples, controller, leg IK, sensors, metrics) and (b) a
``lax.scan`` of bare ``mjx.step`` over the same number of physics steps, with
their ratio.  Prints one line per batch and a JSON summary at the end.

    python benchmarks/rollout_throughput.py --batches 64 256 --seconds 2

``--randomize NAME ...`` measures the closed loop under each randomization too (a preset of
``configs/randomize`` or a file; ``none`` is the ideal robot), with its throughput relative to
``none``'s at the same batch.

``--devices N`` splits each batch over the first N local devices (``bhr6p_jax.sim.sharding``;
the batch must be a multiple of N), as ``bhr6p rollout`` and ``bhr6p sweep`` do with all of them.
"""
from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import jax.numpy as jnp

from bhr6p_jax import runtime

# Before the imports below: importing the controllers starts JAX's backends, and XLA reads
# XLA_FLAGS (the CPU scheduler flag) only when they start.
runtime.configure_process()

from bhr6p_jax import config as config_lib  # noqa: E402
from bhr6p_jax.sim import engine, runner, sharding  # noqa: E402


def bare_step_fn(mj_model, n_steps: int, model_in_axes=None):
    from mujoco import mjx

    def world(m, qpos):
        d = mjx.make_data(m).replace(qpos=qpos)
        d = d.replace(ctrl=d.ctrl.at[jnp.asarray(engine.rc.LEG_ACTUATOR_IDS)].set(qpos[jnp.asarray(engine.rc.LEG_QPOS_ADR)]))

        def body(dd, _):
            return mjx.step(m, dd), None

        d, _ = jax.lax.scan(body, d, None, length=n_steps)
        return d.qpos

    return jax.jit(jax.vmap(world, in_axes=(model_in_axes, 0)))


def timed(fn, args, repeats: int):
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t0)
    return compile_s, best


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[16, 64])
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--controller", default="hierarchical")
    ap.add_argument("--speed-kmh", type=float, default=4.09)
    ap.add_argument("--terrains", nargs="+", default=["flat"], help="terrain names or files")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--no-bare", action="store_true", help="skip the bare mjx.step reference")
    ap.add_argument("--randomize", nargs="+", default=["none"], metavar="NAME|FILE",
                    help="randomizations to measure the closed loop under (none: the ideal robot)")
    ap.add_argument("--devices", type=int, default=0,
                    help="split the closed loop's worlds over this many local devices (0: plain jit on one)")
    args = ap.parse_args()
    if not 0 <= args.devices <= jax.local_device_count():
        ap.error(f"--devices: between 0 and {jax.local_device_count()}")
    mesh = sharding.local_mesh(jax.local_devices()[:args.devices]) if args.devices else None

    device = jax.devices()[0]
    print(f"device: {device.platform} {device.device_kind} (closed loop on {max(args.devices, 1)}); "
          f"jax {jax.__version__}; {platform.machine()}")
    rows = []
    presets = list(dict.fromkeys(["none", *args.randomize]))
    ideal: dict = {}
    for terrain_name, batch, preset in [(t, b, r) for t in args.terrains for b in args.batches for r in presets]:
        cfg = config_lib.build(
            {},
            {
                "run.terrain": terrain_name,
                "run.batch": batch,
                "run.seconds": args.seconds,
                "run.controller": args.controller,
                "gait.speed_kmh": args.speed_kmh,
                "randomize": preset,
            },
        )
        fn, fargs, _, axes = runner.prepare_sharded(cfg, mesh=mesh)
        if mesh is not None:
            fargs = sharding.place(fargs, axes, mesh)
        spec = runner.terrain_spec(cfg.run.terrain)
        mj_model = runner.terrain_model(runner.terrain_spec(cfg.run.terrain))
        n_control = int(fargs[1].time_s.shape[0])
        n_phys = n_control * engine.substeps_for(mj_model, cfg.gait.control_dt_s)
        c_s, run_s = timed(fn, fargs, args.repeats)
        loop_sps = batch * n_phys / run_s
        row = {"terrain": terrain_name, "batch": batch, "randomize": preset, "physics_steps": n_phys,
               "closed_loop_compile_s": c_s, "closed_loop_steps_per_s": loop_sps}
        if preset == "none":
            ideal[(terrain_name, batch)] = loop_sps
        else:
            row["relative_to_none"] = loop_sps / ideal[(terrain_name, batch)]
        if not args.no_bare and preset == "none":
            qpos = fargs[3].qpos
            from mujoco import mjx

            from bhr6p_jax import terrain

            _, in_axes, _ = terrain.sample_worlds(spec, mj_model, mjx.put_model(mj_model), runner.terrain_key(0), 1)
            bare = bare_step_fn(mj_model, n_phys, in_axes)
            bc_s, brun_s = timed(bare, (fargs[0], qpos), args.repeats)
            row.update(bare_compile_s=bc_s, bare_steps_per_s=batch * n_phys / brun_s)
            row["ratio"] = loop_sps / row["bare_steps_per_s"]
        rows.append(row)
        line = (f"{terrain_name:8s} batch {batch:6d} randomize {preset:10s}: closed loop {loop_sps:12,.0f} steps/s "
                f"(compile {c_s:5.1f} s)")
        if "relative_to_none" in row:
            line += f" | {row['relative_to_none']:.3f} of none's"
        if "ratio" in row:
            line += f" | bare mjx.step {row['bare_steps_per_s']:12,.0f} steps/s (compile {row['bare_compile_s']:5.1f} s) | ratio {row['ratio']:.2f}"
        print(line, flush=True)
    print(json.dumps({"device": f"{device.platform} {device.device_kind}", "devices": max(args.devices, 1),
                      "controller": args.controller, "rows": rows}))


if __name__ == "__main__":
    main()
