"""The paper's four experiments (SPEC section 6), each against the paper's number and the baselines.

* ``fig9``: step response of the passive DSD model against a single spring-damper with the same
  final value and the same time to half of it (the paper: DSD faster at first, slower later).
* ``fig10``: swing foot landing on a stair at speed (4.09 km/h; a 3.5-4.5 cm stair whose edge is
  drawn per world in 0.62-0.78 m, so the third footstep, the first at full length after the
  ramp-up, lands wholly on it while its toe may meet the edge during the swing; a 1.8 m top, whose
  down edge also lies between two footfalls): peak vertical foot force over the landing on the
  stair (:func:`stair_landing_window_s`; the landing foot's own and the whole course's peaks
  beside it), with the hierarchical controller against the single spring-damper
  admittance (the paper: -53.6 %, and the spring-damper robot falls) and pure position control.
* ``fig12``: standing on a platform that pitches at 5.73 deg/s, toe-up in half the worlds and
  toe-down in the other half: the tilt at which the robot falls, each direction (the paper
  survives -12.5 ... +8.3 deg).
* ``table2``: 4.09 km/h over randomized mixed courses with h = 4 cm, alpha = 5 deg, beta = 2 deg
  (Table II): the fall rate with a Wilson 95 % interval.

Every experiment is a batched rollout of :mod:`bhr6p_jax.sim.runner`; the numbers reported are the
true metrics.  Where the paper's figure is not reached the table says so with the measured value.

``ours`` and ``reached`` are those of ``hierarchical``, the default controller, which runs the
engine's loops beyond the paper (``engine.stabilizer``, ``engine.heading``).  Beside it,
``paper_controller`` gives the same numbers for ``paper``, the hierarchy as printed (the same
parameters without those loops), so that the table shows what the paper's method alone reaches.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from bhr6p_jax import config as config_lib
from bhr6p_jax.stats import wilson_interval
from bhr6p_jax.control import dsd, registry
from bhr6p_jax.planning import make_plan
from bhr6p_jax.robot import constants as rc
from bhr6p_jax.sim import runner

EXPERIMENTS = ("fig9", "fig10", "fig12", "table2")
COLUMNS = ("experiment", "paper", "ours", "paper_controller", "baseline", "reached")
"""The printed table's columns (``paper``: the paper's figure; ``paper_controller``: the
``paper`` controller's measurement)."""
PLATFORM_RATE_DEG_S = 5.73
PLATFORM_DELAY_S = 1.0
PLATFORM_MAX_DEG = 30.0
FIG10_TERRAIN = {
    "kind": "stairs",
    "height_m": [0.035, 0.045],
    "start_x_m": [0.62, 0.78],
    "length_m": 1.8,
    "steps": 1,
    "profile": "up_down",
}


def _cfg(base: config_lib.RunConfig, **run) -> config_lib.RunConfig:
    cfg = dataclasses.replace(base, run=dataclasses.replace(base.run, **run))
    if cfg.run.controller not in registry.HIERARCHY_NAMES:
        # Baselines run with their own parameters; a config tunes the hierarchy, of both
        # ``hierarchical`` and ``paper``, so that the two differ by the engine's loops alone.
        cfg = dataclasses.replace(cfg, controller={})
    return cfg


def _run(cfg, show_progress):
    result = runner.run(cfg, show_progress=show_progress)
    return result, runner.summarize(result)


def fig9(base, batch, show_progress, out_dir) -> dict:
    """Passive DSD (paper values) against a single spring-damper of equal final value and t50."""
    p = dsd.default_holding_params().z
    k1, d1, k2, d2 = (float(p.k1), float(p.d1), float(p.k2), float(p.d2))
    final = 1.0 / k1 + 1.0 / k2
    t = np.concatenate([np.linspace(0.0, 0.05, 501)[1:], np.geomspace(0.05, 1e4, 4000)])
    # Eq. (1) in closed form (dsd.dsd_step_response), in float64 for the 1e-5 fast part.
    e_dsd = (1 - np.exp(-k1 * t / d1)) / k1 + (1 - np.exp(-k2 * t / d2)) / k2
    t50 = float(np.interp(0.5, e_dsd / final, t))
    k_sd = 1.0 / final
    d_sd = k_sd * t50 / math.log(2.0)
    e_sd = (1 - np.exp(-k_sd * t / d_sd)) / k_sd

    def time_to(y, frac):
        return float(np.interp(frac, y / final, t))

    early_ratio = float(np.interp(0.005, t, e_dsd) / np.interp(0.005, t, e_sd))
    t90_dsd, t90_sd = time_to(e_dsd, 0.9), time_to(e_sd, 0.9)
    reached = early_ratio > 1.0 and t90_dsd > t90_sd
    return {
        "paper": "DSD faster at first, slower later",
        "ours": f"x{early_ratio:.1f} deflection at 5 ms; t90 {t90_dsd:.2f} s vs {t90_sd:.2f} s",
        "paper_controller": "the same (a model: no controller runs)",
        "baseline": "single spring-damper, same final value and t50",
        "unit": "",
        "reached": bool(reached),
        "values": {"early_ratio_5ms": early_ratio, "t90_dsd_s": t90_dsd, "t90_spring_damper_s": t90_sd,
                   "t50_s": t50},
        "curves": {"t_s": t, "dsd_m_per_n": e_dsd, "spring_damper_m_per_n": e_sd},
    }


def stair_landing_window_s(gait, seconds: float, edge_x_m: float) -> tuple[float, float, int]:
    """``(start, end, leg)`` of the landing onto Fig. 10's stair in the plan: the swing of the
    first foot planned wholly past ``edge_x_m`` (the stair's farthest edge) from its lift-off
    [s] to the end of the double support after its planned touchdown [s], and that foot: the
    landing (early, on a stair the foot cannot see) and the weight's transfer onto it, the event
    of the paper's figure.  The course's step down, which the paper's test has not, lies well
    after it."""
    plan = make_plan(gait, seconds)
    support = np.asarray(plan.support) > 0.5
    heel_x = np.asarray(plan.ankle_pos_m)[:, :, 0] + np.min(rc.SOLE_CORNERS_FOOT[:, :, 0], axis=1)
    t = np.asarray(plan.time_s)
    lands = [(i, leg) for leg in range(2) for i in np.flatnonzero(support[1:, leg] & ~support[:-1, leg]) + 1]
    on_top = sorted((i, leg) for i, leg in lands if heel_x[i, leg] > edge_x_m)
    if not on_top:
        raise ValueError(f"fig10: {seconds:.1f} s do not put a foot on the stair")
    i0, leg0 = on_top[0]
    lift0 = np.flatnonzero(support[:i0, leg0])[-1] + 1  # the swing onto the stair
    end = min(i0 + gait.n_double, len(t) - 1)
    return float(t[lift0]), float(t[end]), int(leg0)


def fig10(base, batch, show_progress, out_dir) -> dict:
    terrain = _write_terrain(out_dir, "fig10", FIG10_TERRAIN)
    common = dict(terrain=terrain, batch=batch, seconds=min(base.run.seconds, 5.0))
    gait = dataclasses.replace(base.gait, speed_kmh=4.09)
    *window, leg = stair_landing_window_s(gait, common["seconds"], max(FIG10_TERRAIN["start_x_m"]))
    cfg = dataclasses.replace(_cfg(base, **common), gait=gait,
                              engine=dataclasses.replace(base.engine, peak_window_s=tuple(window)))
    cfg = runner.with_trace_every(cfg, runner.DEFAULT_TRACE_EVERY)
    out = {}
    for name in ("hierarchical", "paper", "spring_damper", "position"):
        res, summ = _run(_cfg(cfg, controller=name), show_progress)
        out[name] = (res, summ)
    # The paper's Fig. 10 is the landing on the stair: the largest contact force of either foot
    # within the landing's window (SPEC: the peak vertical foot force, both controllers).  The
    # landing foot's own peak is reported beside it: the paper's text speaks of "the controlled
    # leg", but the spring-damper's landing foot here stays below the robot's weight as it
    # stumbles on its standing foot, so that peak alone would reward the stumble.  The whole
    # course's peak (the step down included, which the paper's test has not) is reported too.
    peak = {k: float(np.median(np.max(v[0].metrics["window_peak_fz_n"], axis=-1))) for k, v in out.items()}
    landing_peak = {k: float(np.median(v[0].metrics["window_peak_fz_n"][..., leg])) for k, v in out.items()}
    course_peak = {k: float(np.median(v[0].metrics["impact_peak_n"])) for k, v in out.items()}
    falls = {k: float(v[1]["fall_rate"]) for k, v in out.items()}
    reduction = {k: 100.0 * (1.0 - peak[k] / peak["spring_damper"]) for k in ("hierarchical", "paper")}
    reached = reduction["hierarchical"] >= 50.0 and falls["hierarchical"] == 0.0

    def text(k):
        return (f"{-reduction[k]:+.1f} % (median landing peak {peak[k]:.0f} N vs "
                f"{peak['spring_damper']:.0f} N; the landing foot's {landing_peak[k]:.0f} vs "
                f"{landing_peak['spring_damper']:.0f} N; whole course {course_peak[k]:.0f} vs "
                f"{course_peak['spring_damper']:.0f} N); falls {falls[k]:.0%}")

    return {
        "paper": "-53.6 % max contact force; spring-damper falls",
        "ours": text("hierarchical"),
        "paper_controller": text("paper"),
        "baseline": f"spring-damper falls {falls['spring_damper']:.0%}; position {peak['position']:.0f} N, "
        f"falls {falls['position']:.0%}",
        "unit": "% of peak vertical foot force",
        "reached": bool(reached),
        "values": {"peak_median_n": peak, "landing_foot_peak_median_n": landing_peak,
                   "course_peak_median_n": course_peak, "peak_window_s": list(window), "landing_leg": leg,
                   "fall_rate": falls, "reduction_pct": reduction["hierarchical"],
                   "paper_reduction_pct": reduction["paper"]},
        "results": {k: v[0] for k, v in out.items()},
    }


def _write_terrain(out_dir, name: str, spec: dict) -> str:
    """The experiment's terrain as a file beside its results (so the run can be repeated)."""
    path = Path(out_dir) / f"terrain_{name}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    return str(path)


def fig12(base, batch, show_progress, out_dir) -> dict:
    seconds = PLATFORM_DELAY_S + PLATFORM_MAX_DEG / PLATFORM_RATE_DEG_S + 1.0
    spec = {
        "kind": "platform",
        "rate_deg_s": PLATFORM_RATE_DEG_S,
        "delay_s": PLATFORM_DELAY_S,
        "segment_s": seconds,
        "directions": [1],
        "max_angle_deg": PLATFORM_MAX_DEG,
        "pivot_x_m": 0.0,
        "axis": "y",
        "mirror": "alternate",
    }
    gait = dataclasses.replace(base.gait, speed_kmh=0.0, stand_s=min(60.0, seconds + base.gait.preview_s + 1.0))
    cfg = dataclasses.replace(
        _cfg(base, terrain=_write_terrain(out_dir, "fig12", spec), batch=max(2, batch - batch % 2), seconds=seconds),
        gait=gait,
    )
    cfg = runner.with_trace_every(cfg, runner.DEFAULT_TRACE_EVERY)
    out = {}
    for name in ("hierarchical", "paper", "position"):
        res, summ = _run(_cfg(cfg, controller=name), show_progress)
        out[name] = res

    def survived(res):
        sign = res.terrain["sign"]
        fall_t = res.metrics["fall_time_s"]
        angle = np.where(np.isfinite(fall_t), (np.minimum(fall_t, seconds) - PLATFORM_DELAY_S) * PLATFORM_RATE_DEG_S,
                         np.minimum(seconds - PLATFORM_DELAY_S, PLATFORM_MAX_DEG / PLATFORM_RATE_DEG_S)
                         * PLATFORM_RATE_DEG_S)
        angle = np.clip(angle, 0.0, PLATFORM_MAX_DEG)
        up = float(np.min(angle[sign > 0])) if np.any(sign > 0) else float("nan")
        down = float(np.min(angle[sign < 0])) if np.any(sign < 0) else float("nan")
        return up, down

    up, down = survived(out["hierarchical"])
    up_paper, down_paper = survived(out["paper"])
    up_p, down_p = survived(out["position"])
    lo, hi = sorted([up, down])
    reached = lo >= 8.3 and hi >= 12.5
    return {
        "paper": "-12.5 ... +8.3 deg",
        "ours": f"toe-down -{down:.1f} ... toe-up +{up:.1f} deg",
        "paper_controller": f"toe-down -{down_paper:.1f} ... toe-up +{up_paper:.1f} deg",
        "baseline": f"position: -{down_p:.1f} ... +{up_p:.1f} deg",
        "unit": "deg of platform tilt survived (worst world)",
        "reached": bool(reached),
        "values": {"toe_up_deg": up, "toe_down_deg": down, "paper_toe_up_deg": up_paper,
                   "paper_toe_down_deg": down_paper, "position_toe_up_deg": up_p,
                   "position_toe_down_deg": down_p},
        "results": out,
    }


def table2(base, batch, show_progress, out_dir) -> dict:
    cfg = dataclasses.replace(
        _cfg(base, terrain="mixed", batch=batch, seconds=base.run.seconds),
        gait=dataclasses.replace(base.gait, speed_kmh=4.09),
    )
    cfg = runner.with_trace_every(cfg, runner.DEFAULT_TRACE_EVERY)
    out = {}
    for name in ("hierarchical", "paper", "position"):
        out[name] = _run(_cfg(cfg, controller=name), show_progress)

    def falls(summ):
        n, k = summ["worlds"], summ["falls"]
        lo, hi = wilson_interval(k, n)
        text = (f"fall rate {k}/{n} = {k / n:.1%} (95 % CI {lo:.1%}-{hi:.1%}), "
                f"{summ['speed_kmh'] or 0:.2f} km/h, ZMP RMS {1000 * (summ['zmp_rms_m'] or 0):.0f} mm")
        return n, k, (lo, hi), text

    summ = out["hierarchical"][1]
    n, k, (lo, hi), ours = falls(summ)
    summ_paper = out["paper"][1]
    n_paper, k_paper, ci_paper, paper_text = falls(summ_paper)
    pos = out["position"][1]
    return {
        "paper": "no fall at 4.09 km/h (h 4 cm, alpha 5 deg, beta 2 deg)",
        "ours": ours,
        "paper_controller": paper_text,
        "baseline": f"position: fall rate {pos['falls']}/{pos['worlds']}",
        "unit": "fall rate over randomized courses",
        "reached": bool(k / n <= 0.01) if n else False,
        "values": {"fall_rate": k / n if n else None, "ci95": [lo, hi], "worlds": n,
                   "speed_kmh": summ["speed_kmh"], "zmp_rms_m": summ["zmp_rms_m"],
                   "force_rms_n": summ["force_rms_n"],
                   "paper_fall_rate": k_paper / n_paper if n_paper else None, "paper_ci95": list(ci_paper),
                   "paper_speed_kmh": summ_paper["speed_kmh"], "paper_zmp_rms_m": summ_paper["zmp_rms_m"],
                   "paper_force_rms_n": summ_paper["force_rms_n"], "position_fall_rate": pos["fall_rate"]},
        "results": {k: v[0] for k, v in out.items()},
    }


RUNNERS: dict[str, Callable[..., dict]] = {"fig9": fig9, "fig10": fig10, "fig12": fig12, "table2": table2}


def run(which: str, base: config_lib.RunConfig, batch: int, out_dir, show_progress: bool = True) -> dict[str, dict]:
    names = EXPERIMENTS if which == "all" else (which,)
    return {name: RUNNERS[name](base, batch, show_progress, out_dir) for name in names}


def table_rows(results: dict[str, dict]) -> list[dict[str, Any]]:
    return [
        {"experiment": k, "paper": v["paper"], "ours": v["ours"], "paper_controller": v["paper_controller"],
         "baseline": v["baseline"], "unit": v["unit"], "reached": v["reached"]}
        for k, v in results.items()
    ]


def format_table(results: dict[str, dict]) -> str:
    rows = table_rows(results)
    cols = COLUMNS
    widths = {c: max(len(c), *(len(str(r[c])) for r in rows)) for c in cols}
    line = lambda r: "  ".join(str(r[c]).ljust(widths[c]) for c in cols)
    return "\n".join([line({c: c for c in cols}), line({c: "-" * widths[c] for c in cols})] + [line(r) for r in rows])
