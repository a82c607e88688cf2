"""Device memory of a compiled closed-loop rollout against its batch, and the largest batch that fits.

For each batch: XLA's memory analysis of the compiled program (arguments, outputs, temporaries),
the bytes per world, and, with ``--run``, the wall time of running the largest batch asked for.
The bytes per world and the fixed bytes come from a straight line through the two largest
batches; ``--verify-seconds S`` then compiles the largest batch that line says fits the share
``--fraction`` of the device (default: the rollout's own budget, ``sharding.MEMORY_FRACTION``)
and runs it for ``S`` seconds: a world's memory does not grow with the horizon, since the scan
carries one state per world.  The limit is the allocator's on a GPU; a CPU reports none, so
there ``--limit-bytes`` gives the memory to plan against.  (Above its memory budget ``bhr6p rollout``
splits a batch into chunks by itself; ``$BHR6P_MEMORY_BUDGET_BYTES`` lowers the budget to see it.)

    python benchmarks/memory_probe.py --batches 16384 65536 --seconds 10 --run --verify-seconds 1
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import jax

from bhr6p_jax import runtime

# Before the imports below: importing the controllers starts JAX's backends, and XLA reads
# XLA_FLAGS (the CPU scheduler flag) only when they start.
runtime.configure_process()

from bhr6p_jax import config as config_lib  # noqa: E402
from bhr6p_jax.sim import runner, sharding  # noqa: E402


def main():
    try:
        _main()
    except config_lib.ConfigError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


def _main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[16, 64])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--terrain", default="flat")
    ap.add_argument("--run", action="store_true", help="run the largest batch once")
    ap.add_argument("--verify-seconds", type=float, default=0.0,
                    help="compile and run the estimated largest batch for this many seconds")
    ap.add_argument("--fraction", type=float, default=sharding.MEMORY_FRACTION,
                    help="share of the device's memory to fill (default: the rollout's own budget)")
    ap.add_argument("--limit-bytes", type=float,
                    help="memory to plan against (default: the device allocator's limit; a CPU reports none)")
    ap.add_argument("--lock", help="hold this file lock while running on the device (beside other benchmarks)")
    args = ap.parse_args()
    if args.limit_bytes is not None and not 0 < args.limit_bytes < float("inf"):
        raise config_lib.ConfigError(f"--limit-bytes must be a positive number, got {args.limit_bytes}")
    if not 0 < args.fraction <= 1:
        raise config_lib.ConfigError(f"--fraction must lie in (0, 1], got {args.fraction}")
    dev = jax.devices()[0]
    stats = {}
    try:
        stats = dev.memory_stats() or {}
    except Exception:  # noqa: BLE001 - CPU reports none
        pass
    limit = int(args.limit_bytes) if args.limit_bytes is not None else stats.get("bytes_limit")
    print(json.dumps({"device": f"{dev.platform} {dev.device_kind}", "bytes_limit": limit,
                      "limit_from": "--limit-bytes" if args.limit_bytes is not None else "device"}), flush=True)
    if args.verify_seconds > 0 and not limit:
        raise config_lib.ConfigError(f"--verify-seconds needs a memory limit and {dev.platform} reports none: "
                                     "give --limit-bytes")
    rows = []
    for batch in args.batches:
        cfg = config_lib.build({}, {"run.batch": batch, "run.seconds": args.seconds, "run.terrain": args.terrain,
                                    "gait.speed_kmh": 4.09})
        fn, fargs, _ = runner.prepare(cfg, info=False)
        t0 = time.perf_counter()
        compiled = fn.lower(*fargs).compile()
        row = {"batch": batch, "seconds": args.seconds, "compile_s": time.perf_counter() - t0}
        ma = compiled.memory_analysis()
        if ma is not None:
            total = ma.argument_size_in_bytes + ma.output_size_in_bytes + ma.temp_size_in_bytes
            row.update(argument_bytes=ma.argument_size_in_bytes, output_bytes=ma.output_size_in_bytes,
                       temp_bytes=ma.temp_size_in_bytes, total_bytes=total, bytes_per_world=total / batch)
            if limit:
                row["largest_batch_estimate"] = int(args.fraction * limit / (total / batch))
        rows.append(row)
        print(json.dumps(row), flush=True)  # before running: an allocation that fails keeps this
        if args.run and batch == max(args.batches):
            print(json.dumps({"batch": batch, **_run(compiled, fargs, dev, args.lock)}), flush=True)
        del compiled, fargs
    fit = [r for r in rows if "total_bytes" in r]
    if len(fit) >= 2 and limit:
        a, b = sorted(fit, key=lambda r: r["batch"])[-2:]
        per_world = (b["total_bytes"] - a["total_bytes"]) / (b["batch"] - a["batch"])
        fixed = b["total_bytes"] - per_world * b["batch"]
        largest = int((args.fraction * limit - fixed) / per_world) // 1024 * 1024
        if largest > config_lib.MAX_BATCH:
            print(f"note: {largest} worlds fit; verifying the configuration's bound of "
                  f"{config_lib.MAX_BATCH} instead", file=sys.stderr)
            largest = config_lib.MAX_BATCH
        est = {"per_world_bytes": per_world, "fixed_bytes": fixed, "fraction": args.fraction,
               "largest_batch": largest}
        print(json.dumps(est), flush=True)
        if args.verify_seconds > 0 and largest > 0:
            cfg = config_lib.build({}, {"run.batch": largest, "run.seconds": args.verify_seconds,
                                        "run.terrain": args.terrain, "gait.speed_kmh": 4.09})
            fn, fargs, _ = runner.prepare(cfg, info=False)
            t0 = time.perf_counter()
            compiled = fn.lower(*fargs).compile()
            row = {"verify_batch": largest, "seconds": args.verify_seconds, "compile_s": time.perf_counter() - t0,
                   "total_bytes": sharding.program_bytes(compiled)}
            print(json.dumps(row), flush=True)
            print(json.dumps({"verify_batch": largest, **_run(compiled, fargs, dev, args.lock)}), flush=True)
            del compiled, fargs


class _locked:
    def __init__(self, path):
        self.path, self.f = path, None

    def __enter__(self):
        if self.path:
            import fcntl

            self.f = open(self.path, "w")
            fcntl.flock(self.f, fcntl.LOCK_EX)

    def __exit__(self, *exc):
        if self.f is not None:
            self.f.close()


def _run(compiled, fargs, dev, lock) -> dict:
    with _locked(lock):
        t0 = time.perf_counter()
        try:
            out = compiled(*fargs)
            jax.block_until_ready(out)
        except jax.errors.JaxRuntimeError as err:  # out of device memory: said in one line, measured rows kept
            return {"run_error": str(err).strip().splitlines()[0]}
        row = {"run_s": time.perf_counter() - t0, "fallen": int(out.metrics.fallen.sum())}
        try:
            row["peak_bytes_in_use"] = (dev.memory_stats() or {}).get("peak_bytes_in_use")
        except Exception:  # noqa: BLE001
            pass
    return row


if __name__ == "__main__":
    sys.exit(main())
