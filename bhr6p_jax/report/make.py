"""``build(folder, out)``: one HTML report of a results folder, its PNGs and ``report.json``.

The page and the JSON carry the same numbers.  Sections, as the folder allows: a summary of the
folder (rollout summary, sweep ranking, tuning summary, reproduced experiments); the robustness
envelope of the folder's parameters against the paper's and the baselines
(:mod:`bhr6p_jax.experiments.envelope`); impact-peak distributions; fall causes and times; for
sweeps the sensitivity of the objective to each parameter and the Pareto front of impact peak
against fall rate; for tuning the learning curves; traces of a typical and of the worst world;
snapshots of the worst world.  Whatever cannot be shown is named in a visible note.

The report reads the folder and draws; it runs no simulation itself.  The envelope's worlds are
simulated by the runner the caller passes in (:attr:`Options.run_envelope`; the command line
passes :func:`bhr6p_jax.experiments.envelope.for_folder`), and drawn from the result it returns.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from bhr6p_jax.report import analysis, folder as folder_lib, snapshots
from bhr6p_jax.report.html import Page


@dataclass(frozen=True)
class Options:
    # The robustness envelope: ``run_envelope(folder, show_progress=...)`` simulates it and returns
    # its result (an :class:`bhr6p_jax.experiments.envelope.EnvelopeResult`; ``bhr6p report``
    # passes :func:`bhr6p_jax.experiments.envelope.for_folder` with its search options and
    # randomizations), which the report draws.  None skips the envelope (--no-envelope).
    run_envelope: Callable[..., Any] | None = None
    snapshots: bool = True


class _Report:
    def __init__(self, f: folder_lib.Folder, out: Path, opts: Options, show: bool):
        self.f, self.out, self.opts, self.show = f, out, opts, show
        self.data: dict[str, Any] = {"kind": f.kind, "folder": str(f.path), "notes": list(f.notes), "figures": []}
        self.page = Page(f"bhr6p report: {f.kind} {f.path.name}")
        self.weight_n = _weight_n()
        self.after_envelope: list = []  # sections that follow the envelope

    def png(self, name: str) -> Path:
        path = self.out.with_name(f"{self.out.stem}_{name}.png")
        self.data["figures"].append(path.name)
        return path

    def note(self, text: str):
        self.data["notes"].append(text)
        self.page.note(text)

    # -- folder summaries ----------------------------------------------------------------------

    def rollout_summary(self):
        s = self.f.files["summary.json"]
        self.data["summary"] = s
        self.page.h2("Rollout")
        ip = s.get("impact_peak_n") or {}
        rows = [
            ("controller / terrain", f"{s.get('controller')} / {s.get('terrain')}"),
            ("worlds x seconds", f"{s.get('worlds')} x {s.get('seconds')} s"),
            ("commanded speed [km/h]", s.get("commanded_speed_kmh")),
            ("fall rate", s.get("fall_rate")),
            ("impact peak median / p95 / max [N]", [ip.get("median"), ip.get("p95"), ip.get("max")]),
            ("mean forward speed [km/h]", s.get("speed_kmh")),
        ]
        # Older folders' summaries have no drift or heading (the metrics came later).
        for key, label, scale in (("lateral_drift_m", "sideways drift median / max [m]", 1.0),
                                  ("heading_error_rad", "heading error median / max [deg]", 180.0 / np.pi)):
            st = s.get(key)
            if isinstance(st, dict):
                rows.append((label, [None if st.get(k) is None else st[k] * scale for k in ("median", "max")]))
        rows += [
            ("ZMP tracking RMS [m]", s.get("zmp_rms_m")),
            ("foot force tracking RMS [N]", s.get("force_rms_n")),
            ("diverged worlds", s.get("diverged")),
        ]
        self.page.table(("quantity", "value"), rows)
        m = self.f.files["metrics"]
        traces = self.f.files.get("traces")
        tilt = self.f.config.engine.fall.fall_tilt_rad if self.f.config else _fall_tilt()
        causes = analysis.fall_causes(m, traces, tilt)
        label = f"rollout ({s.get('controller')} on {s.get('terrain')})"
        self.folder_impacts = {label: _bw(m["impact_peak_n"][~m["diverged"].astype(bool)], self.weight_n)}
        self.folder_falls = (label, causes, m)

    def sweep_summary(self):
        from bhr6p_jax import tune

        rows = tune.rank(self.f.files["rows"])
        params = self.f.files["sweep.yaml"].get("parameters") or {}
        head = self.f.files["columns"]
        columns = [c for c in head[1:head.index("fall_rate")]] if "fall_rate" in head else []
        self.page.h2("Sweep")
        self.page.p(f"{len(rows)} candidates, each on {self.f.files['sweep.yaml'].get('worlds')} worlds of "
                    f"{self.f.files['sweep.yaml'].get('seconds')} s on {self.f.files['sweep.yaml'].get('terrain')}; "
                    "score = weighted p95 impact peak (body weights) + weighted share of worlds that fell or "
                    "diverged; lower is better.")
        top = rows[:5]
        self.page.table(["rank", "candidate", "score", "fall rate", "diverged", "impact p95 [body weights]",
                         "feasible", *columns],
                        [[i + 1, r["candidate"], r["score"], r["fall_rate"], r["diverged"], r["impact_peak_bw_p95"],
                          r["feasible"], *(r[c] for c in columns)] for i, r in enumerate(top)])
        self.data["summary"] = {"candidates": len(rows), "best": dict(top[0]) if top else None, "top": top}
        self.folder_impacts = {"sweep candidates (p95 of each)": np.array([r["impact_peak_bw_p95"] for r in rows])}
        self.folder_falls = None
        self.after_envelope.append(lambda: self._sweep_analysis(rows, columns, params))

    def _sweep_analysis(self, rows, columns, params):
        log = {c: _is_log(params, c) for c in columns}
        sens = []
        for c in columns:
            x = np.array([r[c] for r in rows])
            sens.append({
                "parameter": c,
                "spearman_score": analysis.spearman(x, [r["score"] for r in rows]),
                "spearman_impact_p95": analysis.spearman(x, [r["impact_peak_bw_p95"] for r in rows]),
                "spearman_fall_rate": analysis.spearman(x, [r["fall_rate"] + r["diverged"] for r in rows]),
            })
        self.page.h2("Sensitivity")
        if columns:
            from bhr6p_jax.report import plots

            path = self.png("sensitivity")
            plots.sensitivity(rows, columns, log, path)
            self.page.image(path, "sensitivity", "Score of every candidate against each parameter "
                            "(log axes where the sweep samples the log).")
            self.page.table(("parameter", "Spearman: score", "impact p95", "fall rate"),
                            [(s["parameter"], s["spearman_score"], s["spearman_impact_p95"], s["spearman_fall_rate"])
                             for s in sens])
        else:
            self.note("results.csv names no parameter columns: no sensitivity plot")
        fail = np.array([r["fall_rate"] + r["diverged"] for r in rows])
        impact = np.array([r["impact_peak_bw_p95"] for r in rows])
        front = analysis.pareto_front(fail, impact)
        self.page.h2("Pareto front: impact peak against fall rate")
        from bhr6p_jax.report import plots

        path = self.png("pareto")
        plots.pareto(rows, front, path)
        self.page.image(path, "Pareto front", "Candidates not bettered in both p95 impact peak and fall rate.")
        pareto = [{"candidate": rows[i]["candidate"], "fall_rate": float(fail[i]),
                   "impact_peak_bw_p95": float(impact[i]), "parameters": {c: rows[i][c] for c in columns}}
                  for i in front]
        self.page.table(("candidate", "fall rate", "impact p95 [body weights]"),
                        [(p["candidate"], p["fall_rate"], p["impact_peak_bw_p95"]) for p in pareto])
        self.data["sensitivity"] = sens
        self.data["pareto"] = pareto

    def tune_summary(self):
        cols = self.f.files["learning_curve"]
        self.page.h2("Tuning")
        summary = self.f.files.get("summary.json")
        if isinstance(summary, dict):
            flat = {k: v for k, v in summary.items() if isinstance(v, (int, float, str, bool)) or v is None}
            self.page.table(("quantity", "value"), list(flat.items()))
            # Entries that are metric sets (held-out before and after, the equal-budget baselines).
            keys = ("fall_rate", "diverged", "impact_peak_bw_p95", "score")
            sets = {k: v for k, v in summary.items() if isinstance(v, dict) and any(x in v for x in keys)}
            if sets:
                self.page.table(("metrics of", "fall rate", "diverged", "impact p95 [body weights]", "score"),
                                [(k, *(v.get(x) for x in keys)) for k, v in sets.items()])
        else:
            self.note("summary.json is missing or not a mapping")
        self.data["summary"] = summary if isinstance(summary, dict) else None
        self.folder_impacts, self.folder_falls = {}, None
        self.after_envelope.append(lambda: self._learning_curves(cols))

    def _learning_curves(self, cols):
        from bhr6p_jax.report import plots

        self.page.h2("Learning curves")
        if "iteration" in cols:
            x_name = "iteration"
        else:
            x_name = "row"
            cols = {"row": np.arange(len(next(iter(cols.values())))), **cols}
            self.note("learning_curve.csv has no iteration column: its rows are plotted in order")
        if "loss" not in cols:
            self.note("learning_curve.csv has no loss column")
        path = self.png("learning_curves")
        plots.learning_curves(cols, x_name, path)
        self.page.image(path, "learning curves", f"Every numeric column of learning_curve.csv against {x_name}.")
        curve = {}
        for k, v in cols.items():
            if k == x_name:
                continue
            finite = v[np.isfinite(v)]
            curve[k] = {"first": float(finite[0]) if finite.size else None,
                        "last": float(finite[-1]) if finite.size else None,
                        "min": float(finite.min()) if finite.size else None}
        self.page.table(("column", "first", "last", "min"),
                        [(k, v["first"], v["last"], v["min"]) for k, v in curve.items()])
        self.data["learning_curve"] = {"x": x_name, "points": int(cols[x_name].size), "columns": curve}

    def reproduce_summary(self):
        results = self.f.files["results.json"]
        self.page.h2("Reproduced experiments")
        # ``paper_controller``: the ``paper`` controller's numbers (absent from older folders).
        cols = ("paper", "ours", "paper_controller", "baseline")
        self.page.table(("experiment", "paper", "ours (hierarchical)", "paper controller", "baseline", "reached"),
                        [(k, *(v.get(c) for c in cols), v.get("reached")) for k, v in results.items()])
        self.after_envelope.append(self._reproduce_figures)
        self.data["summary"] = {k: {x: v.get(x) for x in (*cols, "unit", "reached", "values")}
                                for k, v in results.items()}
        self.folder_impacts, self.folder_falls = {}, None

    def _reproduce_figures(self):
        self.page.h2("The experiments' figures")
        for name in self.f.files["pngs"]:
            self.page.image(self.f.path / name, name, f"{name} from the reproduce folder")
        if not self.f.files["pngs"]:
            self.note("the reproduce folder holds no PNG figures")

    # -- envelope --------------------------------------------------------------------------------

    def envelope(self):
        from bhr6p_jax.report import plots
        from bhr6p_jax.sim import engine

        self.env = None
        self.page.h2("Robustness envelope")
        if self.opts.run_envelope is None:
            self.note("the robustness envelope was skipped (--no-envelope)")
            self.data["envelope"] = None
            return
        res = self.opts.run_envelope(self.f, show_progress=self.show)
        self.env = res
        sets, opt, heading, stabilizer = res.sets, res.options, res.heading, res.stabilizer
        labels = [s.label for s in sets]
        stabilized = [s.label for s in sets if s.controller in engine.STABILIZED_CONTROLLERS]
        path = self.png("envelope")
        plots.envelope(res.table, res.axes, labels, path, res.success_rate)
        self.page.p(
            f"{len(labels)} parameter sets x {len(res.axes)} axes; {opt.rounds} search round(s) of {opt.levels} "
            f"levels x {opt.worlds} world(s), {opt.seconds:g} s each, terrain axes at {res.nominal_speed_kmh:g} km/h. "
            f"A level passes with >= {res.success_rate:.0%} of its worlds standing"
            + (" (with fewer than 20 worlds per level: all of them)." if opt.worlds * opt.rounds < 20 else ".")
            + _loops_text(stabilized, stabilizer, heading))
        self.page.image(path, "robustness envelope",
                        "Success rate (neither fallen nor diverged) against difficulty; dashed: the envelope's edge. "
                        "The curves are offset slightly in y so that coinciding ones stay visible.")
        rows = []
        for ai, a in enumerate(res.axes):
            row = [f"{a.label} [{a.unit}]"]
            for label in labels:
                r = next(x for x in res.table if x["set"] == label and x["axis"] == a.name)
                row.append(_edge_text(r, a))
            rows.append(row)
        self.page.table(["largest level at >= 95 % success", *labels], rows)
        self.data["envelope"] = {
            "success_rate": res.success_rate,
            "options": dataclasses.asdict(opt),
            "heading": dataclasses.asdict(heading) if heading is not None else None,
            "stabilizer": dataclasses.asdict(stabilizer) if stabilizer is not None else None,
            "stabilized_sets": stabilized,
            "nominal_speed_kmh": res.nominal_speed_kmh,
            "sets": [{"label": s.label, "controller": s.controller, "overrides": s.overrides_dict} for s in sets],
            "axes": [dataclasses.asdict(a) for a in res.axes],
            "table": res.table,
            "worlds": int(sum(r.level.size for r in res.rounds)),
            "compile_s": res.compile_s,
            "run_s": res.run_s,
        }

    # -- impacts and falls -----------------------------------------------------------------------

    def impacts_and_falls(self):
        from bhr6p_jax.report import plots

        groups = dict(getattr(self, "folder_impacts", {}))
        tilt = _fall_tilt()
        causes: dict[str, dict] = {}
        times: dict[str, np.ndarray] = {}
        worlds: dict[str, int] = {}
        if getattr(self, "folder_falls", None):
            label, c, m = self.folder_falls
            causes[label], worlds[label] = analysis.cause_counts(c), len(c)
            times[label] = m["fall_time_s"][m["fallen"].astype(bool) & ~m["diverged"].astype(bool)]
        self.env_causes = None
        if self.env is not None:
            w = self.env.worlds()
            all_causes = []
            for r in self.env.rounds:
                all_causes += analysis.fall_causes(r.metrics, r.traces, tilt)
            self.env_causes = all_causes
            for si, s in enumerate(self.env.sets):
                sel = (w["set_idx"] == si)
                ok = sel & ~w["diverged"]
                groups[f"envelope: {s.label}"] = _bw(w["impact_peak_n"][ok], self.weight_n)
                key = f"envelope: {s.label}"
                cs = [c for c, keep in zip(all_causes, sel) if keep]
                causes[key], worlds[key] = analysis.cause_counts(cs), int(sel.sum())
                times[key] = w["fall_time_s"][sel & w["fallen"] & ~w["diverged"]]
        self.page.h2("Impact peaks")
        if groups:
            path = self.png("impact_peaks")
            plots.impact_peaks(groups, path, "Peak vertical foot force per world")
            self.page.image(path, "impact peaks", "Boxes: quartiles, whiskers 5-95 %; one dot per world (per "
                            "candidate for a sweep). Envelope worlds pool every axis and level.")
            self.page.table(("group", "median", "p95", "max", "worlds"),
                            [(k, *(_g(analysis.stats(v), x) for x in ("median", "p95", "max", "count")))
                             for k, v in groups.items()])
        else:
            self.note("no impact peaks to show: the folder has none and the envelope was skipped")
        self.data["impact_peak_body_weights"] = {k: analysis.stats(v) for k, v in groups.items()}
        self.page.h2("Falls")
        if worlds:
            spans = [float(np.max(t[np.isfinite(t)])) for t in times.values() if np.isfinite(t).any()]
            if self.env is not None:
                spans.append(self.env.options.seconds)
            if getattr(self, "folder_falls", None) and self.f.config is not None:
                spans.append(self.f.config.run.seconds)
            horizon = max(spans, default=1.0)
            path = self.png("falls")
            plots.falls(causes, times, worlds, path, horizon)
            self.page.image(path, "fall causes and times", "Cause: the direction the trunk tipped over at the "
                            "fall, collapse (pelvis sank, trunk upright) or diverged physics.")
            self.page.table(("group", "worlds", "fell", "causes", "median time of fall [s]"),
                            [(k, worlds[k], sum(causes[k].values()),
                              ", ".join(f"{c} {n}" for c, n in causes[k].items()) or "-",
                              _g(analysis.stats(times[k]), "median")) for k in worlds])
        else:
            self.note("no fall data: the folder has no per-world outcomes and the envelope was skipped")
        self.data["falls"] = {k: {"worlds": worlds[k], "causes": causes[k], "fall_time_s": analysis.stats(times[k])}
                              for k in worlds}

    # -- traces and snapshots --------------------------------------------------------------------

    def traces_and_snapshots(self):
        from bhr6p_jax.report import plots

        self.page.h2("Traces of a typical and of the worst world")
        source = self._trace_source()
        if source is None:
            self.data["traces"] = None
            self.page.h2("Snapshots")
            self.data["snapshots"] = {"rendered": False, "reason": "no traces"}
            return
        tr, m, picks, describe, model_for = source
        self.data["traces"] = {}
        for role in ("typical", "worst"):
            w = picks[role]
            title = f"{role} world: {describe(w)}"
            path = self.png(f"traces_{role}")
            plots.traces(tr, w, title, path, float(m["fall_time_s"][w]) if m["fallen"][w] else math.inf)
            self.page.image(path, f"traces of the {role} world", title)
            self.data["traces"][role] = {"world": int(w), "description": describe(w),
                                         "fallen": bool(m["fallen"][w]),
                                         "fall_time_s": float(m["fall_time_s"][w]) if m["fallen"][w] else None,
                                         "impact_peak_n": float(m["impact_peak_n"][w])}
        self.page.h2("Snapshots")
        if not self.opts.snapshots:
            self.note("snapshots were skipped (--no-snapshots)")
            self.data["snapshots"] = {"rendered": False, "reason": "skipped (--no-snapshots)"}
            return
        from bhr6p_jax.report import snapshots

        w = picks["worst"]
        fall_t = float(m["fall_time_s"][w]) if m["fallen"][w] else math.inf
        samples = snapshots.frame_times(np.asarray(tr["time_s"][w]), fall_t)
        try:
            model, mocap = model_for(w, np.asarray(tr["time_s"][w])[samples])
        except folder_lib.ConfigError as err:
            model, mocap, reason = None, None, f"the world's terrain cannot be rebuilt: {err}"
        images = None
        if model is not None:
            qpos = snapshots.poses(model, tr, w, samples)
            images, reason = snapshots.render(model, qpos, snapshots.lookat(tr, w, samples), *(mocap or (None, None)))
        times = np.asarray(tr["time_s"][w])[samples]
        if images is None:
            self.note(f"snapshots not rendered: {reason}")
            self.data["snapshots"] = {"rendered": False, "reason": reason}
            return
        path = self.png("snapshots")
        title = f"worst world: {describe(w)}"
        plots.snapshots(images, times, title, path)
        legs = ("legs as measured" if "joint_pos_rad" in tr else
                "legs drawn at their joint references (the servos track them closely)")
        self.page.image(path, "snapshots of the worst world", f"{title}; {legs}.")
        self.data["snapshots"] = {"rendered": True, "world": int(w), "times_s": times.tolist()}
        self._clip(tr, m, w, model_for, title, legs)

    def _clip(self, tr, m, w, model_for, title, legs):
        """An animated GIF of the worst world's last seconds, the fall marked (one more render)."""
        from bhr6p_jax.report import video

        fall_t = float(m["fall_time_s"][w]) if m["fallen"][w] else math.inf
        time_s = np.asarray(tr["time_s"][w])
        samples = video.clip_samples(time_s, fall_t)
        try:
            model, mocap = model_for(w, time_s[samples])
        except folder_lib.ConfigError as err:
            self.note(f"clip not rendered: the world's terrain cannot be rebuilt: {err}")
            return
        frames, reason = video.render_frames(model, mocap, tr, m, w, samples, f"world {w}",
                                             video.CLIP_WIDTH, video.CLIP_HEIGHT)
        if frames is None:
            self.note(f"clip not rendered: {reason}")
            return
        path = self.out.with_name(f"{self.out.stem}_clip.gif")
        video.write(frames, video.CLIP_FPS, path)
        self.data["figures"].append(path.name)
        t0, t1 = float(time_s[samples[0]]), float(time_s[samples[-1]])
        self.page.image(path, "the worst world, animated",
                        f"{title}: {t0:.1f}-{t1:.1f} s at {video.CLIP_FPS:g} frames per second, red from the fall "
                        f"on; {legs} (bhr6p render makes a longer video).")
        self.data["clip"] = {"world": int(w), "from_s": t0, "to_s": t1, "frames": int(frames.shape[0])}

    def _trace_source(self):
        f = self.f
        if f.kind == "rollout":
            tr = f.files.get("traces")
            if tr is None:
                self.note("the rollout has no traces.npz (run it with --out, which traces): no traces or snapshots")
                return None
            m = f.files["metrics"]
            typical, worst = analysis.typical_and_worst(m)
            cfg = f.config

            def describe(w):
                return (f"world {w} of the rollout ({cfg.run.controller if cfg else '?'} on "
                        f"{cfg.run.terrain if cfg else '?'})" + _outcome(m, w))

            return tr, m, {"typical": typical, "worst": worst}, describe, lambda w, t: snapshots.rollout_model(cfg, w, t)
        if self.env is None:
            self.note("traces and snapshots come from the envelope's worlds for this folder kind; "
                      "the envelope was skipped")
            return None
        env = self.env
        w = env.worlds()
        # Traces of the first set (the folder's own parameters, else the paper's).
        tr = {k: np.concatenate([r.traces[k] for r in env.rounds]) for k in env.rounds[0].traces}
        cand = np.nonzero(w["set_idx"] == 0)[0]
        axes = env.axes
        frac = np.array([(w["level"][i] - axes[w["axis_idx"][i]].easy)
                         / (axes[w["axis_idx"][i]].hard - axes[w["axis_idx"][i]].easy) for i in cand])
        typical, worst = analysis.typical_and_worst(w, cand, frac)

        def describe(i):
            a = axes[w["axis_idx"][i]]
            return (f"envelope, {env.sets[0].label}, {a.label} {w['level'][i]:.3g} {a.unit}" + _outcome(w, i))

        def model_for(i, times):
            return env.world_model(i), None

        return tr, w, {"typical": typical, "worst": worst}, describe, model_for

    def write(self) -> dict:
        from bhr6p_jax._io import atomic_write, jsonable

        atomic_write(self.out, self.page.render().encode())
        data = jsonable(self.data)
        atomic_write(self.out.with_suffix(".json"), json.dumps(data, indent=2).encode())
        return data


def _weight_n() -> float:
    from bhr6p_jax.sim.runner import weight_n

    return weight_n()


def _fall_tilt() -> float:
    from bhr6p_jax.metrics import FallCriteria

    return FallCriteria().fall_tilt_rad


def _bw(force_n, weight_n: float) -> np.ndarray:
    return np.asarray(force_n, np.float64) / weight_n


def _g(d: dict | None, key: str):
    return None if d is None else d[key]


def _is_log(params: dict, column: str) -> bool:
    item = params.get(column, params.get(column.split("[")[0]))
    return isinstance(item, dict) and item.get("scale") == "log"


def _loops_text(stabilized: list[str], stabilizer, heading) -> str:
    """Which sets walk with the engine's loops beyond the paper, which run for ``hierarchical``
    alone (``engine.for_controller``); ``None`` configs are a rollout's defaults."""
    from bhr6p_jax.sim import engine

    default = engine.EngineConfig()
    stabilizer = default.stabilizer if stabilizer is None else stabilizer
    heading = default.heading if heading is None else heading
    loops = []
    if stabilizer.on:
        loops.append("stabilizer (engine.stabilizer)")
    if heading.on:
        loops.append(f"heading hold ({heading.gain_per_s:g} per second)")
    if not stabilized or not loops:
        return " No set walks with the stabilizer or the heading hold."
    return (f" With the folder's {' and '.join(loops)}: {', '.join(stabilized)}; the other sets walk without "
            "(the paper's hierarchy and the baselines as printed).")


def _edge_text(row: dict, axis) -> str:
    if row["edge"] is None:
        return f"below {row['levels'][0]:.3g} (fails the easiest)"
    text = f"{row['edge']:.3g}"
    if row["first_fail"] is None:
        return f">= {text} (none failed)"
    return f"{text} (fails at {row['first_fail']:.3g})"


def _outcome(m, w) -> str:
    if m["diverged"][w]:
        return ", diverged"
    if m["fallen"][w]:
        return f", fell at {float(m['fall_time_s'][w]):.2f} s"
    return f", stood, impact peak {float(m['impact_peak_n'][w]):.0f} N"


def build(path: Path, out: Path | None = None, opts: Options = Options(), show_progress: bool = True) -> dict:
    """Write the report of the results folder ``path``; returns the JSON summary.

    ``out`` is the HTML file (default ``path/report.html``); the PNGs go beside it as
    ``<stem>_<figure>.png`` and the JSON summary as ``<stem>.json``.
    """
    t0 = time.perf_counter()
    f = folder_lib.load(Path(path))
    out = Path(out) if out is not None else f.path / "report.html"
    if out.suffix.lower() not in (".html", ".htm"):
        raise folder_lib.ReportError(f"--out: expected a file name ending in .html, got {out.name}")
    out.parent.mkdir(parents=True, exist_ok=True)
    r = _Report(f, out, opts, show_progress)
    for n in f.notes:
        r.page.note(n)
    r.page.p(f"{f.kind} folder {f.path}; generated {time.strftime('%Y-%m-%d %H:%M:%S')}", cls="meta")
    {"rollout": r.rollout_summary, "sweep": r.sweep_summary, "tune": r.tune_summary,
     "reproduce": r.reproduce_summary}[f.kind]()
    r.envelope()
    for section in r.after_envelope:
        section()
    r.impacts_and_falls()
    r.traces_and_snapshots()
    r.data["wall_s"] = time.perf_counter() - t0
    r.page.p(f"report built in {r.data['wall_s']:.1f} s", cls="meta")
    r.data["html"] = out.name
    return r.write()


def format_summary(data: dict) -> str:
    """A few lines for the terminal: where the report is and the envelope's edges."""
    lines = [f"{data['kind']} report: {data['html']} ({len(data['figures'])} figures, {data['wall_s']:.1f} s)"]
    env = data.get("envelope")
    if env:
        axes = {a["name"]: a for a in env["axes"]}
        sets = [s["label"] for s in env["sets"]]
        width = max(len(a) for a in axes) + 2
        lines.append("largest level at >= 95 % success:".ljust(width) + "  ".join(f"{s:>18}" for s in sets))
        for name in axes:
            cells = []
            for s in sets:
                row = next(x for x in env["table"] if x["set"] == s and x["axis"] == name)
                cells.append(f"{'-' if row['edge'] is None else format(row['edge'], '.3g'):>18}")
            lines.append(f"  {name}".ljust(width) + "  ".join(cells))
    for n in data["notes"]:
        lines.append(f"note: {n}")
    return "\n".join(lines)
