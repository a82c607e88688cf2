"""The report's figures (matplotlib, Agg): each function draws one PNG file and returns nothing."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from bhr6p_jax.plotting import pyplot as _plt

DPI = 100
SET_STYLES = ("-o", "--s", "-.^", ":v", "-D", "--x")
SET_OFFSET = 0.015


def _save(fig, path: Path):
    plt = _plt()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)


def _grid(n: int, cols: int):
    plt = _plt()
    rows = max(1, math.ceil(n / cols))
    cols = min(cols, max(n, 1))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.9 * rows), squeeze=False)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    return fig, axes.ravel()


def envelope(table: Sequence[dict], axes: Sequence, sets: Sequence[str], path: Path, rate: float):
    """Success rate against each axis's difficulty, per parameter set; the edge as a dashed line."""
    fig, panels = _grid(len(axes), 3)
    for ax, axis in zip(panels, axes):
        for i, label in enumerate(sets):
            row = next(r for r in table if r["set"] == label and r["axis"] == axis.name)
            lv = np.asarray(row["levels"])
            sr = np.asarray(row["survived"]) / np.maximum(np.asarray(row["worlds"]), 1)
            # A small offset per set keeps coinciding curves visible.
            shift = (i - 0.5 * (len(sets) - 1)) * SET_OFFSET
            line, = ax.plot(lv, sr + shift, SET_STYLES[i % len(SET_STYLES)], ms=4, lw=1.2, label=label)
            if row["edge"] is not None:
                ax.axvline(row["edge"], color=line.get_color(), ls="--", lw=0.8, alpha=0.7)
        ax.axhline(rate, color="0.5", lw=0.6, ls=":")
        ax.set_xlim(axis.easy, axis.hard)
        ax.set_ylim(-0.07, 1.07)
        ax.set_xlabel(f"{axis.label} [{axis.unit}]")
        ax.set_ylabel("success rate")
    panels[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(f"Robustness envelope (dashed: largest level with >= {rate:.0%} success)", fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def impact_peaks(groups: Mapping[str, np.ndarray], path: Path, title: str):
    """Distributions of peak vertical foot force (body weights), one box per group."""
    plt = _plt()
    labels = [k for k, v in groups.items() if np.isfinite(v).any()]
    fig, ax = plt.subplots(figsize=(max(4.5, 1.4 * len(labels) + 1.5), 3.4))
    data = [np.asarray(groups[k], np.float64)[np.isfinite(groups[k])] for k in labels]
    if data:
        ax.boxplot(data, whis=(5, 95), showfliers=False)
        ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8, rotation=10)
        rng = np.random.default_rng(0)
        for i, d in enumerate(data, 1):
            ax.plot(i + 0.12 * rng.standard_normal(d.size).clip(-2, 2), d, ".", ms=3, alpha=0.5, color="C0")
    ax.set_ylabel("impact peak [body weights]")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def falls(causes: Mapping[str, Mapping[str, int]], times: Mapping[str, np.ndarray], worlds: Mapping[str, int],
          path: Path, horizon_s: float):
    """Fall causes (stacked bars, fraction of worlds) and the times of the falls."""
    from bhr6p_jax.report.analysis import CAUSES

    plt = _plt()
    labels = list(worlds)
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(10, 3.4))
    bottom = np.zeros(len(labels))
    for c in CAUSES:
        frac = np.array([causes[k].get(c, 0) / max(worlds[k], 1) for k in labels])
        if frac.any():
            a0.bar(range(len(labels)), frac, bottom=bottom, label=c)
            bottom += frac
    a0.set_xticks(range(len(labels)), labels, fontsize=8, rotation=10)
    a0.set_ylabel("fraction of worlds that fell")
    a0.set_ylim(0, max(1e-3, bottom.max()) * 1.15)
    if bottom.any():
        a0.legend(fontsize=7, title="cause", title_fontsize=7)
    else:
        a0.text(0.5, 0.5, "no falls", ha="center", va="center", transform=a0.transAxes)
    a0.set_title("fall causes", fontsize=10)
    bins = np.linspace(0.0, horizon_s, 21)
    any_t = False
    for i, k in enumerate(labels):
        t = np.asarray(times.get(k, []), np.float64)
        t = t[np.isfinite(t)]
        if t.size:
            any_t = True
            a1.hist(t, bins=bins, histtype="step", lw=1.4, label=f"{k} ({t.size})")
    if any_t:
        a1.legend(fontsize=7)
    else:
        a1.text(0.5, 0.5, "no falls", ha="center", va="center", transform=a1.transAxes)
    a1.set_xlabel("time of fall [s]")
    a1.set_ylabel("worlds")
    a1.set_title("times of the falls", fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def sensitivity(rows: Sequence[dict], columns: Sequence[str], log_scale: Mapping[str, bool], path: Path):
    """The objective (score) against each swept parameter; infeasible candidates hollow."""
    fig, panels = _grid(len(columns), 3)
    score = np.array([r["score"] for r in rows], np.float64)
    feasible = np.array([r["feasible"] for r in rows], bool)
    best = int(np.nanargmin(np.where(feasible & np.isfinite(score), score, np.inf))) if feasible.any() else None
    for ax, c in zip(panels, columns):
        x = np.array([r[c] for r in rows], np.float64)
        ax.plot(x[feasible], score[feasible], "o", ms=4, color="C0", label="feasible")
        ax.plot(x[~feasible], score[~feasible], "o", ms=4, mfc="none", color="C3", label="infeasible")
        if best is not None:
            ax.plot(x[best], score[best], "*", ms=11, color="C1", label="best")
        if log_scale.get(c):
            from matplotlib.ticker import NullFormatter

            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(c, fontsize=8)
        ax.set_ylabel("score (lower is better)")
    if columns:
        panels[0].legend(fontsize=7)
    fig.suptitle("Sensitivity of the objective to each parameter", fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def pareto(rows: Sequence[dict], front: np.ndarray, path: Path):
    """p95 impact peak against the fall rate (falls + divergences); the non-dominated front."""
    plt = _plt()
    fail = np.array([r["fall_rate"] + r["diverged"] for r in rows], np.float64)
    impact = np.array([r["impact_peak_bw_p95"] for r in rows], np.float64)
    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    ax.plot(fail, impact, "o", ms=4, color="0.6", label="candidates")
    if front.size:
        ax.plot(fail[front], impact[front], "-o", ms=5, color="C3", label="Pareto front")
        for i in front:
            ax.annotate(str(rows[i]["candidate"]), (fail[i], impact[i]), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
    ax.set_xlim(-0.02, max(0.1, 1.1 * float(np.nanmax(fail, initial=0.0))))
    ax.set_xlabel("fall rate (falls + diverged)")
    ax.set_ylabel("impact peak p95 [body weights]")
    ax.set_title("Impact peak against fall rate", fontsize=10)
    ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, path)


def learning_curves(columns: Mapping[str, np.ndarray], x_name: str, path: Path):
    """Every numeric column of a learning curve against ``x_name``."""
    x = columns[x_name]
    names = [k for k in columns if k != x_name]
    fig, panels = _grid(len(names), 3)
    for ax, k in zip(panels, names):
        y = columns[k]
        ax.plot(x, y, "-o", ms=2.5, lw=1.2)
        finite = y[np.isfinite(y)]
        if finite.size and finite.min() > 0 and finite.max() / finite.min() > 100:
            ax.set_yscale("log")
        ax.set_xlabel(x_name)
        ax.set_ylabel(k, fontsize=8)
    fig.suptitle("Learning curves", fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def traces(tr: Mapping[str, np.ndarray], world: int, title: str, path: Path, fall_time_s: float = math.inf):
    """One world's traces: foot forces, ZMP, K_H, DSD and VSA adjustments, balance angles."""
    plt = _plt()
    t = np.asarray(tr["time_s"][world])
    has_info = "k_h" in tr and np.any(tr["k_h"][world] != 0)
    n = 6 if has_info else 3
    fig, ax = plt.subplots(n, 1, figsize=(8.5, 1.65 * n + 0.6), sharex=True)
    legs = ("left", "right")
    color = ("C0", "C1")  # per leg; line style per quantity
    for leg in range(2):
        ax[0].plot(t, tr["wrench"][world, :, leg, 0], color=color[leg], lw=0.9, label=f"{legs[leg]} measured")
        ax[0].plot(t, tr["wrench_des"][world, :, leg, 0], "--", color=color[leg], lw=0.8,
                   label=f"{legs[leg]} desired")
    ax[0].set_ylabel("foot Fz [N]")
    ax[0].legend(fontsize=6, ncol=4)
    for j, name in enumerate("xy"):
        ax[1].plot(t, tr["zmp_m"][world, :, j], color=f"C{2 + j}", lw=0.9, label=f"measured {name}")
        ax[1].plot(t, tr["zmp_des_on_feet_m"][world, :, j], "--", color=f"C{2 + j}", lw=0.8,
                   label=f"planned {name}, on the feet")
    ax[1].set_ylabel("ZMP [m]")
    ax[1].legend(fontsize=6, ncol=4)
    for leg in range(2):
        ax[2].plot(t, 1e3 * tr["adjustment"][world, :, leg, 0], color=color[leg], lw=0.9, label=f"{legs[leg]} dz")
    ax[2].set_ylabel("ankle dz [mm]")
    ax[2].legend(fontsize=6, ncol=2)
    if has_info:
        for leg in range(2):
            ax[3].plot(t, tr["k_h"][world, :, leg], color=color[leg], lw=0.9, label=f"K_H {legs[leg]}")
        ax[3].set_ylabel("K_H")
        ax[3].set_ylim(-0.05, 1.05)
        ax[3].legend(fontsize=6, ncol=2)
        for leg in range(2):
            for key, style in (("holding", "-"), ("compliance", "--"), ("vsa", ":")):
                ax[4].plot(t, 1e3 * tr[key][world, :, leg, 0], style, color=color[leg], lw=0.9,
                           label=f"{key} {legs[leg]}")
        ax[4].set_ylabel("DSD / VSA dz [mm]")
        ax[4].legend(fontsize=6, ncol=3)
        for leg in range(2):
            for j, (name, style) in ((1, ("pitch", "-")), (2, ("roll", "--"))):
                ax[5].plot(t, np.degrees(tr["balance"][world, :, leg, j]), style, color=color[leg], lw=0.9,
                           label=f"{name} {legs[leg]}")
        ax[5].set_ylabel("balance [deg]")
        ax[5].legend(fontsize=6, ncol=4)
    if np.isfinite(fall_time_s):
        for a in ax:
            a.axvline(fall_time_s, color="k", lw=0.8, ls=":")
    ax[-1].set_xlabel("time [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def snapshots(images: np.ndarray, times_s: Sequence[float], title: str, path: Path):
    plt = _plt()
    n = images.shape[0]
    fig, ax = plt.subplots(1, n, figsize=(2.6 * n, 2.4), squeeze=False)
    for a, img, t in zip(ax[0], images, times_s):
        a.imshow(img)
        a.set_title(f"t = {t:.2f} s", fontsize=8)
        a.axis("off")
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    _save(fig, path)
