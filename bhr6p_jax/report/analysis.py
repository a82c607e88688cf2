"""Pure NumPy reductions for reports: fall causes, typical and worst worlds, Pareto fronts,
sensitivities, statistics.  Nothing here draws or reads files."""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

CAUSES = ("forward", "backward", "left", "right", "collapse", "diverged", "fell")
"""Why a world fell: the trunk tipped over forward / backward / to the left / to the right
(its tilt passed the fall limit first), the pelvis sank to the ankles with the trunk upright
(``collapse``), the physics turned non-finite (``diverged``), or no traces to tell (``fell``)."""


def stats(x) -> dict | None:
    """median, p95, max, mean and count of the finite values (None if there are none)."""
    x = np.asarray(x, np.float64).ravel()
    x = x[np.isfinite(x)]
    if x.size == 0:
        return None
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "max": float(np.max(x)),
            "mean": float(np.mean(x)), "count": int(x.size)}


def trunk_axis(quat: np.ndarray) -> np.ndarray:
    """The trunk's z axis in the world (..., 3) from quaternions (..., 4) (w, x, y, z)."""
    w, x, y, z = (quat[..., i] for i in range(4))
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1)


def fall_causes(metrics: Mapping[str, np.ndarray], traces: Mapping[str, np.ndarray] | None,
                fall_tilt_rad: float) -> list[str | None]:
    """Per world: None if it neither fell nor diverged, else one of :data:`CAUSES`.

    The cause is read from the first trace sample at or after the time of the fall.
    """
    fallen = np.asarray(metrics["fallen"], bool)
    diverged = np.asarray(metrics["diverged"], bool)
    fall_t = np.asarray(metrics["fall_time_s"], np.float64)
    out: list[str | None] = []
    have = traces is not None and "pelvis_quat" in traces and "time_s" in traces
    for w in range(fallen.size):
        if diverged[w]:
            out.append("diverged")
        elif not fallen[w]:
            out.append(None)
        elif not have:
            out.append("fell")
        else:
            t = np.asarray(traces["time_s"][w])
            k = min(int(np.searchsorted(t, fall_t[w] - 1e-9)), t.size - 1)
            axis = trunk_axis(np.asarray(traces["pelvis_quat"][w, k], np.float64))
            tilt = math.acos(max(-1.0, min(1.0, float(axis[2]) / max(float(np.linalg.norm(axis)), 1e-12))))
            if tilt < fall_tilt_rad:
                out.append("collapse")
            elif abs(axis[0]) >= abs(axis[1]):
                out.append("forward" if axis[0] > 0 else "backward")
            else:
                out.append("left" if axis[1] > 0 else "right")
    return out


def cause_counts(causes: Sequence[str | None]) -> dict[str, int]:
    return {c: int(sum(1 for x in causes if x == c)) for c in CAUSES if any(x == c for x in causes)}


def typical_and_worst(metrics: Mapping[str, np.ndarray], candidates: np.ndarray | None = None,
                      difficulty: np.ndarray | None = None) -> tuple[int, int]:
    """World indices of a typical world and of the worst one among ``candidates`` (default all).

    Typical: the survivor whose impact peak is the median of the survivors' (of all worlds if
    none survived).  Worst: the fall at the lowest ``difficulty`` (then the earliest); if none
    fell, the world with the highest impact peak.
    """
    n = np.asarray(metrics["fallen"]).size
    idx = np.arange(n) if candidates is None else np.asarray(candidates)
    fallen = np.asarray(metrics["fallen"], bool)[idx] | np.asarray(metrics["diverged"], bool)[idx]
    peak = np.nan_to_num(np.asarray(metrics["impact_peak_n"], np.float64)[idx], nan=-1.0)
    pool = idx[~fallen] if (~fallen).any() else idx
    pool_peak = peak[~fallen] if (~fallen).any() else peak
    typical = int(pool[np.argsort(pool_peak, kind="stable")[(pool.size - 1) // 2]])
    if fallen.any():
        t = np.asarray(metrics["fall_time_s"], np.float64)[idx]
        d = np.zeros(idx.size) if difficulty is None else np.asarray(difficulty, np.float64)
        order = np.lexsort((np.where(np.isfinite(t), t, np.inf), d))
        worst = int(idx[[i for i in order if fallen[i]][0]])
    else:
        worst = int(idx[np.argmax(peak)])
    return typical, worst


def pareto_front(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the points not dominated when both ``x`` and ``y`` are to be minimized,
    sorted by ``x``."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    ok = np.isfinite(x) & np.isfinite(y)
    front = []
    for i in np.nonzero(ok)[0]:
        dominated = ok & (x <= x[i]) & (y <= y[i]) & ((x < x[i]) | (y < y[i]))
        if not dominated.any():
            front.append(i)
    front = np.asarray(front, int)
    return front[np.lexsort((y[front], x[front]))] if front.size else front


def spearman(x: np.ndarray, y: np.ndarray) -> float | None:
    """Spearman rank correlation over the finite pairs (None if fewer than 3 or constant)."""
    from scipy import stats as sstats

    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
        return None
    return float(sstats.spearmanr(x[ok], y[ok]).statistic)
