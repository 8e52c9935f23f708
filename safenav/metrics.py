"""Interval estimates for study tables (DESIGN.md §3)."""

from __future__ import annotations

import numpy as np

__all__ = ["bootstrap_ci", "wilson_interval"]


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a binomial rate (95% by default); ``(nan, nan)`` if n = 0."""
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if n == 0:
        return float("nan"), float("nan")
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # The interval contains p; clipping removes round-off (e.g. a lower bound of 3e-18
    # above a rate of 0).
    return float(min(p, max(0.0, centre - half))), float(max(p, min(1.0, centre + half)))


def bootstrap_ci(values, rng: np.random.Generator, n_boot: int = 2000, level: float = 0.95,
                 stat=np.mean) -> tuple[float, float]:
    """Percentile bootstrap interval of ``stat`` over the finite entries of ``values``."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return float("nan"), float("nan")
    idx = rng.integers(0, len(x), size=(n_boot, len(x)))
    boots = stat(x[idx], axis=1)
    lo, hi = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)
