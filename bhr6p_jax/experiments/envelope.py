"""Robustness envelope: success rate against terrain difficulty, from one batched search.

Six difficulty axes, each a sequence of worlds that grows harder with one number:

* ``stair_height_m``: the ``fig10`` course
  (:data:`bhr6p_jax.experiments.reproduce.FIG10_TERRAIN`) at this height: one step up and, 1.8 m
  later, down, its edge drawn in 0.62-0.78 m so that the touchdown phase on it varies (both edges
  lie between the footfalls planned at 4.09 km/h);
* ``slope_pitch_deg``: an uphill plate entered at 0.5-0.8 m;
* ``slope_roll_deg``: a plate of :data:`ROLL_AXIS_PITCH_DEG` pitch with this roll (a roll needs
  a pitch: see :class:`~bhr6p_jax.terrain.spec.SlopeParams`);
* ``rough_amplitude_m``: random plane waves of this peak height from 0.5-0.8 m on;
* ``speed_kmh``: flat ground at this commanded speed;
* ``push_impulse_n_s``: flat ground and one push on the trunk of this impulse, held for
  :data:`PUSH_DURATION_S` from a time drawn in :data:`PUSH_START_S` (the steady walk), toward a
  heading drawn per world.

A parameter set may walk a randomized robot (:mod:`bhr6p_jax.sim.randomize`, a preset such as
``realistic``): its line is then the set's under that randomization, drawn per world as a
rollout draws it (worlds that share an axis, a level and a replicate share the draw too).

Terrain axes are walked at the nominal speed (the folder's).  Every world of every parameter set
and axis is a world of one compiled program per engine setting, run in chunks of
``chunk_worlds``: the terrain is one heightfield whose data differ per world (stairs and plates
are the courses of :mod:`bhr6p_jax.terrain.course` sampled on a 2 cm grid, rough ground the
waves of :mod:`bhr6p_jax.terrain.rough`; :mod:`.envelope_terrain` builds it), the walking speed
enters through a per-world plan, and the controller is a per-world choice between the hierarchy
(whose parameters are per world too, so the chosen and the paper's parameters share it), the
single spring-damper and position control.  The engine's loops beyond the paper
(``engine.stabilizer``, ``engine.heading``) are compiled in or out, and they belong to
``hierarchical`` alone (:func:`bhr6p_jax.sim.engine.for_controller`): the sets of
``hierarchical`` run in a program with them, those of ``paper`` and the baselines in one
without, so that no baseline and no ``paper`` world walks with the stabilizer.  Worlds that
share an axis, a level and a replicate see the same terrain and the same initial perturbation
whatever their parameter set (common random numbers).

**Search.**  Round 1 tests ``levels`` evenly spaced levels from the axis's easiest to its
hardest, ``worlds`` worlds each.  A level *passes* when at least :data:`SUCCESS_RATE` of its
worlds neither fall nor diverge within ``seconds``; the envelope's edge is the largest level
such that it and every easier tested level pass.  Each further round puts ``levels`` new levels
strictly between the edge and the next failing level (or, where nothing failed, repeats the
hardest levels with new worlds), with the same compiled program.  With fewer than 20 worlds per
level, passing means that every world survives.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from bhr6p_jax import progress
from bhr6p_jax.errors import ConfigError
from bhr6p_jax.experiments.envelope_terrain import (ROLL_AXIS_PITCH_DEG, Terrain, envelope_terrain, hfield_data,
                                                    level_heights, world_model)
from bhr6p_jax.planning import make_plan
from bhr6p_jax.sim import batch, randomize

# The controllers, the engine and the runner are imported in the functions that use them, not with
# the module: importing them starts JAX's backend.

SUCCESS_RATE = 0.95


@dataclass(frozen=True)
class Axis:
    """One difficulty axis: ``name`` carries the unit; levels run from ``easy`` to ``hard``."""

    name: str
    label: str
    unit: str
    easy: float
    hard: float


AXES = (
    Axis("stair_height_m", "stair height (one step up)", "m", 0.0, 0.08),
    Axis("slope_pitch_deg", "slope pitch (uphill)", "deg", 0.0, 15.0),
    Axis("slope_roll_deg", f"slope roll (at {ROLL_AXIS_PITCH_DEG:g} deg pitch)", "deg", 0.0, 8.0),
    Axis("rough_amplitude_m", "rough ground (peak height)", "m", 0.0, 0.05),
    Axis("speed_kmh", "speed on flat ground", "km/h", 1.0, 6.0),
    Axis("push_impulse_n_s", "push on the trunk (impulse)", "N s", 0.0, 40.0),
)
PUSH_DURATION_S = 0.1
PUSH_START_S = (2.0, 4.0)
AXIS_NAMES = tuple(a.name for a in AXES)

BRANCHES = ("hierarchy", "spring_damper", "position")
"""What :func:`select_controller` computes per world.  ``hierarchical`` and ``paper`` are the same
controller (they differ by the engine's settings, hence by program), so they share a branch."""


def branch(controller: str) -> int:
    """The index in :data:`BRANCHES` of the branch that runs ``controller`` (a registry name)."""
    from bhr6p_jax.control import registry

    return BRANCHES.index("hierarchy" if controller in registry.HIERARCHY_NAMES else controller)


@dataclass(frozen=True)
class Options:
    """Size of the search: ``levels`` x ``worlds`` worlds per parameter set, axis and round."""

    levels: int = 4
    worlds: int = 1
    rounds: int = 2
    # Long enough to walk several steps onto a slope: on uphill plates the falls come seconds
    # after the first landing on them, later than a 3 s walk reached (benchmarks/RESULTS.md).
    seconds: float = 8.0
    seed: int = 0
    # Worlds per compiled batch (one program per engine setting for every chunk and round).
    # Small chunks, because on a machine with few cores XLA's CPU runtime stalled for good at some
    # large batches of this program, its threads all waiting (benchmarks/RESULTS.md).
    chunk_worlds: int = 40

    def validate(self):
        for name, lo, hi in (("levels", 2, 64), ("worlds", 1, 1024), ("rounds", 1, 10), ("chunk_worlds", 1, 4096)):
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ConfigError(f"envelope {name}: {v} is outside [{lo}, {hi}]")
        if not 0.5 <= self.seconds <= 60.0:
            raise ConfigError(f"envelope seconds: {self.seconds:g} is outside [0.5, 60]")


@dataclass(frozen=True)
class ParamSet:
    """A labelled controller (one of :data:`bhr6p_jax.control.registry.NAMES`) with its parameter
    overrides (dotted names; ``hierarchical`` and ``paper`` only)."""

    label: str
    controller: str
    overrides: tuple = ()  # ((dotted name, value as a tuple or float), ...)
    randomize: Any = None  # a RandomizeConfig (None: the ideal robot)

    @property
    def overrides_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.overrides}


def with_presets(sets: list[ParamSet], presets) -> list[ParamSet]:
    """Every set on the ideal robot, then every set under each randomization of ``presets``
    (:class:`~bhr6p_jax.sim.randomize.RandomizeConfig`; ``none`` ones are the ideal robot)."""
    out = list(sets)
    for p in presets:
        if p is not None and p.on:
            out += [dataclasses.replace(s, label=f"{s.label} [{p.name}]", randomize=p) for s in sets]
    return out


def _frozen(overrides: Mapping[str, Any]) -> tuple:
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in overrides.items()))


def parameter_sets(chosen_label: str | None, controller: str = "hierarchical",
                   overrides: Mapping[str, Any] | None = None) -> list[ParamSet]:
    """The chosen parameters first (if any), then ``paper`` (the paper's hierarchy and parameters,
    without the stabilizer and the heading hold), ``spring_damper`` and ``position``.

    A chosen set equal to one of the others is not repeated: that one takes the chosen label.
    The chosen ``hierarchical`` with the paper's parameters is not ``paper``: it walks with the
    engine's loops beyond the paper.
    """
    from bhr6p_jax.control import registry

    sets = [ParamSet("paper", "paper"), ParamSet("spring_damper", "spring_damper"),
            ParamSet("position", "position")]
    if chosen_label is None:
        return sets
    tunable = controller in registry.HIERARCHY_NAMES
    chosen = ParamSet(chosen_label, controller, _frozen(overrides or {}) if tunable else ())
    for i, s in enumerate(sets):
        if (s.controller, s.overrides) == (chosen.controller, chosen.overrides):
            sets[i] = dataclasses.replace(s, label=f"{chosen_label} = {s.label}")
            return [sets.pop(i), *sets]
    return [chosen, *sets]


# -- the controller chosen per world ----------------------------------------------------------


class SelectParams(NamedTuple):
    """Per world: which controller runs (index into :data:`BRANCHES`) and the parameters."""

    which: Any
    hierarchical: Any
    spring_damper: Any


def select_controller():
    """``(controller, step_with_info)`` running the controller named by ``params.which``.

    All three step every period (their cost is small beside the physics); the one chosen drives
    the ankles.  ``info`` is the hierarchy's, zero in worlds that do not run it.
    """
    from bhr6p_jax.control import registry
    from bhr6p_jax.control.base import Controller

    hier, _, hier_info = registry.make("hierarchical")
    sd, _, _ = registry.make("spring_damper")
    pos, _, _ = registry.make("position")

    def init(p: SelectParams):
        return (hier.init(p.hierarchical), sd.init(p.spring_damper), pos.init(()))

    def step_with_info(p: SelectParams, state, obs, dt_s):
        a_h, s_h, info = hier_info(p.hierarchical, state[0], obs, dt_s)
        a_s, s_s = sd.step(p.spring_damper, state[1], obs, dt_s)
        a_p, s_p = pos.step((), state[2], obs, dt_s)
        adj = jnp.where(p.which == 0, a_h, jnp.where(p.which == 1, a_s, a_p))
        info = {k: jnp.where(p.which == 0, v, jnp.zeros_like(v)) for k, v in info.items()}
        return adj, (s_h, s_s, s_p), info

    def step(p, state, obs, dt_s):
        adj, state, _ = step_with_info(p, state, obs, dt_s)
        return adj, state

    return Controller(init=init, step=step), step_with_info


def select_params(s: ParamSet) -> SelectParams:
    """``s``'s per-world parameters of :func:`select_controller` (NumPy leaves)."""
    from bhr6p_jax.control import params as params_lib
    from bhr6p_jax.control import registry

    _, hier_p, _ = registry.make("hierarchical")
    _, sd_p, _ = registry.make("spring_damper")
    if s.overrides:
        hier_p = params_lib.replace_dotted(hier_p, s.overrides_dict)
    to_np = lambda t: jax.tree.map(lambda x: np.asarray(x, np.float32), t)
    return SelectParams(np.int32(branch(s.controller)), to_np(hier_p), to_np(sd_p))


# -- the search -------------------------------------------------------------------------------


@dataclass
class Round:
    """One batched rollout: per world its set, axis, level and outcome."""

    set_idx: np.ndarray
    axis_idx: np.ndarray
    level: np.ndarray
    metrics: dict
    traces: dict
    hfield_data: np.ndarray  # (worlds, rows * cols) each world's terrain


@dataclass
class EnvelopeResult:
    sets: list[ParamSet]
    axes: tuple[Axis, ...]
    options: Options
    nominal_speed_kmh: float
    rounds: list[Round]
    terrain: Terrain
    compile_s: float
    run_s: float
    table: list[dict] = field(default_factory=list)  # per (set, axis): levels, rates, edge
    heading: Any = None  # the HeadingConfig of hierarchical's worlds (None: a rollout's default)
    stabilizer: Any = None  # the StabilizerConfig of hierarchical's worlds (None: a rollout's default)
    success_rate: float = SUCCESS_RATE  # a level passes with this share of its worlds standing

    def world_model(self, world: int):
        """A copy of the C model with the heightfield of ``world`` (an index of :meth:`worlds`),
        for rendering it."""
        offsets = np.cumsum([0] + [r.level.size for r in self.rounds])
        r = int(np.searchsorted(offsets, world, side="right") - 1)
        return world_model(self.terrain, self.rounds[r].hfield_data[world - offsets[r]])

    def worlds(self) -> dict[str, np.ndarray]:
        """Every world of every round, concatenated: set, axis, level, round, metrics."""
        out = {
            "set_idx": np.concatenate([r.set_idx for r in self.rounds]),
            "axis_idx": np.concatenate([r.axis_idx for r in self.rounds]),
            "level": np.concatenate([r.level for r in self.rounds]),
            "round": np.concatenate([np.full(r.level.size, i) for i, r in enumerate(self.rounds)]),
        }
        for k in self.rounds[0].metrics:
            out[k] = np.concatenate([r.metrics[k] for r in self.rounds])
        return out


def success(metrics: Mapping[str, np.ndarray]) -> np.ndarray:
    return ~np.asarray(metrics["fallen"], bool) & ~np.asarray(metrics["diverged"], bool)


def edge(levels: np.ndarray, ok: np.ndarray, rate: float = SUCCESS_RATE) -> dict:
    """The envelope's edge from tested (level, survived) pairs.

    Returns ``edge`` (the largest level that passes with every easier tested level; None if the
    easiest fails), ``first_fail`` (the easiest failing level above it; None if none failed),
    and per distinct level its worlds and survivors.
    """
    levels = np.asarray(levels, np.float64)
    ok = np.asarray(ok, bool)
    uniq = np.unique(levels)
    n = np.array([np.sum(levels == u) for u in uniq])
    k = np.array([np.sum(ok[levels == u]) for u in uniq])
    passes = k >= rate * n - 1e-9
    failing = np.nonzero(~passes)[0]
    last = int(failing[0]) if failing.size else uniq.size
    return {
        "edge": float(uniq[last - 1]) if last > 0 else None,
        "first_fail": float(uniq[last]) if last < uniq.size else None,
        "levels": uniq.tolist(),
        "worlds": n.tolist(),
        "survived": k.tolist(),
    }


def _next_levels(axis: Axis, found: dict, n_levels: int) -> np.ndarray:
    lo, hi = found["edge"], found["first_fail"]
    if hi is None:  # nothing failed: more worlds at the hardest levels
        return np.resize(np.asarray(found["levels"][-n_levels:], np.float64), n_levels)
    if lo is None:  # the easiest level failed: more worlds from it to the first failure
        return np.linspace(axis.easy, hi, n_levels)
    return lo + (hi - lo) * np.arange(1, n_levels + 1) / (n_levels + 1)


def engine_programs(sets: list[ParamSet], ecfg) -> tuple[list, np.ndarray]:
    """The distinct engine configs that ``sets`` run with (in the order of the sets) and, per
    set, the index of its own.

    The engine's loops beyond the paper are static (compiled in or out) and belong to
    ``hierarchical`` alone (:func:`bhr6p_jax.sim.engine.for_controller`), so the sets that run
    them and those that do not need a compiled program each: one or two.
    """
    from bhr6p_jax.sim import engine

    per_set = [dataclasses.replace(engine.for_controller(ecfg, s.controller), randomize=_program_randomize(s))
               for s in sets]
    programs = list(dict.fromkeys(per_set))
    return programs, np.array([programs.index(e) for e in per_set])


def _program_randomize(s: ParamSet):
    """The static randomization of ``s``'s program: its preset's, with one push per world (whose
    force every world but those of the push axis sets to zero)."""
    base = s.randomize if s.randomize is not None else randomize.OFF
    one = lambda v: randomize.Range(float(v), float(v))
    push = randomize.PushConfig(count=1, start_s=randomize.Range(*PUSH_START_S), force_n=one(1.0),
                                duration_s=one(PUSH_DURATION_S), direction_deg=randomize.Range(0.0, 360.0))
    return dataclasses.replace(base, push=push)


def _world_randomization(rz, t: Terrain, mjx_model, in_axes, seed: int, rep_id, axis_idx, level):
    """Per world (all of a round's): the program's batched model fields (NumPy), its ``in_axes``
    and the engine's draws, with each push scaled to its world's impulse (zero off the push axis)."""
    draws = randomize.draw_worlds(rz, seed, len(rep_id), indices=rep_id)
    impulse = np.where(axis_idx == AXIS_NAMES.index("push_impulse_n_s"), level, 0.0)
    draws["push_force_n"] = (draws["push_force_n"] * (impulse / PUSH_DURATION_S)[:, None, None]).astype(np.float32)
    fields = randomize.model_fields(rz)
    if fields:
        m, in_axes = randomize.apply_to_model(rz, t.model, mjx_model, in_axes, draws)
        model = {k: np.asarray(getattr(m, k)) for k in fields}
    else:
        model = {}
    robot = {k: v for k, v in draws.items() if k not in randomize.MODEL_FIELDS}
    return model, in_axes, robot


def run(sets: list[ParamSet], gait, options: Options = Options(), show_progress: bool = True,
        heading=None, stabilizer=None) -> EnvelopeResult:
    """Search every axis for every parameter set (see the module docstring).

    ``heading`` and ``stabilizer``: the :class:`~bhr6p_jax.control.heading.HeadingConfig` and
    :class:`~bhr6p_jax.control.stabilizer.StabilizerConfig` of the worlds of ``hierarchical``
    (``None``: a rollout's defaults, those of :class:`~bhr6p_jax.sim.engine.EngineConfig`); the
    other controllers run without either, as a rollout of theirs does.
    """
    from bhr6p_jax.sim import engine, runner

    options.validate()
    nominal = float(gait.speed_kmh)
    t = envelope_terrain(options.seconds, {a.name: a.hard for a in AXES})
    per_round = options.levels * options.worlds
    n_worlds = len(sets) * len(AXES) * per_round
    set_params = [select_params(s) for s in sets]

    ecfg = engine.EngineConfig(control_dt_s=gait.control_dt_s, walk_start_s=runner.walk_start_s(gait),
                               trace_every=runner.DEFAULT_TRACE_EVERY)
    if heading is not None:
        ecfg = dataclasses.replace(ecfg, heading=heading)
    if stabilizer is not None:
        ecfg = dataclasses.replace(ecfg, stabilizer=stabilizer)
    ecfg.validate()
    programs, set_program = engine_programs(sets, ecfg)
    controller, step_info = select_controller()
    mjx_model = mjx.put_model(t.model)
    in_axes = jax.tree.map(lambda _: None, mjx_model).tree_replace({"hfield_data": 0})
    rz_seed = int(jax.random.randint(jax.random.fold_in(jax.random.PRNGKey(options.seed), 9), (), 0, 2**30))
    plans: dict[float, Any] = {}

    def plan_for(speed):
        if speed not in plans:
            p = make_plan(gait, options.seconds, speed_kmh=speed)
            plans[speed] = (jax.tree.map(np.asarray, p), np.asarray(engine.initial_qpos(t.model, p)))
        return plans[speed]

    cache_key = (options.seconds, dataclasses.replace(gait, speed_kmh=0.0), t.length_m)
    # A program with fewer worlds than a chunk runs them in one chunk of their number (every
    # round has as many worlds per set), not padded to ``chunk_worlds``.
    chunk_of = [min(options.chunk_worlds, int(np.sum(set_program == pi)) * len(AXES) * per_round)
                for pi in range(len(programs))]
    levels = {(si, ai): np.linspace(a.easy, a.hard, options.levels) for si in range(len(sets))
              for ai, a in enumerate(AXES)}
    base_key = jax.random.fold_in(jax.random.PRNGKey(options.seed), 7)
    rounds: list[Round] = []
    compile_s = run_s = 0.0
    # Each program comes from sim/batch.py's bounded cache (shared with later envelopes of the
    # process) and is kept here for every round: a program that a later compile evicts from the
    # cache (several presets make more programs than it holds) is neither lost between its
    # compile and its chunks nor compiled again for the next round.
    compiled: dict[int, Any] = {}
    for r in range(options.rounds):
        set_idx, axis_idx, level, rep_id = [], [], [], []
        data = np.empty((n_worlds, t.model.hfield_data.size), np.float32)
        drawn: dict = {}  # one terrain draw per (axis, level), shared by every set testing it
        for (si, ai), lv in levels.items():
            for v in lv:
                key = (ai, float(v))
                if key not in drawn:
                    k = jax.random.fold_in(jax.random.fold_in(base_key, r), len(drawn))
                    heights = level_heights(t, AXES[ai].name, key[1], options.worlds, k)
                    drawn[key] = (len(drawn), hfield_data(t, heights))
                draw_id, worlds = drawn[key]
                for rep in range(options.worlds):
                    data[len(level)] = worlds[rep]
                    set_idx.append(si)
                    axis_idx.append(ai)
                    level.append(key[1])
                    rep_id.append(draw_id * options.worlds + rep)
        set_idx, axis_idx, level = np.array(set_idx), np.array(axis_idx), np.array(level)
        speeds = np.where(axis_idx == AXIS_NAMES.index("speed_kmh"), level, nominal)
        world_plans = [plan_for(float(s)) for s in speeds]
        plan_b = jax.tree.map(lambda *x: np.stack(x), *[p for p, _ in world_plans])
        qpos = np.stack([q for _, q in world_plans])[:, None]
        round_key = jax.random.fold_in(base_key, 100 + r)
        keys = np.asarray(jax.vmap(lambda i: jax.random.fold_in(round_key, i))(jnp.asarray(rep_id)))[:, None]
        params = jax.tree.map(lambda *x: np.stack(x)[set_idx][:, None], *set_params)
        # Each program's randomized robot for every world of the round (a program runs only its
        # own worlds); the draws follow the replicate, so sets that share it share them.
        rz_worlds = [_world_randomization(pcfg.randomize, t, mjx_model, in_axes, rz_seed + r,
                                          np.asarray(rep_id), axis_idx, level) for pcfg in programs]

        # Each program's worlds, in chunks; the last chunk is padded with its last world, so that
        # every chunk has the compiled shape.
        world_program = set_program[set_idx]
        chunks = []  # (program, the worlds of the chunk, padded)
        for pi, chunk in enumerate(chunk_of):
            idx = np.nonzero(world_program == pi)[0]
            chunks += [(pi, idx[np.minimum(np.arange(lo, lo + chunk), idx.size - 1)])
                       for lo in range(0, idx.size, chunk)]

        def chunk_args(pi, take):
            model_f, _, robot = rz_worlds[pi]
            fields = {"hfield_data": jnp.asarray(data[take][:, None])}
            fields.update({k: jnp.asarray(v[take][:, None]) for k, v in model_f.items()})
            plan_c, params_c = jax.tree.map(lambda x: np.asarray(x)[take], (plan_b, params))
            inits_c = engine.WorldInit(qpos=qpos[take], key=keys[take], terrain=(),
                                       robot=jax.tree.map(lambda v: v[take][:, None], robot))
            return mjx_model.tree_replace(fields), plan_c, params_c, inits_c

        for pi, pcfg in enumerate(programs):
            if pi in compiled:
                continue
            chunk = chunk_of[pi]
            p_axes = rz_worlds[pi][1]
            what = ("with" if pcfg.stabilizer.on else "without") + " the stabilizer" + (
                f", randomize {pcfg.randomize.name}" if pcfg.randomize.name != "none" else "")
            first = next(take for p_, take in chunks if p_ == pi)

            def build():  # called at once by batch.cached, on a miss only
                nonlocal compile_s
                inner = engine.make_rollout(t.model, controller, pcfg, model_in_axes=p_axes,
                                            step_with_info=step_info)
                outer = jax.jit(jax.vmap(inner, in_axes=(p_axes, 0, 0, 0)))
                with progress.compiling(f"the envelope's rollout ({chunk} worlds x {options.seconds:g} s, "
                                        f"{what})", show_progress) as c:
                    program = outer.lower(*chunk_args(pi, first)).compile()
                compile_s += c["seconds"]
                return program

            compiled[pi] = batch.cached(("envelope", cache_key, chunk, pcfg), build)
        outs, order = [], []
        with progress.phase(f"envelope round {r + 1} of {options.rounds} ({n_worlds} worlds in "
                            f"{len(chunks)} chunks)", show_progress) as c:
            for pi, take in chunks:
                out = jax.block_until_ready(compiled[pi](*chunk_args(pi, take)))
                keep = np.concatenate([[True], take[1:] != take[:-1]])  # not the padding
                outs.append(jax.tree.map(lambda x: np.asarray(x)[keep, 0], out))
                order.append(take[keep])
        run_s += c["seconds"]
        back = np.argsort(np.concatenate(order))  # the chunks' worlds back in world order
        metrics = {k: np.concatenate([o.metrics._asdict()[k] for o in outs])[back] for k in outs[0].metrics._fields}
        traces = {k: np.concatenate([_trace_or_nan(o, k, outs) for o in outs])[back]
                  for k in dict.fromkeys(k for o in outs for k in o.traces)}
        rounds.append(Round(set_idx, axis_idx, level, metrics, traces, data))
        if r + 1 < options.rounds:
            for (si, ai) in levels:
                found = _found(rounds, si, ai)
                levels[(si, ai)] = _next_levels(AXES[ai], found, options.levels)
    res = EnvelopeResult(sets, AXES, options, nominal, rounds, t, compile_s, run_s, heading=heading,
                         stabilizer=stabilizer)
    res.table = [dict(set=s.label, axis=a.name, **_found(rounds, si, ai))
                 for si, s in enumerate(sets) for ai, a in enumerate(AXES)]
    return res


def for_folder(f, options: Options = Options(), presets=(), show_progress: bool = True) -> EnvelopeResult:
    """The envelope of a results folder ``f`` (:class:`bhr6p_jax.report.folder.Folder`): its
    parameters (if it has chosen ones) beside ``paper`` and the baselines (:func:`parameter_sets`),
    on the ideal robot and under the folder's own randomization and each of ``presets``
    (:func:`with_presets`), at the folder's speed, with its heading hold and stabilizer.

    ``bhr6p report`` runs it and hands the result to :func:`bhr6p_jax.report.make.build`, which
    draws it.
    """
    sets = parameter_sets(f.chosen_label, f.controller, f.overrides)
    own = getattr(f.config, "randomize", None) if f.config is not None else None
    sets = with_presets(sets, list(dict.fromkeys(p for p in (own, *presets) if p is not None and p.on)))
    heading = f.config.engine.heading if f.config is not None else None
    stabilizer = f.config.engine.stabilizer if f.config is not None else None
    return run(sets, f.gait, options, show_progress=show_progress, heading=heading, stabilizer=stabilizer)


def _found(rounds: list[Round], si: int, ai: int) -> dict:
    lv, ok = [], []
    for r in rounds:
        sel = (r.set_idx == si) & (r.axis_idx == ai)
        lv.append(r.level[sel])
        ok.append(success(r.metrics)[sel])
    return edge(np.concatenate(lv), np.concatenate(ok))


def _trace_or_nan(out, key, outs):
    """``out``'s trace ``key``; NaN where its program does not record it (the stabilizer's traces
    exist only in the program of the worlds that run it)."""
    if key in out.traces:
        return out.traces[key]
    like = next(o.traces[key] for o in outs if key in o.traces)
    worlds = next(iter(out.traces.values())).shape[0]
    return np.full((worlds,) + like.shape[1:], np.nan, like.dtype if np.issubdtype(like.dtype, np.floating) else np.float32)

