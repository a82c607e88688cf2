"""PNG figures of the reproduced experiments, in the spirit of the paper's Figs. 9, 10, 12 and 14."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from bhr6p_jax.plotting import learning_curve  # noqa: F401  (re-exported: drawn by the tuner)
from bhr6p_jax.plotting import pyplot as _plt


def _foot_zmp_x(wrench):
    fz = np.maximum(wrench[..., 0], 20.0)
    return np.where(wrench[..., 0] > 20.0, -wrench[..., 1] / fz, np.nan)


def fig9(result: dict, path: Path):
    plt = _plt()
    c = result["curves"]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.semilogx(c["t_s"], c["dsd_m_per_n"] * 1e3, label="DSD (paper values)")
    ax.semilogx(c["t_s"], c["spring_damper_m_per_n"] * 1e3, "--", label="single spring-damper")
    ax.set_xlabel("time after a unit step force [s]")
    ax.set_ylabel("deflection [mm/N]")
    ax.set_title("Fig. 9: step response")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig10(result: dict, path: Path):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    styles = (("hierarchical", "-"), ("paper", "-."), ("spring_damper", "--"), ("position", ":"))
    for name, style in styles:
        res = result["results"][name]
        tr = res.traces
        # The hierarchy's first world (a typical landing), each baseline's hardest.
        w = int(np.argmax(res.metrics["impact_peak_n"])) if name not in ("hierarchical", "paper") else 0
        fz = tr["wrench"][w, :, :, 0].max(axis=-1)
        ax.plot(tr["time_s"][w], fz, style, label=f"{name} (world {w})")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("max vertical foot force [N]")
    ax.set_title("Fig. 10: landing on a stair at 4.09 km/h")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig12(result: dict, path: Path):
    plt = _plt()
    res = result["results"]["hierarchical"]
    tr = res.traces
    sign = res.terrain["sign"]
    fig, axes = plt.subplots(3, 2, figsize=(10, 7), sharex=True)
    for col, want in enumerate((1.0, -1.0)):
        idx = np.nonzero(sign == want)[0]
        if idx.size == 0:
            continue
        w = int(idx[0])
        t = tr["time_s"][w]
        alive = t < res.metrics["fall_time_s"][w]
        axes[0, col].plot(t[alive], 1e3 * _foot_zmp_x(tr["wrench"][w, :, 0])[alive])
        axes[0, col].set_ylabel("left-foot ZMP x [mm]")
        axes[0, col].set_title(("toe-up" if want > 0 else "toe-down") + f" tilt (world {w})")
        axes[1, col].plot(t[alive], np.degrees(tr["balance"][w, :, 0, 1])[alive], label="balance")
        axes[1, col].plot(t[alive], np.degrees(tr["compliance"][w, :, 0, 1])[alive], label="compliance")
        axes[1, col].set_ylabel("left ankle pitch [deg]")
        axes[1, col].legend()
        q = tr["pelvis_quat"][w]
        pitch = np.degrees(np.arcsin(np.clip(2 * (q[:, 0] * q[:, 2] - q[:, 3] * q[:, 1]), -1, 1)))
        axes[2, col].plot(t[alive], pitch[alive])
        axes[2, col].set_ylabel("trunk pitch [deg]")
        axes[2, col].set_xlabel("time [s]")
    fig.suptitle("Fig. 12: standing on a platform pitching at 5.73 deg/s")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table2(result: dict, path: Path):
    plt = _plt()
    res = result["results"]["hierarchical"]
    tr = res.traces
    w = 0
    t = tr["time_s"][w]
    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    x = tr["pelvis_pos_m"][w, :, 0]
    speed = np.gradient(x, t) * 3.6
    axes[0].plot(t, speed, lw=0.8)
    axes[0].axhline(4.09, color="k", ls="--", lw=0.8)
    axes[0].set_ylabel("forward speed [km/h]")
    for leg, name in enumerate(("left", "right")):
        axes[1].plot(t, tr["wrench"][w, :, leg, 0], lw=0.8, label=f"{name} measured")
        axes[1].plot(t, tr["wrench_des"][w, :, leg, 0], "--", lw=0.8, label=f"{name} desired")
    axes[1].set_ylabel("vertical foot force [N]")
    axes[1].legend(ncol=2, fontsize=8)
    axes[2].plot(t, tr["zmp_m"][w, :, 1], lw=0.8, label="measured")
    axes[2].plot(t, tr["zmp_des_on_feet_m"][w, :, 1], "--", lw=0.8, label="planned, on the feet")
    axes[2].set_ylabel("ZMP y [m]")
    axes[2].set_xlabel("time [s]")
    axes[2].legend()
    fig.suptitle("Table II / Fig. 14: 4.09 km/h over a mixed course (world 0)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


FIGURES = {"fig9": fig9, "fig10": fig10, "fig12": fig12, "table2": table2}


def save_all(results: dict, out_dir: Path) -> list[Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, res in results.items():
        path = out_dir / f"{name}.png"
        FIGURES[name](res, path)
        paths.append(path)
    return paths
