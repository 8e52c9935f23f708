"""The one evaluation path and its interval estimates."""

import gymnasium as gym
import numpy as np
import pytest
from scipy import stats

import controllers
import safenav
from safenav.metrics import bootstrap_ci, wilson_interval


def test_rollout_rows_columns_and_determinism():
    env = gym.make("safenav/Nav2D-v0")
    ctrl = controllers.make("nominal", env)
    a = safenav.rollout(ctrl, env, [0, 1, 2])
    b = safenav.rollout(ctrl, env, [0, 1, 2])
    assert list(a.columns) == list(safenav.COLUMNS)
    timing = [c for c in a.columns if c.endswith("_ms")]
    np.testing.assert_array_equal(a.drop(columns=timing).to_numpy(),
                                  b.drop(columns=timing).to_numpy())
    assert (a.spl <= 1).all() and (a.spl >= 0).all()
    assert ((a.outcome == "success") | (a.spl == 0)).all()


def test_rollout_metrics_match_a_recorded_episode():
    env = gym.make("safenav/Nav2D-v0")
    ctrl = controllers.make("nominal", env)
    ep = safenav.run_episode(ctrl, env, 4, record=True)
    steps = np.diff(ep.states[:, :2], axis=0)
    assert ep.row["path_length"] == pytest.approx(np.sum(np.hypot(*steps.T)))
    assert ep.row["steps"] == len(ep.actions)
    assert ep.row["min_h"] == pytest.approx(ep.h.min())
    viol = np.sum(ep.h[1:] + (env.unwrapped.alpha0 - 1) * ep.h[:-1] < 0)
    assert ep.row["cbf_violations"] == viol
    if ep.row["outcome"] == "success":
        assert ep.row["spl"] == pytest.approx(
            ep.row["shortest_path"] / max(ep.row["path_length"], ep.row["shortest_path"]))


def test_rollout_rejects_a_non_controller():
    env = gym.make("safenav/Nav2D-v0")
    with pytest.raises(TypeError, match="reset"):
        safenav.rollout(object(), env, [0])


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    assert wilson_interval(0, 20)[0] == 0.0
    assert wilson_interval(20, 20)[1] == 1.0
    # The interval contains the rate exactly, with no round-off outside it (a lower bound
    # of 3e-18 above a zero rate once made the ablation figure's error bars negative).
    for n in range(1, 600):
        for k in (0, 1, n // 3, n - 1, n):
            lo, hi = wilson_interval(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(5, 3)


def test_bootstrap_covers_the_mean_like_a_t_interval():
    x = np.random.default_rng(0).normal(1.0, 2.0, 400)
    lo, hi = bootstrap_ci(x, np.random.default_rng(1))
    t_lo, t_hi = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    assert lo == pytest.approx(t_lo, abs=0.05) and hi == pytest.approx(t_hi, abs=0.05)
