"""Statistics of the calibration study (DESIGN.md §3), as small pure numpy functions.

- :func:`pearson`, :func:`spearman` (Pearson of average ranks, so ties are handled as
  ``scipy.stats.spearmanr`` does);
- :func:`auroc` — the probability that a random positive scores above a random negative,
  ties counting one half (the Mann-Whitney U statistic divided by ``n_pos * n_neg``);
- :func:`bootstrap_corr` — percentile interval of a correlation, resampling pairs;
- :func:`reliability_bins` — equal-width bins of a score with the mean outcome per bin,
  and :func:`expected_calibration_error` from them;
- :func:`runs_for_power` — how many runs per group a two-sided comparison of two rates
  needs for a given power (Fleiss, Tytun and Ury 1980), for planning training seeds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from statistics import NormalDist

import numpy as np

__all__ = ["auroc", "bootstrap_corr", "expected_calibration_error", "pearson", "rankdata",
           "reliability_bins", "runs_for_power", "spearman"]


def _pair(x, y) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"need two 1-D arrays of equal length, got {x.shape} and {y.shape}")
    return x, y


def rankdata(x) -> np.ndarray:
    """Ranks 1..n, ties sharing their average rank."""
    x = np.asarray(x, dtype=float)
    order = np.argsort(x, kind="mergesort")
    xs = x[order]
    ranks = np.empty(len(x))
    starts = np.flatnonzero(np.r_[True, xs[1:] != xs[:-1]])
    ends = np.r_[starts[1:], len(x)]
    for s, e in zip(starts, ends, strict=True):
        ranks[order[s:e]] = 0.5 * (s + e - 1) + 1.0
    return ranks


def pearson(x, y) -> float:
    """Pearson correlation; nan when either input is constant."""
    x, y = _pair(x, y)
    dx, dy = x - x.mean(), y - y.mean()
    den = np.sqrt((dx * dx).sum() * (dy * dy).sum())
    return float((dx * dy).sum() / den) if den > 0 else float("nan")


def spearman(x, y) -> float:
    """Spearman rank correlation (Pearson of average ranks)."""
    x, y = _pair(x, y)
    return pearson(rankdata(x), rankdata(y))


def auroc(scores, labels) -> float:
    """Area under the ROC curve of ``scores`` for the boolean ``labels``; nan if one class."""
    s, lab = _pair(scores, np.asarray(labels, dtype=float))
    pos = lab > 0.5
    n_pos, n_neg = int(pos.sum()), int((~pos).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    r = rankdata(s)
    u = r[pos].sum() - n_pos * (n_pos + 1) / 2.0
    return float(u / (n_pos * n_neg))


def bootstrap_corr(x, y, rng: np.random.Generator, stat: Callable = spearman,
                   n_boot: int = 2000, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of ``stat(x, y)``, resampling (x, y) pairs."""
    x, y = _pair(x, y)
    if len(x) < 3:
        return float("nan"), float("nan")
    idx = rng.integers(0, len(x), size=(n_boot, len(x)))
    vals = np.array([stat(x[i], y[i]) for i in idx])
    vals = vals[np.isfinite(vals)]
    if len(vals) == 0:
        return float("nan"), float("nan")
    lo, hi = np.quantile(vals, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def reliability_bins(scores, outcomes, n_bins: int = 10, lo: float = 0.0,
                     hi: float = 1.0) -> dict[str, np.ndarray]:
    """Equal-width bins over [lo, hi] (scores outside are clipped into the end bins).

    Returns arrays over the non-empty bins: ``centre``, ``width``, ``mean_score``, ``rate``
    (mean outcome) and ``count``.
    """
    s, o = _pair(scores, outcomes)
    edges = np.linspace(lo, hi, n_bins + 1)
    b = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, n_bins - 1)
    count = np.bincount(b, minlength=n_bins)
    keep = count > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_s = np.bincount(b, weights=s, minlength=n_bins) / count
        rate = np.bincount(b, weights=o, minlength=n_bins) / count
    centre = 0.5 * (edges[:-1] + edges[1:])
    width = np.diff(edges)
    return {"centre": centre[keep], "width": width[keep], "mean_score": mean_s[keep],
            "rate": rate[keep], "count": count[keep]}


def expected_calibration_error(scores, outcomes, n_bins: int = 10) -> float:
    """Count-weighted mean |mean score - mean outcome| over the reliability bins."""
    b = reliability_bins(scores, outcomes, n_bins)
    return float((b["count"] * np.abs(b["mean_score"] - b["rate"])).sum() / b["count"].sum())


def runs_for_power(p1: float, p2: float, alpha: float = 0.05, power: float = 0.8) -> int | None:
    """Runs per group for a two-sided test of ``p1 = p2`` at level ``alpha`` to reject with
    probability ``power`` when the true rates are ``p1`` and ``p2`` (equal group sizes).

    The normal approximation with the continuity correction of Fleiss, Tytun and Ury
    (1980), ``n' = n / 4 (1 + sqrt(1 + 4 / (n |p1 - p2|)))^2`` with
    ``n = (z_{1-alpha/2} sqrt(2 pbar qbar) + z_power sqrt(p1 q1 + p2 q2))^2 / (p1 - p2)^2``:
    the size for Yates' corrected chi-square test, close to what Fisher's exact test
    needs. ``None`` when ``p1 == p2`` (no size suffices). Fed with observed rates, it
    says how many runs would be needed if those rates were the truth: a planning figure,
    not a test.
    """
    for name, x in (("p1", p1), ("p2", p2)):
        if not 0.0 <= x <= 1.0:
            raise ValueError(f"{name} = {x} is not a rate in [0, 1]")
    if not 0.0 < alpha < 1.0 or not 0.0 < power < 1.0:
        raise ValueError(f"alpha = {alpha} and power = {power} must lie in (0, 1)")
    d = abs(p1 - p2)
    if d == 0.0:
        return None
    z = NormalDist()
    za, zb = z.inv_cdf(1.0 - alpha / 2.0), z.inv_cdf(power)
    pbar = 0.5 * (p1 + p2)
    n = (za * math.sqrt(2.0 * pbar * (1.0 - pbar))
         + zb * math.sqrt(p1 * (1.0 - p1) + p2 * (1.0 - p2))) ** 2 / d**2
    return math.ceil(n / 4.0 * (1.0 + math.sqrt(1.0 + 4.0 / (n * d))) ** 2)
