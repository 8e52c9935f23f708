"""CBF-QP in closed loop with the exact model: safety on random scenes, determinism."""

import gymnasium as gym
import numpy as np
import pytest

import controllers
import safenav
from controllers.cbf_qp import CBFQPController


def closed_loop(env_id, seeds, **config):
    """Run ``cbf_qp``; per step the true h after the step and the filter's result."""
    env = gym.make(env_id)
    ctrl = controllers.make("cbf_qp", env, **config)
    episodes = []
    for seed in seeds:
        obs, info = env.reset(seed=int(seed))
        ctrl.reset(seed=int(seed))
        h, slack, status = [info["h"]], [], []
        done = False
        while not done:
            action = ctrl.act(obs, info)
            res = ctrl.last_result
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            h.append(info["h"])
            slack.append(res.slack)
            status.append(res.status)
        episodes.append((info["outcome"], np.array(h), np.array(slack), status))
    return episodes


def assert_safe(episodes):
    for outcome, h, slack, status in episodes:
        assert outcome != "collision"
        assert h[0] >= 0.0
        # h after every step taken with zero slack (the step's CBF condition held)
        no_slack = np.concatenate([[True], slack == 0.0])
        assert np.min(h[no_slack]) >= -1e-6
        assert set(status) <= {"passthrough", "solved", "relaxed", "infeasible"}


@pytest.mark.parametrize("env_id", ["safenav/Nav2D-v0", "safenav/AUV2D-v0"])
def test_closed_loop_is_safe_on_five_scenes(env_id):
    episodes = closed_loop(env_id, range(5))
    assert_safe(episodes)
    assert sum(o == "success" for o, *_ in episodes) >= 3


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["safenav/Nav2D-v0", "safenav/AUV2D-v0"])
def test_closed_loop_is_safe_on_fifty_scenes(env_id):
    episodes = closed_loop(env_id, range(100, 150))
    assert_safe(episodes)
    assert sum(o == "success" for o, *_ in episodes) >= 30


def test_cartpole_stays_in_its_box_with_fast_hocbf_gains():
    # The default HOCBF gains suit slow vehicles; the unstable pole needs faster ones.
    episodes = closed_loop("safenav/CartPoleSafe-v0", range(3), hocbf_gains=(2.0, 4.0))
    assert_safe(episodes)
    assert all(o == "success" for o, *_ in episodes)


@pytest.mark.parametrize("env_id", ["safenav/Nav2D-v0", "safenav/AUV2D-v0"])
def test_same_seed_same_trajectory(env_id):
    runs = []
    for _ in range(2):
        env = gym.make(env_id)
        ep = safenav.run_episode(controllers.make("cbf_qp", env), env, seed=7, record=True)
        runs.append(ep)
    np.testing.assert_array_equal(runs[0].states, runs[1].states)
    np.testing.assert_array_equal(runs[0].actions, runs[1].actions)
    assert runs[0].row["interventions"] == runs[1].row["interventions"]


def test_rollout_reads_last_result_and_the_filter_follows_each_episode():
    env = gym.make("safenav/AUV2D-v0")
    ctrl = CBFQPController(env)
    df = safenav.rollout(ctrl, env, [0, 1])
    assert (df["interventions"] > 0).all() and (df["solver_failures"] == 0).all()
    assert df["max_slack"].max() == 0.0
    # the filter uses this episode's exact model (its ocean current) and barrier
    assert ctrl.filter.model is env.unwrapped.model
    assert ctrl.filter.barrier is env.unwrapped.barrier


def test_mismatched_model_override():
    env = gym.make("safenav/AUV2D-v0")
    ctrl = controllers.make("cbf_qp", env, model=lambda m: m.with_params(current=(0.0, 0.0)))
    obs, info = env.reset(seed=3)
    ctrl.reset(seed=3)
    ctrl.act(obs, info)
    assert ctrl.filter.model.params.current == (0.0, 0.0)
    assert env.unwrapped.model.params.current != (0.0, 0.0)


def test_gain_defaults_to_the_environment_decay():
    env = gym.make("safenav/Nav2D-v0", alpha0=0.2)
    env.reset(seed=0)
    ctrl = controllers.make("cbf_qp", env)
    assert ctrl.config.gain == pytest.approx(-np.log(0.8) / 0.1)
    assert controllers.make("cbf_qp", env, gain=3.0).config.gain == 3.0
