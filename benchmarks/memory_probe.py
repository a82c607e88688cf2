"""Device memory of a compiled closed-loop rollout against its batch, and the largest batch that fits.

For each batch: XLA's memory analysis of the compiled program (arguments, outputs, temporaries),
the bytes per world, and, with ``--run``, the wall time of running the largest batch asked for.

    python benchmarks/memory_probe.py --batches 16384 65536 --seconds 10 --run
"""
from __future__ import annotations

import argparse
import json
import time

import jax

import bhr6p_jax  # noqa: F401
from bhr6p_jax import config as config_lib
from bhr6p_jax.sim import runner


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[16, 64])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--terrain", default="flat")
    ap.add_argument("--run", action="store_true", help="run the largest batch once")
    args = ap.parse_args()
    dev = jax.devices()[0]
    stats = {}
    try:
        stats = dev.memory_stats() or {}
    except Exception:  # noqa: BLE001 - CPU reports none
        pass
    limit = stats.get("bytes_limit")
    print(json.dumps({"device": f"{dev.platform} {dev.device_kind}", "bytes_limit": limit}), flush=True)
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
                row["largest_batch_estimate"] = int(0.9 * limit / (total / batch))
        if args.run and batch == max(args.batches):
            t0 = time.perf_counter()
            out = compiled(*fargs)
            jax.block_until_ready(out)
            row["run_s"] = time.perf_counter() - t0
            row["fallen"] = int(out.metrics.fallen.sum())
            try:
                row["peak_bytes_in_use"] = (dev.memory_stats() or {}).get("peak_bytes_in_use")
            except Exception:  # noqa: BLE001
                pass
        rows.append(row)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
