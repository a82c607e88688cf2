"""Where the closed loop's time goes: one setting changed at a time, timed, and checked for accuracy.

Each variant changes one thing of the shipped rollout (solver iterations, line search, Jacobian
layout, matmul precision, loop unroll, sensors per substep, physics timestep) or removes one
cost to weigh it (contacts, the controller hierarchy).  Every variant runs the same worlds;
its per-world metrics are compared with a converged-solver reference and with the shipped
settings, so a speed-up is reported beside what it does to the simulation.  The speed-up is
the shipped run's wall time over the variant's for the same worlds and simulated time (physics
steps per second alone would mislead where the timestep changes).

The variants compile in parallel processes (compiling is CPU work) and are then timed one at a
time, each alone on the device (a file lock), so the timings do not share the accelerator.
With ``--trace DIR`` the shipped variant's run is also recorded by ``jax.profiler`` and the
kernels that took the most device time are listed (from its Perfetto trace).

    python benchmarks/profile_costs.py --batch 8192 --seconds 2 --trace TRACE_DIR
    python benchmarks/profile_costs.py --batch 4 --seconds 0.2 --variants shipped reference scan_unroll_2
"""
from __future__ import annotations

import argparse
import dataclasses
import fcntl
import glob
import gzip
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bhr6p_jax import runtime

# Before anything starts JAX's backends, in this process and in each worker (this same script):
# XLA reads XLA_FLAGS (the CPU scheduler flag) only when they start.
runtime.configure_process()


@dataclasses.dataclass(frozen=True)
class Variant:
    what: str
    opt: tuple = ()  # (field, value) on mj_model.opt
    engine: tuple = ()  # (field, value) of EngineConfig
    precision: str | None = None  # jax_default_matmul_precision
    controller: str = "hierarchical"
    probe: bool = False  # removes a cost to weigh it; behaviour changes, not a candidate


VARIANTS = {
    "shipped": Variant("the shipped settings (Newton, 2 iterations, 4 line-search steps, 2 ms)"),
    "reference": Variant("converged solver (20 iterations, 20 line-search steps), full-precision matmuls",
                         opt=(("iterations", 20), ("ls_iterations", 20)), precision="highest"),
    "solver_iterations_1": Variant("1 solver iteration", opt=(("iterations", 1),)),
    "solver_iterations_4": Variant("4 solver iterations", opt=(("iterations", 4),)),
    "ls_iterations_2": Variant("2 line-search steps", opt=(("ls_iterations", 2),)),
    "jacobian_sparse": Variant("sparse Jacobian and mass matrix", opt=(("jacobian", "sparse"),)),
    "precision_highest": Variant("float32 matmuls at full precision", precision="highest"),
    "scan_unroll_2": Variant("2 control steps per loop iteration", engine=(("scan_unroll", 2),)),
    "sensors_last_substep": Variant("sensors in the last physics substep only",
                                    engine=(("sensors_every_substep", False),)),
    "timestep_4ms": Variant("physics timestep 4 ms (one substep per control period)", opt=(("timestep", 0.004),)),
    "no_contacts": Variant("contacts disabled (weighs collision and constraints)", opt=(("disable", "contact"),),
                           probe=True),
    "position_controller": Variant("plain position control, no hierarchy (weighs the controllers)",
                                   controller="position", probe=True),
}
COMPARED = ("impact_peak_n", "distance_m", "zmp_rms_m", "force_rms_n")


def _apply_opt(mj_model, opt):
    import mujoco

    for name, value in opt:
        if name == "jacobian":
            mj_model.opt.jacobian = {"sparse": mujoco.mjtJacobian.mjJAC_SPARSE,
                                     "dense": mujoco.mjtJacobian.mjJAC_DENSE}[value]
        elif name == "disable":
            mj_model.opt.disableflags |= {"contact": mujoco.mjtDisableBit.mjDSBL_CONTACT}[value]
        else:
            setattr(mj_model.opt, name, value)


def _hlo_counts(text: str) -> dict:
    """Kernel-shaped instructions of the optimized program (all computations, loop bodies included)."""
    return {
        "fusions": len(re.findall(r"=\s*\S+\s+fusion\(", text)),
        "custom_calls": len(re.findall(r"custom-call\(", text)),
        "while_loops": len(re.findall(r"\swhile\(", text)),
        "instructions": sum(1 for line in text.splitlines() if " = " in line),
    }


def worker(args):
    """Compile one variant, wait for the others, run it alone on the device, write its row."""
    name = args.worker
    v = VARIANTS[name]
    import jax

    if v.precision:
        jax.config.update("jax_default_matmul_precision", v.precision)
    from bhr6p_jax import config as config_lib
    from bhr6p_jax.sim import engine, runner

    work = Path(args.work)
    spec = runner.terrain_spec(args.terrain)
    mj_model = runner.terrain_model(spec)  # the cached model every rollout of this process uses
    _apply_opt(mj_model, v.opt)
    over = {"run.batch": args.batch, "run.seconds": args.seconds, "run.terrain": args.terrain,
            "run.controller": v.controller, "gait.speed_kmh": 4.09, "run.seed": 0}
    over.update({f"engine.{k}": val for k, val in v.engine})
    cfg = config_lib.build({}, over)
    fn, fargs, _ = runner.prepare(cfg, info=False)
    t0 = time.perf_counter()
    compiled = fn.lower(*fargs).compile()
    row = {"variant": name, "what": v.what, "probe": v.probe, "compile_s": time.perf_counter() - t0}
    try:
        ca = compiled.cost_analysis()
        ca = ca[0] if isinstance(ca, list) else ca
        row["flops"] = float(ca.get("flops", float("nan")))
        row["bytes_accessed"] = float(ca.get("bytes accessed", float("nan")))
    except Exception as err:  # noqa: BLE001 - not every backend reports costs
        row["cost_analysis"] = f"unavailable: {type(err).__name__}"
    ma = compiled.memory_analysis()
    if ma is not None:
        row["temp_bytes"] = int(ma.temp_size_in_bytes)
    row.update(_hlo_counts(compiled.as_text()))
    n_phys = int(fargs[1].time_s.shape[0]) * engine.substeps_for(mj_model, cfg.gait.control_dt_s)
    row["physics_steps"] = n_phys
    row["sim_seconds"] = args.seconds

    (work / f"{name}.ready").write_text("1")
    deadline = time.time() + args.barrier_s
    while time.time() < deadline and len(glob.glob(str(work / "*.ready"))) < args.n_workers:
        time.sleep(1.0)
    with open(args.lock or work / "device.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        out = jax.block_until_ready(compiled(*fargs))  # warm-up
        best = float("inf")
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            out = jax.block_until_ready(compiled(*fargs))
            best = min(best, time.perf_counter() - t0)
        if args.trace and name == "shipped":
            try:
                with jax.profiler.trace(args.trace, create_perfetto_trace=True):
                    jax.block_until_ready(compiled(*fargs))
                row["trace"] = args.trace
            except Exception as err:  # noqa: BLE001 - profiling is optional
                row["trace_error"] = f"{type(err).__name__}: {err}"[:300]
        fcntl.flock(lock, fcntl.LOCK_UN)
    row["run_s"] = best
    row["steps_per_s"] = args.batch * n_phys / best
    met = {k: np.asarray(val) for k, val in out.metrics._asdict().items()}
    np.savez(work / f"{name}.npz", **met)
    (work / f"{name}.json").write_text(json.dumps(row))


def accuracy(met: dict, ref: dict) -> dict:
    """Per-world differences of ``met`` from ``ref`` (same worlds)."""
    out = {"falls": int(met["fallen"].sum()), "fall_disagreements": int((met["fallen"] != ref["fallen"]).sum())}
    both = ~(met["fallen"] | ref["fallen"] | met["diverged"] | ref["diverged"])
    for k in COMPARED:
        d = np.abs(met[k].astype(np.float64) - ref[k].astype(np.float64))[both]
        out[f"{k}_mean_abs_diff"] = float(d.mean()) if d.size else float("nan")
        out[f"{k}_p95_abs_diff"] = float(np.percentile(d, 95)) if d.size else float("nan")
    return out


def top_kernels(trace_dir: str, n: int = 15) -> dict:
    """Device time per kernel name from the Perfetto trace ``jax.profiler`` wrote."""
    files = sorted(glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"), recursive=True))
    if not files:
        return {"error": "no perfetto_trace.json.gz written"}
    with gzip.open(files[-1], "rt") as f:
        data = json.load(f)
    events = data["traceEvents"] if isinstance(data, dict) else data
    pname = {e["pid"]: e.get("args", {}).get("name", "") for e in events
             if e.get("ph") == "M" and e.get("name") == "process_name"}
    dev_pids = {p for p, nm in pname.items() if "GPU" in nm or "gpu" in nm or "TPU" in nm}
    per, count, t_lo, t_hi = {}, {}, float("inf"), 0.0
    for e in events:
        if e.get("ph") != "X" or e.get("pid") not in dev_pids:
            continue
        key = re.sub(r"\.\d+$", "", e.get("name", "?"))
        per[key] = per.get(key, 0.0) + float(e.get("dur", 0.0))
        count[key] = count.get(key, 0) + 1
        t_lo, t_hi = min(t_lo, float(e["ts"])), max(t_hi, float(e["ts"]) + float(e.get("dur", 0.0)))
    if not per:
        return {"error": f"no device events (processes: {sorted(set(pname.values()))[:8]})"}
    busy = sum(per.values())
    top = sorted(per, key=per.get, reverse=True)[:n]
    return {"device_busy_us": busy, "span_us": t_hi - t_lo, "kernels": sum(count.values()),
            "distinct": len(per),
            "top": [{"name": k[:90], "share": per[k] / busy, "calls": count[k], "us": per[k]} for k in top]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--seconds", type=float, default=0.2)
    ap.add_argument("--terrain", default="flat")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--parallel", type=int, default=0, help="compiling processes at once (0: all)")
    ap.add_argument("--trace", help="record the shipped variant's run with jax.profiler here")
    ap.add_argument("--barrier-s", type=float, default=900.0, help="longest wait for the other compiles")
    ap.add_argument("--out", help="also write the JSON summary here")
    ap.add_argument("--work-dir", help="keep each variant's row and metrics here (default: a temporary folder)")
    ap.add_argument("--lock", help="the device's file lock (shared with other benchmarks running beside)")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--work", help=argparse.SUPPRESS)
    ap.add_argument("--n-workers", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return worker(args)

    names = list(dict.fromkeys(["shipped", "reference", *args.variants]))
    work = Path(args.work_dir) if args.work_dir else Path(tempfile.mkdtemp(prefix="profile_costs_"))
    work.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, XLA_PYTHON_CLIENT_PREALLOCATE="false")
    par = args.parallel or len(names)
    base = [sys.executable, os.path.abspath(__file__), "--batch", str(args.batch), "--seconds", str(args.seconds),
            "--terrain", args.terrain, "--repeats", str(args.repeats), "--work", str(work),
            "--barrier-s", str(args.barrier_s)]
    if args.trace:
        base += ["--trace", args.trace]
    if args.lock:
        base += ["--lock", args.lock]
    t0 = time.perf_counter()
    running, failed = [], {}
    queue = list(names)
    while queue or running:
        while queue and len(running) < par:
            nm = queue.pop(0)
            log = open(work / f"{nm}.log", "w")
            # A worker waits for the ones running beside it, not for ones still queued.
            n_wait = min(par, len(names))
            running.append((nm, subprocess.Popen(base + ["--worker", nm, "--n-workers", str(n_wait)],
                                                 stdout=log, stderr=subprocess.STDOUT, env=env), log))
        for item in list(running):
            nm, p, log = item
            if p.poll() is not None:
                log.close()
                running.remove(item)
                if p.returncode:
                    tail = (work / f"{nm}.log").read_text().strip().splitlines()[-3:]
                    failed[nm] = " | ".join(tail)[-400:]
                print(f"{nm}: {'failed' if p.returncode else 'done'} at {time.perf_counter() - t0:.0f} s", flush=True)
        time.sleep(0.5)

    rows, mets = {}, {}
    for nm in names:
        if (work / f"{nm}.json").is_file():
            rows[nm] = json.loads((work / f"{nm}.json").read_text())
            mets[nm] = dict(np.load(work / f"{nm}.npz"))
    import jax

    dev = jax.devices()[0]
    summary = {"device": f"{dev.platform} {dev.device_kind}", "batch": args.batch, "seconds": args.seconds,
               "terrain": args.terrain, "wall_s": time.perf_counter() - t0, "failed": failed, "variants": []}
    ship = rows.get("shipped")
    ref = rows.get("reference")
    print(f"\n{summary['device']}: batch {args.batch} x {args.seconds:g} s, {args.terrain}")
    print(f"{'variant':22s} {'M steps/s':>10s} {'speed-up':>10s} {'compile s':>9s} {'falls':>6s} "
          f"{'|d impact| N':>12s} {'|d dist| mm':>11s}  (differences: mean over worlds, from the reference)")
    for nm in names:
        if nm not in rows:
            print(f"{nm:22s} failed: {failed.get(nm, '?')}")
            continue
        r = rows[nm]
        if ref is not None:
            r["vs_reference"] = accuracy(mets[nm], mets["reference"])
        if ship is not None:
            r["vs_shipped"] = accuracy(mets[nm], mets["shipped"])
            # The same worlds over the same simulated time: wall time is the measure (physics
            # steps differ where the timestep does).
            r["speedup_vs_shipped"] = ship["run_s"] / r["run_s"]
        a = r.get("vs_reference", {})
        print(f"{nm:22s} {r['steps_per_s'] / 1e6:10.3f} {r.get('speedup_vs_shipped', float('nan')):10.3f} "
              f"{r['compile_s']:9.1f} {a.get('falls', -1):6d} {a.get('impact_peak_n_mean_abs_diff', float('nan')):12.3f} "
              f"{1e3 * a.get('distance_m_mean_abs_diff', float('nan')):11.2f}  {r['what']}{' [probe]' if r['probe'] else ''}")
    summary["variants"] = [rows[nm] for nm in names if nm in rows]
    if args.trace:
        try:
            summary["kernels"] = top_kernels(args.trace)
        except Exception as err:  # noqa: BLE001
            summary["kernels"] = {"error": f"{type(err).__name__}: {err}"[:300]}
        k = summary["kernels"]
        if "top" in k:
            print(f"\nshipped, one run traced: {k['kernels']} kernels ({k['distinct']} distinct), device busy "
                  f"{k['device_busy_us'] / 1e6:.3f} s of a {k['span_us'] / 1e6:.3f} s span")
            for t in k["top"]:
                print(f"  {100 * t['share']:5.1f} %  {t['calls']:8d} calls  {t['name']}")
        else:
            print(f"\ntrace: {k.get('error')}")
    text = json.dumps(summary, default=float)
    if args.out:
        Path(args.out).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
