"""Interval estimates that the results tables, the experiments and the benchmarks share.

NumPy and the standard library only, so that any layer of the package may import it.
"""
from __future__ import annotations

import math


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial rate ``k / n`` (95 % by default); ``(0, 1)`` for ``n = 0``.

    ``z`` is the normal quantile; 1.96 is the 0.975 normal quantile (1.959964...) rounded, so the
    endpoints lie within 1e-5 of ``scipy.stats.binomtest(k, n).proportion_ci(0.95, "wilson")``.
    The formula is written out, not taken from scipy, because these endpoints are columns of a
    sweep's ``results.csv`` (``fall_rate_lo``, ``diverged_hi``, ...) written to full precision:
    scipy's quantile, or even its order of operations at this ``z``, changes their last digits,
    and a resumed sweep keeps the rows that an earlier run wrote beside the ones it adds.
    """
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))
