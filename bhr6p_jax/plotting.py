"""Matplotlib (Agg) for every PNG the package draws, and the tuner's learning curve.

Here rather than in :mod:`bhr6p_jax.report`, so that the tuning layer draws its own figure
without importing the report layer above it; the reports import from here too.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (files only, no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def learning_curve(csv_path: Path, path: Path):
    """Loss per iteration and, where evaluated, the held-out true metrics."""
    import csv

    with open(csv_path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    plt = pyplot()
    it = np.asarray([float(r["iteration"]) for r in rows])
    col = lambda k: np.asarray([float(r[k]) if r.get(k) not in (None, "", "nan") else np.nan for r in rows])
    fig, axes = plt.subplots(1, 3, figsize=(11, 3.2))
    axes[0].plot(it, col("loss"), ".-")
    axes[0].set_title("training loss (surrogates)")
    for ax, key, label in ((axes[1], "heldout_impact_peak_bw_p95", "held-out impact p95 [body weights]"),
                           (axes[2], "heldout_fall_rate", "held-out fall rate")):
        y = col(key)
        keep = np.isfinite(y)
        ax.plot(it[keep], y[keep], "o-")
        ax.set_title(label)
    for ax in axes:
        ax.set_xlabel("iteration")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
