"""What each part of a randomization does to the walk: one rollout per case, one JSON line each.

A case is a group of the preset's keys (``delays``, ``ft``, ``imu``, ``servo_gains``, ``masses``,
``friction``, ``joints``, ``encoders``), ``all`` (the whole preset), ``none``, ``no_delays``
(everything but the delays), or a YAML mapping of run-config sections, e.g.
``"{randomize: realistic, controller: {compliance.z.r: 10}}"``.

    python benchmarks/randomize_ablation.py --batch 16 --seconds 10 none delays no_delays all
    python benchmarks/randomize_ablation.py --terrain mixed all "{randomize: realistic, run: {controller: paper}}"
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
import yaml

from bhr6p_jax import runtime

# Before the imports below: importing the controllers starts JAX's backends, and XLA reads
# XLA_FLAGS (the CPU scheduler flag) only when they start.
runtime.configure_process()

from bhr6p_jax import config as config_lib  # noqa: E402
from bhr6p_jax.robot import constants as rc  # noqa: E402
from bhr6p_jax.sim import randomize, runner  # noqa: E402

GROUPS = {
    "delays": ("servo_delay_periods", "sensor_delay_periods"),
    "ft": ("ft_force_noise_n", "ft_torque_noise_nm", "ft_force_bias_n", "ft_torque_bias_nm", "ft_filter_s"),
    "imu": ("imu_attitude_noise_rad", "imu_attitude_bias_rad", "imu_rate_noise_rad_s", "imu_rate_bias_rad_s"),
    "servo_gains": ("servo_kp_scale", "servo_kv_scale"),
    "masses": ("mass_scale", "trunk_com_offset_m"),
    "friction": ("friction", "torsional_friction_m"),
    "joints": ("armature_scale", "joint_damping_scale"),
    "encoders": ("encoder_offset_rad",),
}


def case_data(case: str, preset: dict) -> dict:
    if case == "none":
        return {}
    if case == "all":
        return {"randomize": preset}
    if case == "no_delays":
        return {"randomize": {k: v for k, v in preset.items() if k not in GROUPS["delays"]}}
    if case in GROUPS:
        return {"randomize": {k: preset[k] for k in GROUPS[case] if k in preset}}
    data = yaml.safe_load(case)
    if not isinstance(data, dict):
        raise SystemExit(f"error: a case is a group name ({', '.join(GROUPS)}, all, none, no_delays) "
                         f"or a YAML mapping, got {case!r}")
    return data


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="+")
    ap.add_argument("--preset", default="realistic", help="the randomization whose keys the groups take")
    ap.add_argument("--terrain", default="flat")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=60000)
    args = ap.parse_args(argv)
    try:
        preset = randomize.to_mapping(randomize.load(args.preset))
        for case in args.cases:
            data = case_data(case, preset)
            run = {"terrain": args.terrain, "batch": args.batch, "seconds": args.seconds, "seed": args.seed,
                   **(data.get("run") or {})}
            cfg = config_lib.build({**data, "run": run})
            t0 = time.perf_counter()
            res = runner.run(cfg, show_progress=False)
            s = runner.summarize(res)
            peak = np.asarray(res.metrics["impact_peak_n"])
            print(json.dumps({
                "case": case, "terrain": cfg.run.terrain, "controller": cfg.run.controller, "worlds": args.batch,
                "seconds": args.seconds, "seed": args.seed, "falls": s["falls"] + s["diverged"],
                "impact_median_n": round(float(np.median(peak)), 1),
                "impact_p95_n": round(float(np.percentile(peak, 95)), 1),
                "impact_p95_bw": round(float(np.percentile(peak, 95)) / float(rc.ROBOT_WEIGHT_N), 3),
                "zmp_rms_mm": round(1e3 * s["zmp_rms_m"], 1) if s["zmp_rms_m"] is not None else None,
                "drift_max_m": s["lateral_drift_m"]["max"], "wall_s": round(time.perf_counter() - t0, 1),
            }), flush=True)
    except config_lib.ConfigError as err:
        raise SystemExit(f"error: {err}") from None


if __name__ == "__main__":
    main()
