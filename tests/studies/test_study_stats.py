"""Calibration statistics against hand-computed cases and scipy."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from studies.stats import (
    auroc,
    bootstrap_corr,
    expected_calibration_error,
    pearson,
    rankdata,
    reliability_bins,
    spearman,
)


def test_auroc_hand_computed():
    # positives score 0.9, 0.6, 0.4; negatives 0.7, 0.4, 0.1. Of the 9 (pos, neg) pairs,
    # 0.9 beats all 3; 0.6 beats 0.4 and 0.1; 0.4 ties 0.4 (1/2) and beats 0.1:
    # (3 + 2 + 1.5) / 9.
    scores = [0.9, 0.7, 0.6, 0.4, 0.4, 0.1]
    labels = [1, 0, 1, 1, 0, 0]
    assert auroc(scores, labels) == pytest.approx(6.5 / 9)
    assert auroc([0.1, 0.2, 0.8, 0.9], [0, 0, 1, 1]) == 1.0
    assert auroc([0.1, 0.2, 0.8, 0.9], [1, 1, 0, 0]) == 0.0
    assert np.isnan(auroc([0.1, 0.2], [1, 1]))


def test_auroc_matches_mann_whitney():
    rng = np.random.default_rng(1)
    s = np.round(rng.normal(size=300), 1)  # rounded: many ties
    lab = rng.random(300) < 1 / (1 + np.exp(-2 * s))
    u = scipy.stats.mannwhitneyu(s[lab], s[~lab]).statistic
    assert auroc(s, lab) == pytest.approx(u / (lab.sum() * (~lab).sum()), rel=1e-12)


def test_ranks_and_correlations_match_scipy():
    rng = np.random.default_rng(0)
    x = np.round(rng.normal(size=200), 1)
    y = x + rng.normal(size=200)
    y[:20] = y[0]  # ties in y too
    np.testing.assert_allclose(rankdata(x), scipy.stats.rankdata(x))
    assert spearman(x, y) == pytest.approx(scipy.stats.spearmanr(x, y).statistic, rel=1e-12)
    assert pearson(x, y) == pytest.approx(scipy.stats.pearsonr(x, y).statistic, rel=1e-12)
    assert np.isnan(pearson(np.ones(5), np.arange(5.0)))


def test_bootstrap_interval_covers_and_is_seeded():
    rng = np.random.default_rng(2)
    x = rng.normal(size=150)
    y = x + 0.5 * rng.normal(size=150)
    lo, hi = bootstrap_corr(x, y, np.random.default_rng(0), n_boot=500)
    assert lo < spearman(x, y) < hi
    assert (lo, hi) == bootstrap_corr(x, y, np.random.default_rng(0), n_boot=500)


def test_reliability_bins_and_ece():
    s = np.array([0.05, 0.15, 0.15, 0.95, 1.2])
    o = np.array([0.0, 1.0, 0.0, 1.0, 1.0])
    b = reliability_bins(s, o, n_bins=10)
    np.testing.assert_allclose(b["centre"], [0.05, 0.15, 0.95])
    np.testing.assert_allclose(b["rate"], [0.0, 0.5, 1.0])
    np.testing.assert_array_equal(b["count"], [1, 2, 2])
    # |0.05 - 0| * 1 + |0.15 - 0.5| * 2 + |1.075 - 1| * 2, over 5
    assert expected_calibration_error(s, o) == pytest.approx((0.05 + 0.7 + 0.15) / 5)
