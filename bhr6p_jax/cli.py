"""``bhr6p``: the command line.  The only module that parses arguments or reads files.

Exit codes: 0 success, 2 bad input (one ``error:`` line on stderr), 1 failure.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit code 2
        sys.stderr.write(f"error: {message}\n")
        raise SystemExit(2)


def _add_randomize(p):
    p.add_argument("--randomize", metavar="NAME|FILE",
                   help="randomized robots, sensors and pushes: a preset of configs/randomize (realistic, push, "
                   "none) or a .yaml file; overrides the file's randomize")


def _add_rollout(sub):
    p = sub.add_parser("rollout", help="simulate a batch of worlds and summarize their metrics")
    p.add_argument("--config", type=Path, help="YAML config (sections run, gait, engine, controller)")
    p.add_argument("--terrain", help="terrain name (flat)")
    p.add_argument("--batch", type=int, help="number of worlds")
    p.add_argument("--seconds", type=float, help="simulated seconds per world")
    p.add_argument("--seed", type=int, help="seed of the per-world keys")
    p.add_argument("--speed-kmh", type=float, help="walking speed of the plan (default 4.09, the paper's)")
    p.add_argument("--controller",
                   help="hierarchical (default) | paper (the hierarchy without the stabilizer and heading hold) "
                   "| spring_damper | position")
    _add_randomize(p)
    p.add_argument("--trace-every", type=int, default=None, help="control steps per trace sample (with --out)")
    p.add_argument("--out", type=Path, help="folder for metrics.json, summary.json, traces.npz, config.yaml")
    p.add_argument("--overwrite", action="store_true", help="replace an OUT that holds a rollout")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def _add_reproduce(sub):
    p = sub.add_parser("reproduce", help="rerun the paper's experiments and print ours next to the paper's")
    p.add_argument("experiment", choices=("fig9", "fig10", "fig12", "table2", "all"))
    p.add_argument("--batch", type=int, default=8, help="worlds per controller and experiment")
    p.add_argument("--seconds", type=float, help="seconds of the table2 walk (default 10)")
    p.add_argument("--config", type=Path, help="YAML config with the parameters to evaluate")
    _add_randomize(p)
    p.add_argument("--out", type=Path, default=Path("results/reproduce"), help="folder for PNGs and results.json")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true")


def _add_params(sub):
    p = sub.add_parser("params", help="list the tunable controller parameters with defaults and bounds")
    p.add_argument("--json", action="store_true")


def _add_sweep(sub):
    p = sub.add_parser("sweep", help="evaluate many controller parameter sets on the same terrain worlds")
    p.add_argument("file", type=Path, help="sweep YAML (parameters, method, candidates, worlds, ...)")
    p.add_argument("--out", type=Path, help="results folder (overrides the file's out)")
    p.add_argument("--resume", action="store_true", help="skip the candidates already in OUT/results.csv")
    _add_randomize(p)
    p.add_argument("--overwrite", action="store_true", help="start over in an OUT that holds results")
    p.add_argument("--dry-run", action="store_true", help="print the sweep's shape and exit, without compiling")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    p.add_argument("--distributed", action="store_true",
                   help="share the chunks among processes joined by jax.distributed; process 0 writes OUT")
    p.add_argument("--coordinator", metavar="HOST:PORT", help="process 0's address (or JAX_COORDINATOR_ADDRESS)")
    p.add_argument("--num-processes", type=int, metavar="N", help="processes in all (or JAX_NUM_PROCESSES)")
    p.add_argument("--process-id", type=int, metavar="I", help="this process, 0..N-1 (or JAX_PROCESS_ID)")
    p.add_argument("--init-timeout-s", type=float, metavar="S",
                   help="seconds to wait for every process to join (default 300)")
    # Seconds to wait after each chunk: lets tests interrupt a sweep between chunks.
    p.add_argument("--chunk-delay-s", type=float, default=0.0, help=argparse.SUPPRESS)


def _add_tune(sub):
    p = sub.add_parser("tune", help="tune controller parameters by gradient descent through the simulation")
    p.add_argument("file", type=Path, help="tuning YAML (parameters, train, heldout, gradient, optimizer, loss, ...)")
    p.add_argument("--out", type=Path, help="results folder (overrides the file's out)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.json")
    _add_randomize(p)
    p.add_argument("--overwrite", action="store_true", help="start over in an OUT that holds a run")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def _add_report(sub):
    p = sub.add_parser("report", help="one HTML report (figures embedded) of a rollout, sweep, tune or reproduce folder")
    p.add_argument("results", type=Path, help="results folder (of bhr6p rollout --out, sweep, reproduce, or a tuning)")
    p.add_argument("--out", type=Path, help="HTML file (default RESULTS/report.html); PNGs and report.json beside it")
    p.add_argument("--envelope-levels", type=int, help="difficulty levels per axis and search round (default 4)")
    p.add_argument("--envelope-worlds", type=int, help="worlds per difficulty level and round (default 1)")
    p.add_argument("--envelope-rounds", type=int, help="rounds of the search for the envelope's edge (default 2)")
    p.add_argument("--envelope-seconds", type=float, help="simulated seconds per envelope world (default 8)")
    p.add_argument("--no-envelope", action="store_true", help="skip the robustness envelope (no simulation)")
    p.add_argument("--randomize", metavar="NAME|FILE", action="append", default=[],
                   help="add the envelope's lines under this randomization (a preset of configs/randomize or a "
                   ".yaml file; repeatable); a folder's own randomization is always added")
    p.add_argument("--no-snapshots", action="store_true", help="skip the rendered snapshots")
    p.add_argument("--json", action="store_true", help="print the report's JSON summary on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def _add_render(sub):
    p = sub.add_parser("render", help="a video of one world of a rollout folder, rendered offscreen")
    p.add_argument("results", type=Path, help="rollout folder (bhr6p rollout --out), with traces.npz")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--world", type=int, help="the world to show (default: the worst)")
    which.add_argument("--worst", action="store_true", help="the worst world: the first fall, else the largest impact")
    p.add_argument("--out", type=Path, help="walk.gif (default RESULTS/walk.gif) or walk.mp4 (needs imageio)")
    p.add_argument("--fps", type=float, default=None, help="frames per second (default 25; at most the trace rate, and 50 for a GIF)")
    p.add_argument("--width", type=int, default=None, help="pixels (default 480)")
    p.add_argument("--height", type=int, default=None, help="pixels (default 360)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def build_parser():
    parser = _Parser(prog="bhr6p", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_rollout(sub)
    _add_reproduce(sub)
    _add_params(sub)
    _add_sweep(sub)
    _add_tune(sub)
    _add_report(sub)
    _add_render(sub)
    return parser


def _overrides(args) -> dict:
    out = {}
    for attr, key in (
        ("terrain", "run.terrain"),
        ("batch", "run.batch"),
        ("seconds", "run.seconds"),
        ("seed", "run.seed"),
        ("controller", "run.controller"),
        ("speed_kmh", "gait.speed_kmh"),
        ("trace_every", "engine.trace_every"),
        ("randomize", "randomize"),
    ):
        value = getattr(args, attr, None)
        if value is not None:
            out[key] = value
    return out


def _load_config(path: Path | None) -> dict:
    """A config file's data, a terrain file it names taken from the file's folder."""
    from bhr6p_jax import config as config_lib
    from bhr6p_jax import terrain

    if path is None:
        return {}
    data = config_lib.load_yaml(path)
    run = data.get("run")
    if isinstance(run, dict) and isinstance(run.get("terrain"), str):
        data["run"] = {**run, "terrain": terrain.resolve(run["terrain"], path.parent)}
    if isinstance(data.get("randomize"), str):  # a file it names, from the file's folder too
        data["randomize"] = terrain.resolve(data["randomize"], path.parent)
    return data


def _cmd_rollout(args) -> int:
    from bhr6p_jax import config as config_lib
    from bhr6p_jax.errors import ConfigError
    from bhr6p_jax.sim import runner

    if args.overwrite and args.out is None:
        raise ConfigError("--overwrite: only with --out")
    cfg = config_lib.build(_load_config(args.config), _overrides(args))
    # Everything that can be refused is, before the minutes of compiling.
    runner.terrain_spec(cfg.run.terrain)
    if args.out is not None:
        runner.check_out(args.out, args.overwrite)
    if args.out is not None and cfg.engine.trace_every == 0 and args.trace_every is None:
        cfg = runner.with_trace_every(cfg, runner.DEFAULT_TRACE_EVERY)
    result = runner.run(cfg, show_progress=not args.quiet)
    summary = runner.summarize(result)
    if args.out is not None:
        runner.save(result, summary, cfg, args.out)
    if args.json:
        print(json.dumps(summary))
    else:
        print(runner.format_summary(summary))
    return 0


def _cmd_reproduce(args) -> int:
    from bhr6p_jax import config as config_lib
    from bhr6p_jax._io import atomic_write, check_folder
    from bhr6p_jax.experiments import reproduce
    from bhr6p_jax.report import figures

    overrides = {"run.batch": args.batch}
    if args.seconds is not None:
        overrides["run.seconds"] = args.seconds
    if args.randomize is not None:
        overrides["randomize"] = args.randomize
    base = config_lib.build(_load_config(args.config), overrides)
    check_folder(args.out, "--out")
    results = reproduce.run(args.experiment, base, base.run.batch, args.out, show_progress=not args.quiet)
    figures.save_all(results, args.out)
    table = {
        name: {k: v[k] for k in ("paper", "ours", "paper_controller", "baseline", "unit", "reached", "values")}
        for name, v in results.items()
    }
    atomic_write(args.out / "results.json", json.dumps(table, indent=2, default=float).encode())
    if args.json:
        print(json.dumps(table, default=float))
    else:
        if base.randomize is not None and base.randomize.on:
            print(f"randomized robots: {base.randomize.name} (every experiment's worlds, each controller's)")
        print(reproduce.format_table(results))
        print(f"plots and results.json in {args.out}")
    return 0


def _cmd_params(args) -> int:
    from bhr6p_jax.control import registry

    rows = registry.describe()
    if args.json:
        print(json.dumps(rows))
        return 0
    width = max(len(r["name"]) for r in rows)
    print(f"{'name':<{width}}  {'default':>24}  {'low':>10}  {'high':>10}  scale")
    for r in rows:
        default = ", ".join(f"{v:.4g}" for v in r["default"]) if isinstance(r["default"], list) else f"{r['default']:.4g}"
        print(f"{r['name']:<{width}}  {default:>24}  {r['low']:>10.4g}  {r['high']:>10.4g}  {r['scale']}")
    return 0


def _cmd_sweep(args) -> int:
    from bhr6p_jax import tune
    from bhr6p_jax._io import check_folder, jsonable
    from bhr6p_jax.errors import ConfigError
    from bhr6p_jax.tune import distributed

    if args.resume and args.overwrite:
        raise ConfigError("--resume and --overwrite exclude each other")
    if args.chunk_delay_s < 0.0:
        raise ConfigError("--chunk-delay-s: expected a number >= 0")
    cluster = None
    launch_flags = {"--coordinator": args.coordinator, "--num-processes": args.num_processes,
                    "--process-id": args.process_id, "--init-timeout-s": args.init_timeout_s}
    if not args.distributed:
        given = next((k for k, v in launch_flags.items() if v is not None), None)
        if given is not None:
            raise ConfigError(f"{given}: only with --distributed")
    else:
        if args.dry_run:
            raise ConfigError("--dry-run: runs in one process, without --distributed")
        launch = distributed.resolve(args.coordinator, args.num_processes, args.process_id)
        timeout_s = distributed.INIT_TIMEOUT_S if args.init_timeout_s is None else args.init_timeout_s
        if not (math.isfinite(timeout_s) and timeout_s > 0.0):
            raise ConfigError("--init-timeout-s: expected a number > 0")
        try:
            distributed.initialize(launch, timeout_s)  # before anything else touches JAX
        except distributed.DistributedError as err:
            sys.stderr.write(f"error: {err}\n")
            return 1
        cluster = distributed.Processes()
    if args.dry_run:
        sweep = tune.load(args.file, out=args.out, randomize=args.randomize)
        check_folder(sweep.out, "--out" if args.out is not None else "out")
        d = tune.describe(sweep)
        print(json.dumps(d) if args.json else tune.format_description(d))
        return 0
    try:
        sweep = tune.load(args.file, out=args.out, randomize=args.randomize)
        if cluster is None or cluster.writer:
            check_folder(sweep.out, "--out" if args.out is not None else "out")
        result = tune.run(sweep, resume=args.resume, overwrite=args.overwrite, show_progress=not args.quiet,
                          chunk_delay_s=args.chunk_delay_s, cluster=cluster, resume_needs_results=True)
    except BaseException as err:
        if cluster is None:
            raise
        # Leave at once: jax.distributed's orderly shutdown waits for every peer, and a peer
        # blocked in a gather would keep this process for minutes.
        if isinstance(err, distributed.DistributedError):
            sys.stderr.write(f"error: {err}\n")
            code = 1
        else:
            code = _report_failure(err)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    if cluster is not None and not cluster.writer:
        return 0  # process 0 prints the table
    if args.json:
        best = result.best and {
            "candidate": result.best["candidate"],
            "parameters": result.best["parameters"],
            "metrics": jsonable(result.best["metrics"]),
            "config": str(result.best_config),
        }
        print(json.dumps({
            "candidates": result.candidates,
            "completed": result.completed,
            "table": str(result.table),
            "best": best,
            "wall_s": result.wall_s,
            "compile_s": result.compile_s,
        }))
    else:
        print(tune.format_top(result))
        if result.best_config is not None:
            print(f"best: {result.best_config} (bhr6p rollout --config {result.best_config})")
    return 0


def _cmd_tune(args) -> int:
    from bhr6p_jax._io import check_folder
    from bhr6p_jax.errors import ConfigError
    from bhr6p_jax.tune import gradient

    if args.resume and args.overwrite:
        raise ConfigError("--resume and --overwrite exclude each other")
    tune = gradient.load(args.file, out=args.out, randomize=args.randomize)
    check_folder(tune.out, "--out" if args.out is not None else "out")
    if args.resume and not (Path(tune.out) / gradient.CHECKPOINT).is_file():
        # A resume that silently started over would hide a mistyped folder and cost a whole run.
        raise ConfigError(f"--resume: {Path(tune.out) / gradient.CHECKPOINT} does not exist, so there "
                          f"is nothing to resume (drop --resume to start)")
    result = gradient.run(tune, resume=args.resume, overwrite=args.overwrite, show_progress=not args.quiet)
    if args.json:
        print(json.dumps(gradient.summary(result)))
    else:
        print(gradient.format_summary(result))
    return 0


def _cmd_report(args) -> int:
    import dataclasses
    import functools

    from bhr6p_jax._io import check_folder
    from bhr6p_jax.errors import ConfigError
    from bhr6p_jax.experiments import envelope
    from bhr6p_jax.report import make

    if args.out is not None:
        if args.out.is_dir():
            raise ConfigError(f"--out: {args.out} is a folder; expected a file name ending in .html")
        check_folder(args.out.parent, "--out")
    search = {k: getattr(args, f"envelope_{k}") for k in ("levels", "worlds", "rounds", "seconds")}
    search = dataclasses.replace(envelope.Options(), **{k: v for k, v in search.items() if v is not None})
    from bhr6p_jax.sim import randomize

    presets = tuple(randomize.load(r) for r in args.randomize)
    if presets and args.no_envelope:
        raise ConfigError("--randomize: adds lines to the envelope, which --no-envelope skips")
    search.validate()  # before the folder is read
    # The report runs no simulation: it calls this runner of experiments/ for the envelope and
    # draws what it returns.
    run_envelope = None if args.no_envelope else functools.partial(envelope.for_folder, options=search,
                                                                   presets=presets)
    opts = make.Options(run_envelope=run_envelope, snapshots=not args.no_snapshots)
    data = make.build(args.results, args.out, opts, show_progress=not args.quiet)
    if args.json:
        print(json.dumps(data))
    else:
        print(make.format_summary(data))
    return 0


def _cmd_render(args) -> int:
    import numpy as np

    from bhr6p_jax import progress
    from bhr6p_jax._io import check_folder
    from bhr6p_jax.report import analysis, folder as folder_lib, video

    kind = folder_lib.detect(args.results)
    if kind != "rollout":
        raise folder_lib.ReportError(f"{args.results}: a {kind} folder; render takes a rollout folder "
                                     "(bhr6p rollout --out DIR)")
    f = folder_lib.load(args.results)
    traces, metrics = f.files.get("traces"), f.files["metrics"]
    if traces is None:
        raise folder_lib.ReportError(f"{args.results}: no traces.npz to render (bhr6p rollout --out traces)")
    if f.config is None:
        raise folder_lib.ReportError(f"{args.results}: config.yaml is missing, so the terrain cannot be rebuilt")
    worlds = int(np.asarray(traces["time_s"]).shape[0])
    if args.world is not None and not 0 <= args.world < worlds:
        raise folder_lib.ReportError(f"--world: expected 0 to {worlds - 1} (the folder has {worlds} worlds)")
    world = args.world if args.world is not None else analysis.typical_and_worst(metrics)[1]
    out = args.out if args.out is not None else args.results / "walk.gif"
    fps = video.FPS if args.fps is None else args.fps
    width = video.WIDTH if args.width is None else args.width
    height = video.HEIGHT if args.height is None else args.height
    video.check_options(out, fps, width, height)
    check_folder(out.parent, "--out")
    time_s = np.asarray(traces["time_s"][world])
    trace_fps = (time_s.size - 1) / float(time_s[-1] - time_s[0]) if time_s.size > 1 else fps
    fps = min(fps, trace_fps, video.MAX_GIF_FPS if out.suffix.lower() == ".gif" else math.inf)
    with progress.phase(f"rendering world {world} ({width} x {height} at {fps:g} fps)", not args.quiet):
        frames, times, reason = video.render_world(f.config, traces, metrics, world, fps, width, height)
    if frames is None:
        sys.stderr.write(f"error: {reason}\n")
        return 1
    video.write(frames, fps, out)
    summary = {"video": str(out), "world": int(world), "frames": int(frames.shape[0]), "fps": fps,
               "width": width, "height": height, "fallen": bool(metrics["fallen"][world]),
               "fall_time_s": float(metrics["fall_time_s"][world]) if metrics["fallen"][world] else None}
    print(json.dumps(summary) if args.json else
          f"{out}: world {world}, {summary['frames']} frames at {fps:g} fps ({width} x {height})")
    return 0


COMMANDS = {"rollout": _cmd_rollout, "reproduce": _cmd_reproduce, "params": _cmd_params, "sweep": _cmd_sweep,
            "tune": _cmd_tune, "report": _cmd_report, "render": _cmd_render}


def _report_failure(err: BaseException) -> int:
    """One line on stderr for ``err``; its exit code.  Re-raises what is not a failure to report."""
    from bhr6p_jax.errors import ConfigError

    if isinstance(err, (ConfigError, FileNotFoundError, PermissionError)):
        sys.stderr.write(f"error: {err}\n")
        return 2
    if isinstance(err, KeyboardInterrupt):
        sys.stderr.write("interrupted\n")
        return 130
    if not isinstance(err, Exception) or os.environ.get("BHR6P_DEBUG"):
        raise err
    # a bug: one line, the traceback on request
    sys.stderr.write(f"error: unexpected {type(err).__name__}: {err} (set BHR6P_DEBUG=1 for the traceback)\n")
    return 1


def main(argv=None) -> int:
    # First of all: XLA reads XLA_FLAGS when JAX starts its backends, which the commands do as
    # soon as they import the controllers (this module imports nothing of JAX at its top).
    from bhr6p_jax import runtime

    try:
        runtime.configure_process()
    except ValueError as err:  # a bad $BHR6P_CPU_THREADS: bad input, like a bad flag
        sys.stderr.write(f"error: {err}\n")
        return 2
    args = build_parser().parse_args(argv)
    try:
        return COMMANDS[args.command](args)
    except BaseException as err:
        return _report_failure(err)


if __name__ == "__main__":
    raise SystemExit(main())
