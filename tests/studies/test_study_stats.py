"""Calibration statistics against hand-computed cases and scipy."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scipy.stats

from studies.stats import (
    auroc,
    bootstrap_corr,
    expected_calibration_error,
    pearson,
    rankdata,
    reliability_bins,
    runs_for_power,
    spearman,
)


def _fisher_power(n: int, p1: float, p2: float, alpha: float = 0.05) -> float:
    """Exact power of the two-sided Fisher test with n runs per group: the probability,
    over both binomial counts, that it rejects at ``alpha``."""
    b1 = scipy.stats.binom.pmf(np.arange(n + 1), n, p1)
    b2 = scipy.stats.binom.pmf(np.arange(n + 1), n, p2)
    return sum(b1[i] * b2[j] for i in range(n + 1) for j in range(n + 1)
               if b1[i] * b2[j] > 1e-12
               and scipy.stats.fisher_exact([[i, n - i], [j, n - j]])[1] < alpha)


def test_runs_for_power_hand_case_and_fisher_power():
    # Fleiss et al. (1980) by hand for 0.65 vs 0.85: n = 72.4 uncorrected, 82.1 corrected.
    assert runs_for_power(0.65, 0.85) == runs_for_power(0.85, 0.65) == 83
    assert runs_for_power(0.5, 0.5) is None
    # The size it gives makes the exact Fisher test reach ~80% power; half of it does not.
    n = runs_for_power(0.2, 0.6)
    assert n == 28
    assert 0.78 <= _fisher_power(n, 0.2, 0.6) <= 0.9
    assert _fisher_power(n // 2, 0.2, 0.6) < 0.6
    # Smaller differences and more power need more runs.
    assert runs_for_power(0.5, 0.375) > runs_for_power(0.75, 0.375)
    assert runs_for_power(0.2, 0.6, power=0.9) > n
    with pytest.raises(ValueError, match="not a rate"):
        runs_for_power(90, 0.5)
    with pytest.raises(ValueError, match="must lie in"):
        runs_for_power(0.5, 0.6, alpha=5)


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


def _rollouts(safe: np.ndarray) -> pd.DataFrame:
    """Rollout rows from a (start states, repeats) array of safe outcomes."""
    n, k = safe.shape
    return pd.DataFrame({"seed": np.repeat(np.arange(n), k), "repeat": np.tile(np.arange(k), n),
                         "safe": safe.ravel().astype(float)})


def test_split_half_reliability_extremes_and_hand_case():
    from studies.calibration import split_half_reliability

    rng = np.random.default_rng(0)
    # outcomes fixed by the start state: the halves agree perfectly
    fixed = np.repeat(rng.random(50)[:, None] < 0.5, 10, axis=1)
    assert split_half_reliability(_rollouts(fixed)) == pytest.approx(1.0)
    # coin flips that ignore the start state: no reliable ranking to find
    noise = rng.random((400, 10)) < 0.5
    assert abs(split_half_reliability(_rollouts(noise))) < 0.3
    # hand case: even repeats (0, 2) vs odd (1, 3), Spearman then 2r / (1 + r)
    safe = np.array([[1, 1, 1, 1], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]])
    even, odd = safe[:, 0::2].mean(1), safe[:, 1::2].mean(1)
    r = scipy.stats.spearmanr(even, odd).statistic
    assert split_half_reliability(_rollouts(safe)) == pytest.approx(2 * r / (1 + r))
    assert np.isnan(split_half_reliability(_rollouts(safe[:, :1])))  # one repeat: undefined
    # halves that disagree: the negative correlation as it is, not stepped up below -1
    anti = np.array([[1, 0], [0, 1], [1, 0], [0, 1], [1, 1]])
    r = scipy.stats.spearmanr(anti[:, 0], anti[:, 1]).statistic
    assert r < 0 and split_half_reliability(_rollouts(anti)) == pytest.approx(r)


def test_calibration_result_keys_name_non_default_variants():
    from studies.calibration import result_key, stats_table

    assert result_key("safenav/AUV2D-v0", "cac") == "safenav/AUV2D-v0|cac"
    assert result_key("safenav/AUV2D-v0", "cac", "explore") == "safenav/AUV2D-v0|cac|explore"
    s = {"start_states": 4, "rollouts": 8, "safe_rate": 0.5, "certificate_mean": 0.5,
         "spearman": 0.1, "spearman_lo": 0.0, "spearman_hi": 0.2, "pearson": 0.1,
         "pearson_lo": 0.0, "pearson_hi": 0.2, "auroc": 0.6, "auroc_lo": 0.5, "auroc_hi": 0.7,
         "ece": 0.1, "rate_reliability": 0.9, "spearman_ceiling": 0.95}
    t = stats_table({"e|cac": s, "e|cac|explore": s})
    assert t.variant.tolist() == ["default", "explore"]
    assert "variant" not in stats_table({"e|cac": s})


def test_discounted_safety_is_the_discounted_r1_return_of_an_all_ones_episode():
    from studies.calibration import discounted_safety

    g = 0.99
    outcome = pd.Series(["collision", "success", "timeout", "collision"])
    steps = pd.Series([1, 50, 400, 300])
    d = discounted_safety(outcome, steps, g)
    # (1 - g) sum_{t < T} g^t for the collision's T transitions; 1 for safe ends
    np.testing.assert_allclose(d, [1 - g, 1.0, 1.0, (1 - g) * sum(g**t for t in range(300))])
    assert d[3] == pytest.approx(1 - g**300) and d[3] > 0.95  # a late collision costs ~5%
    with pytest.raises(ValueError, match="gamma"):
        discounted_safety(outcome, steps, 1.0)


def test_calibration_stats_separate_the_certificates_target_from_the_safe_rate():
    # A critic that ranks start states by how soon they collide (its own discounted
    # target) while every start state collides in half its rollouts, late or early.
    from studies.calibration import calibration_stats, discounted_safety, stats_table

    rng = np.random.default_rng(1)
    n, k, g = 40, 4, 0.99
    when = rng.uniform(20, 400, n)  # each start state's collision step
    rows = pd.DataFrame({"seed": np.repeat(np.arange(n), k), "repeat": np.tile(np.arange(k), n),
                         "outcome": np.tile(["collision", "success"] * (k // 2), n),
                         "steps": np.repeat(when.round(), k)})
    rows["safe"] = (rows.outcome != "collision").astype(float)
    rows["discounted_safe"] = discounted_safety(rows.outcome, rows.steps, g)
    cert = 1 - 0.5 * g**when
    rows["certificate"] = np.repeat(cert, k)
    gr = rows.groupby("seed")
    ps = pd.DataFrame({"seed": np.arange(n), "certificate": cert, "safe_rate": gr.safe.mean(),
                       "no_violation_rate": gr.safe.mean(),
                       "discounted_safe": gr.discounted_safe.mean()})
    ps["safe_rate"] += rng.normal(0, 1e-3, n)  # the same rate everywhere, up to ties
    s = calibration_stats(ps, rows, np.random.default_rng(0), n_boot=200)
    assert s["spearman_discounted"] == pytest.approx(1.0)
    assert abs(s["spearman"]) < 0.5
    assert s["spearman_discounted_lo"] <= 1.0 <= s["spearman_discounted_hi"] + 1e-12
    assert "Spearman vs discounted" in stats_table({"e|cac": s}).columns


def test_spearman_ceiling_is_the_best_any_tie_free_score_reaches():
    import itertools

    from studies.calibration import spearman_ceiling
    from studies.stats import spearman

    rate = np.array([1.0, 1.0, 1.0, 0.5, 1.0, 0.0, 0.5])
    best = max(spearman(np.array(p, float), rate)
               for p in itertools.permutations(range(len(rate))))
    assert spearman_ceiling(rate) == pytest.approx(best)
    assert best < 1.0
    assert spearman_ceiling(np.array([0.1, 0.4, 0.3, 0.9])) == pytest.approx(1.0)  # no ties
    # 93 of 100 start states always safe: no score can reach 0.7 against these rates
    rate = np.r_[np.ones(93), np.linspace(0.0, 0.9, 7)]
    assert spearman_ceiling(rate) < 0.5
    assert np.isnan(spearman_ceiling(np.ones(10)))
