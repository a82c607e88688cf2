"""Parameter sweeps: many candidate controller parameter sets, each on the same terrain worlds.

A sweep file is YAML::

    parameters:                      # dotted names as in `bhr6p params`
      holding.z.k1: {low: 5.0e+5, high: 8.0e+6, scale: log}   # a range (any key may be left out:
      compliance.z.q[0]: {}                                    #   the range defaults to BOUNDS)
      balance.pitch.t_s: [0.05, 0.1, 0.2]                      # values (a grid axis)
      fuzzy.k_breakpoints: {}        # a vector leaf: one axis per element
    method: sobol                    # grid | random | sobol | lhs
    candidates: 32                   # not for grid (its size is the product of the axes)
    worlds: 4                        # terrain worlds per candidate (the same for every candidate)
    seconds: 3.0
    seed: 0
    terrain: flat                    # a name or a file, as `bhr6p rollout --terrain`
    speed_kmh: 4.09
    controller: hierarchical         # hierarchical | paper (the same parameters) | spring_damper | position
    objective: {impact_p95_weight: 1.0, fall_rate_weight: 10.0, max_fall_rate: 0.25}
    chunk_worlds: 8                  # worlds per device batch
    out: results/sweep/NAME

**Parameters.**  A leaf's name, or one element of a vector leaf as ``name[i]``; a vector leaf
named without an index is swept element by element (columns ``name[0]``, ``name[1]``, ...), or
takes whole vectors from a list of lists.  A range ``{low, high, scale}`` lies within
:data:`~bhr6p_jax.control.params.BOUNDS` (its defaults); ``scale: log`` samples ``log(value)``
uniformly.  With ``method: grid`` every axis is a list of values or a range with ``levels: n``
(``n`` points from ``low`` to ``high`` on its scale) and the candidates are their Cartesian
product, first axis slowest; with the other methods a list is drawn from uniformly.  Random
candidates come from ``numpy.random.default_rng(seed)``; Sobol and Latin hypercube points from
``scipy.stats.qmc``, scrambled with the seed (a power of two keeps Sobol points balanced).
Each fuzzy breakpoint vector (``fuzzy.*_breakpoints``) is sorted after sampling, so that the
memberships stay ordered; the table records the sorted values, which stay within BOUNDS (its
per-element bounds are nondecreasing).

**Worlds.**  The ``worlds`` terrain worlds (and per-world joint perturbations) are those of
``bhr6p rollout --batch W --seed K``: every candidate sees the same worlds (common random
numbers), so differences between candidates are not terrain luck.  Candidates x worlds are
flattened into a fixed sequence of chunks of ``chunk_worlds`` worlds (the last one padded),
all run by one compiled program; per-world parameters enter through the params pytree's leading
world axis.

**Objective.**  ``score = impact_p95_weight * p95(impact peak) / body weight
+ fall_rate_weight * (fall_rate + diverged)`` over the candidate's worlds (a diverged world counts
as a fall; the impact peak is over the worlds that did not diverge).  Lower is better.  A
candidate whose ``fall_rate + diverged`` exceeds ``max_fall_rate`` is infeasible and ranked
after every feasible one.

**Output** (in ``out``): ``results.csv`` (one row per finished candidate: ``candidate``, each
parameter column, per metric its mean and a 95 % interval over the worlds (Wilson for the fall
and divergence rates, normal approximation for means), ``score``, ``feasible``), rewritten
atomically after each chunk; ``sweep.yaml`` (the resolved sweep, itself a valid sweep file);
``versions.json``; ``best.yaml`` at the end, a config file for ``bhr6p rollout --config``.
A rerun with ``resume=True`` skips finished candidates and reruns only the chunks that hold
unfinished ones, with the same chunk layout, so its table equals that of an uninterrupted run.
"""
from __future__ import annotations

import dataclasses
import difflib
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from bhr6p_jax import config as config_lib
from bhr6p_jax._io import atomic_write
from bhr6p_jax.errors import ConfigError
from bhr6p_jax.sim import batch as batch_lib
from bhr6p_jax.sim.batch import chunk_layout, program_key
from bhr6p_jax.tune import space, table
from bhr6p_jax.tune.space import METHODS, Axis, column_values, format_g, integer, number, parse_axes, terrain_field, tunable_leaves
from bhr6p_jax.tune.table import (
    METRIC_COLUMNS,
    RESULTS_CSV,
    Objective,
    candidate_metrics,
    format_cell,
    header,
    parse_objective,
    rank,
    versions,
)

# Besides its own, the names that the CLI, the report, benchmarks and tests read from here.
__all__ = [
    "KEYS", "STATE_COPIES", "TOP_N", "Sweep", "SweepResult", "best_config", "candidates", "describe",
    "format_description", "format_top", "load", "parse", "run",
    "METHODS", "METRIC_COLUMNS", "RESULTS_CSV", "Axis", "Objective", "candidate_metrics", "chunk_layout", "rank",
    "tunable_leaves",
]

# JAX, MuJoCo, YAML and the simulator are imported inside the functions that use them: reading
# and validating a sweep file (and ``--dry-run``'s shape) should not wait for them.


KEYS = (
    "parameters", "method", "candidates", "worlds", "seconds", "seed", "terrain", "speed_kmh",
    "controller", "objective", "chunk_worlds", "out", "randomize", "gait", "engine",
)
TOP_N = 5
# Live buffers per world, in copies of one ``mjx.Data``: twice what XLA's memory analysis of a
# compiled flat-ground rollout on CPU reports (benchmarks/RESULTS.md), the margin for other
# backends' temporaries.
STATE_COPIES = 4


@dataclass(frozen=True)
class Sweep:
    axes: tuple[Axis, ...]
    method: str
    candidates: int  # for grid: the grid's size
    worlds: int
    seconds: float
    seed: int
    terrain: str
    speed_kmh: float
    controller: str
    objective: Objective
    chunk_worlds: int
    out: str
    randomize: str = "none"  # a preset name or a .yaml file (bhr6p_jax.sim.randomize)
    # the ``gait`` and ``engine`` sections of a rollout config (e.g. the heading hold on), as given
    gait: Mapping[str, Any] = field(default_factory=dict, hash=False)
    engine: Mapping[str, Any] = field(default_factory=dict, hash=False)

    @property
    def columns(self) -> list[str]:
        return [c for a in self.axes for c in a.columns]

    @property
    def n_chunks(self) -> int:
        return -(-self.candidates * self.worlds // self.chunk_worlds)

    def resolved(self) -> dict:
        """Plain data for ``sweep.yaml``: every default filled in; parses back to the same sweep."""
        out = {
            "parameters": {a.name: a.resolved() for a in self.axes},
            "method": self.method,
        }
        if self.method != "grid":
            out["candidates"] = self.candidates
        out.update(
            worlds=self.worlds,
            seconds=self.seconds,
            seed=self.seed,
            terrain=self.terrain,
            speed_kmh=self.speed_kmh,
            controller=self.controller,
            objective=dataclasses.asdict(self.objective),
            chunk_worlds=self.chunk_worlds,
            out=self.out,
        )
        if self.randomize != "none":  # absent when none: the files of earlier sweeps still match
            out["randomize"] = self.randomize
        for key in ("gait", "engine"):  # likewise absent when not given
            if getattr(self, key):
                out[key] = dict(getattr(self, key))
        return out

    def run_config(self, batch: int | None = None):
        """The rollout config of this sweep's worlds (``batch`` defaults to ``worlds``)."""
        return config_lib.build(
            {"gait": dict(self.gait), "engine": dict(self.engine)},
            {
                "run.batch": batch or self.worlds,
                "run.seconds": self.seconds,
                "run.seed": self.seed,
                "run.terrain": self.terrain,
                "run.controller": self.controller,
                "gait.speed_kmh": self.speed_kmh,
                "randomize": self.randomize,
            },
        )


# -- parsing ---------------------------------------------------------------------------------


def parse(data: Mapping[str, Any], name: str = "sweep", out: str | Path | None = None,
          base: str | Path | None = None, randomize: str | None = None) -> Sweep:
    """Validate a loaded sweep file.  ``name`` names the default ``out`` folder; ``out`` overrides it.
    ``base`` is the file's folder: a terrain file it names is taken from there.

    Raises:
      ConfigError: one line naming the key, for an unknown key or parameter name (with the
        closest names), reversed bounds, bounds outside BOUNDS, an unknown method, a bad value.
    """
    from bhr6p_jax.control.registry import NAMES as CONTROLLERS

    if not isinstance(data, Mapping):
        raise ConfigError("sweep: expected a mapping at the top level")
    for key in data:
        if key not in KEYS:
            close = difflib.get_close_matches(str(key), KEYS, n=1)
            hint = f"did you mean {close[0]}? " if close else ""
            raise ConfigError(f"unknown key '{key}' ({hint}known: {', '.join(KEYS)})")
    method = data.get("method", "random")
    if method not in METHODS:
        raise ConfigError(f"method: unknown method {method!r} (known: {', '.join(METHODS)})")
    controller = data.get("controller", "hierarchical")
    if controller not in CONTROLLERS:
        raise ConfigError(f"controller: unknown controller {controller!r} (known: {', '.join(CONTROLLERS)})")
    if "parameters" not in data:
        raise ConfigError("parameters: missing (a mapping of dotted parameter names to ranges or value lists)")
    axes = parse_axes(data["parameters"], tunable_leaves(controller), method, controller)
    if method == "grid":
        if "candidates" in data:
            raise ConfigError("candidates: not used with method grid (its size is the product of the axes)")
        candidates = math.prod(len(a.grid()) for a in axes)
        if candidates > 10_000_000:
            raise ConfigError(f"parameters: the grid has {candidates} candidates (at most 10000000)")
    else:
        candidates = integer(data.get("candidates", 16), "candidates", 1, 10_000_000)
    worlds = integer(data.get("worlds", 4), "worlds", 1, 1_000_000)
    seconds = number(data.get("seconds", 3.0), "seconds")
    if not 0.0 < seconds <= 600.0:
        raise ConfigError(f"seconds: {format_g(seconds)} is outside (0, 600]")
    seed = integer(data.get("seed", 0), "seed", 0, 2**31 - 1)
    terrain = terrain_field(data.get("terrain", "flat"), base)
    speed = number(data.get("speed_kmh", 4.09), "speed_kmh")
    objective = parse_objective(data.get("objective") or {})
    chunk = integer(data.get("chunk_worlds", 8), "chunk_worlds", 1, 1_000_000)
    out_dir = out if out is not None else data.get("out", f"results/sweep/{name}")
    if not isinstance(out_dir, (str, Path)):
        raise ConfigError(f"out: expected a folder, got {out_dir!r}")
    from bhr6p_jax.sim import randomize as randomize_lib

    rz = randomize_lib.setting(randomize, None, "--randomize") if randomize is not None else \
        randomize_lib.setting(data.get("randomize"), base)
    sections = space.config_sections(data)
    sweep = Sweep(tuple(axes), method, candidates, worlds, seconds, seed, terrain, speed, controller,
                  objective, chunk, str(out_dir), rz, gait=sections["gait"], engine=sections["engine"])
    try:
        sweep.run_config()
    except ConfigError as err:  # the gait's own checks, e.g. the speed's range
        msg = str(err)
        raise ConfigError(msg.replace("gait.speed_kmh", "speed_kmh") if "speed_kmh" in msg else msg) from None
    return sweep


def load(path: str | Path, out: str | Path | None = None, randomize: str | None = None) -> Sweep:
    """Read and validate a sweep file (``randomize``, as ``--randomize``, overrides its own)."""
    p = Path(path)
    return parse(config_lib.load_yaml(p, "sweep file"), name=p.stem, out=out, base=p.parent, randomize=randomize)


def candidates(sweep: Sweep) -> list[dict[str, np.ndarray]]:
    """Each candidate's swept leaves ``{leaf: full value (float64)}``, deterministic in the seed
    (:func:`bhr6p_jax.tune.space.candidates` of the sweep's axes, method, size and seed)."""
    return space.candidates(sweep.axes, sweep.method, sweep.candidates, sweep.seed, sweep.controller)


def best_config(sweep: Sweep, leaves: Mapping[str, np.ndarray]) -> dict:
    """A config file (run, gait, controller) that replays the candidate on the sweep's worlds."""
    return table.replay_config(leaves, controller=sweep.controller, terrain=sweep.terrain, worlds=sweep.worlds,
                               seconds=sweep.seconds, seed=sweep.seed, speed_kmh=sweep.speed_kmh,
                               randomize=sweep.randomize, gait=sweep.gait, engine=sweep.engine)


# -- execution -------------------------------------------------------------------------------


def describe(sweep: Sweep) -> dict:
    """The sweep's shape and a rough memory estimate per chunk and device, without compiling."""
    import jax
    from mujoco import mjx

    from bhr6p_jax.sim import runner, sharding

    cfg = sweep.run_config()
    mj_model = runner.terrain_model(runner.terrain_spec(sweep.terrain))
    m = mjx.put_model(mj_model)
    state_b = sum(math.prod(x.shape) * x.dtype.itemsize for x in jax.tree.leaves(jax.eval_shape(mjx.make_data, m)))
    steps = int(round(sweep.seconds / cfg.gait.control_dt_s))
    model_b = sum(getattr(x, "nbytes", 0) for x in jax.tree.leaves(m))
    mesh = sharding.local_mesh()
    chunk = sharding.padded(sweep.chunk_worlds, mesh.size)
    n_chunks = -(-sweep.candidates * sweep.worlds // chunk)
    fixed_b = model_b + steps * 64 * 4
    memory_b = chunk // mesh.size * STATE_COPIES * state_b + fixed_b
    budget_b = sharding.memory_budget_bytes(mesh)
    total = sweep.candidates * sweep.worlds
    return {
        "candidates": sweep.candidates,
        "worlds": sweep.worlds,
        "rollouts": total,
        "seconds": sweep.seconds,
        "control_steps": steps,
        "chunk_shape": [chunk, steps],
        "chunks": n_chunks,
        "padded_worlds": n_chunks * chunk - total,
        "devices": mesh.size,
        "memory_estimate_bytes": int(memory_b),
        "memory_budget_bytes": budget_b,
        "largest_chunk_worlds": sharding.largest_batch(STATE_COPIES * state_b, fixed_b, budget_b, mesh.size),
        "method": sweep.method,
        "parameters": sweep.columns,
        "out": sweep.out,
    }


def format_description(d: dict) -> str:
    mib = d["memory_estimate_bytes"] / 2**20
    return "\n".join([
        f"candidates      {d['candidates']} ({d['method']}) x {d['worlds']} worlds = {d['rollouts']} rollouts "
        f"of {d['seconds']:g} s",
        f"parameters      {', '.join(d['parameters'])}",
        f"chunk shape     {d['chunk_shape'][0]} worlds x {d['chunk_shape'][1]} control steps"
        + (f" over {d['devices']} devices" if d["devices"] > 1 else ""),
        f"chunks          {d['chunks']} ({d['padded_worlds']} padded worlds in the last)",
        f"memory (rough)  {mib:.1f} MiB per chunk and device; a budget of "
        f"{d['memory_budget_bytes'] / 2**20:.0f} MiB per device holds about {d['largest_chunk_worlds']} worlds",
        f"out             {d['out']}",
    ])


class _Progress:
    """``done/total`` worlds with an ETA on stderr: one refreshed line on a terminal, else a line per chunk."""

    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled = total, enabled
        self.tty = sys.stderr.isatty()
        self.t0 = time.perf_counter()

    def update(self, done: int, finished: int, n_candidates: int):
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.t0
        eta = elapsed / done * (self.total - done) if done else math.nan
        eta_s = "-" if not math.isfinite(eta) else time.strftime("%H:%M:%S", time.gmtime(eta))
        line = (f"sweep: {done}/{self.total} worlds, {finished}/{n_candidates} candidates, "
                f"{elapsed:.1f} s, ETA {eta_s}")
        if self.tty:
            sys.stderr.write("\r" + line + ("\n" if done >= self.total else ""))
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()


@dataclass
class SweepResult:
    candidates: int
    completed: int
    table: Path
    rows: list[dict[str, Any]]  # ranked
    best: dict[str, Any] | None  # {"candidate", "parameters", "metrics"}
    best_config: Path | None
    wall_s: float
    compile_s: float = 0.0
    simulated_worlds: int = 0
    columns: list[str] = field(default_factory=list)


def run(sweep: Sweep, resume: bool = False, overwrite: bool = False, show_progress: bool = True,
        chunk_delay_s: float = 0.0, cluster=None, resume_needs_results: bool = False) -> SweepResult:
    """Run (or finish, with ``resume``) the sweep; write the results folder; return the ranking.

    Chunks hold ``chunk_worlds`` rounded up to a multiple of the local device count and are
    split over the local devices.  ``cluster`` (:mod:`bhr6p_jax.tune.distributed`) shares
    the chunks among processes; only its writer (process 0) writes files.
    ``chunk_delay_s`` waits after each chunk's rows are written (to test interruption).
    ``resume_needs_results`` refuses a ``resume`` of a folder without a results table (the
    command line's ``--resume``; a library caller may resume whatever is there).
    """
    import jax
    import yaml

    from bhr6p_jax.sim import runner, sharding
    from bhr6p_jax.tune import distributed

    t0 = time.perf_counter()
    cluster = distributed.LOCAL if cluster is None else cluster
    show_progress = show_progress and cluster.writer
    mesh = sharding.local_mesh()
    chunk_worlds = sharding.padded(sweep.chunk_worlds, mesh.size)
    resolved = {k: v for k, v in sweep.resolved().items() if k != "out"}
    cluster.check_same("sweep", json.dumps(resolved, sort_keys=True))
    cluster.check_same("number of local devices", str(mesh.size))
    out = Path(sweep.out)
    cands = candidates(sweep)
    col_strings = [",".join(format_cell(v) for v in column_values(sweep.axes, c)) for c in cands]
    lines = dict(cluster.agree(lambda: sorted(table.existing_rows(sweep.resolved(), sweep.columns, out, resume,
                                                                  overwrite, col_strings,
                                                                  resume_needs_results).items())))
    head = header(sweep.columns)
    table_path = out / RESULTS_CSV
    if cluster.writer:
        out.mkdir(parents=True, exist_ok=True)
        for stale in out.glob(f".{RESULTS_CSV}.*"):
            stale.unlink()
        atomic_write(out / "sweep.yaml", yaml.safe_dump(sweep.resolved(), sort_keys=False).encode())
        atomic_write(out / "versions.json", json.dumps(versions(), indent=2).encode())
        table.write_table(table_path, head, lines)

    layout = chunk_layout(sweep.candidates, sweep.worlds, chunk_worlds)
    todo = [c for c, (ci, _, nv) in enumerate(layout) if any(int(k) not in lines for k in ci[:nv])]
    compile_s, simulated = 0.0, 0
    if todo:
        cfg = sweep.run_config()
        fn, base_args, _, axes = runner.prepare_sharded(cfg, info=False, mesh=mesh)
        batched = runner.batched_model_fields(cfg)

        def chunk_args(c):
            return sharding.place(batch_lib.chunk_args(base_args, batched, cands, *layout[c][:2]), axes, mesh)

        first = chunk_args(todo[0])
        key = program_key(cfg, chunk_worlds, mesh)
        tc = time.perf_counter()
        on = f" on {mesh.size} devices" if mesh.size > 1 else ""
        compiled = batch_lib.compiled(key, fn, first, show_progress,
                             f"rollout ({chunk_worlds} worlds x {sweep.seconds:g} s{on})")
        compile_s = time.perf_counter() - tc
        empty = {k: np.zeros(v.shape, v.dtype) for k, v in compiled.out_info.metrics._asdict().items()}

        def run_chunk(c):
            res = compiled(*(first if c == todo[0] else chunk_args(c)))
            return {k: np.asarray(v) for k, v in jax.block_until_ready(res.metrics)._asdict().items()}

        slots: dict[int, dict[str, np.ndarray]] = {}
        filled: dict[int, np.ndarray] = {}
        total = sum(layout[c][2] for c in todo)
        bar = _Progress(total, show_progress)
        done = 0
        for c, metrics in cluster.chunks(todo, run_chunk, empty):
            ci, wi, nv = layout[c]
            for j in range(nv):
                cand, world = int(ci[j]), int(wi[j])
                if cand in lines:
                    continue
                store = slots.setdefault(cand, {k: np.zeros((sweep.worlds,) + v.shape[1:], v.dtype)
                                                for k, v in metrics.items()})
                for k, v in metrics.items():
                    store[k][world] = v[j]
                mask = filled.setdefault(cand, np.zeros(sweep.worlds, bool))
                mask[world] = True
            newly = [k for k, mask in filled.items() if mask.all()]
            for cand in sorted(newly):
                row = candidate_metrics(slots.pop(cand), sweep.objective)
                lines[cand] = ",".join([str(cand), col_strings[cand], *(format_cell(row[k]) for k in METRIC_COLUMNS)])
                del filled[cand]
            if cluster.writer:
                table.write_table(table_path, head, lines)
            done += nv
            simulated += nv
            bar.update(done, len(lines), sweep.candidates)
            if chunk_delay_s > 0.0:
                time.sleep(chunk_delay_s)

    rows = rank([table.parse_row(head, lines[k]) for k in sorted(lines)])
    best = best_path = None
    if rows:
        top = rows[0]
        cid = top["candidate"]
        best = {
            "candidate": cid,
            "parameters": {c: top[c] for c in sweep.columns},
            "metrics": {k: top[k] for k in METRIC_COLUMNS},
        }
        best_path = out / "best.yaml"
        note = (f"# Best of {len(rows)} candidates of this sweep: candidate {cid}, score {top['score']:.4g}; "
                f"`bhr6p rollout --config best.yaml` replays it on the sweep's worlds.\n")
        text = note + yaml.safe_dump(best_config(sweep, cands[cid]), sort_keys=False)
        if cluster.writer:
            atomic_write(best_path, text.encode())
    cluster.finish()
    return SweepResult(
        candidates=sweep.candidates,
        completed=len(rows),
        table=table_path,
        rows=rows,
        best=best,
        best_config=best_path,
        wall_s=time.perf_counter() - t0,
        compile_s=compile_s,
        simulated_worlds=simulated,
        columns=sweep.columns,
    )


def format_top(result: SweepResult, n: int = TOP_N) -> str:
    """The ``n`` best candidates as a text table."""
    def f(v, fmt):
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, fmt)

    # Diverged worlds neither fell nor stood: a column of their own, and failures in the score
    # (and in max_fall_rate) as falls are, so a candidate that diverged everywhere shows it.
    head = ["rank", "cand", "score", "fall rate [95 % CI]", "diverged", "impact p95", "speed", *result.columns]
    units = ["", "", "", "", "", "body wt", "km/h", *([""] * len(result.columns))]
    body = []
    for i, r in enumerate(result.rows[:n], 1):
        body.append([
            str(i),
            str(r["candidate"]),
            f(r["score"], ".4g") + ("" if r["feasible"] else " (x)"),
            f"{r['fall_rate']:.2f} [{r['fall_rate_lo']:.2f}, {r['fall_rate_hi']:.2f}]",
            f(r["diverged"], ".2f"),
            f(r["impact_peak_bw_p95"], ".3f"),
            f(r["speed_kmh_mean"], ".2f"),
            *(f(r[c], ".4g") for c in result.columns),
        ])
    widths = [max(len(x) for x in col) for col in zip(head, units, *body)]
    lines = ["  ".join(x.rjust(w) for x, w in zip(row, widths)) for row in [head, units, *body]]
    lines.append(f"{result.completed} of {result.candidates} candidates in {result.table}"
                 + ("; (x) = falls and diverged worlds above max_fall_rate"
                    if any(not r["feasible"] for r in result.rows[:n]) else ""))
    return "\n".join(lines)
