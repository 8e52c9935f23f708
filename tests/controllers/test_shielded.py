"""``shielded``: the CBF-QP filter over any controller's normalised action."""

import gymnasium as gym
import numpy as np
import pytest

import controllers
import safenav


class RandomWalk:
    """A deliberately unsafe inner controller: a seeded random walk in action space."""

    def __init__(self):
        self.rng = None
        self.a = None

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)
        self.a = np.zeros(2)

    def act(self, obs, info):
        self.a = np.clip(0.9 * self.a + 0.5 * self.rng.uniform(-1, 1, 2), -1, 1)
        self.a[0] = abs(self.a[0])
        return self.a.astype(np.float32)


@pytest.mark.parametrize("env_id", ["safenav/Nav2D-v0", "safenav/AUV2D-v0"])
def test_shield_keeps_a_random_walk_safe(env_id):
    env = gym.make(env_id, max_steps=200)
    ctrl = controllers.make("shielded", env, inner=RandomWalk())
    df = safenav.rollout(ctrl, env, [0, 1])
    assert (df["outcome"] != "collision").all()
    assert df["min_h"].min() >= -1e-6 and df["max_slack"].max() == 0.0
    assert df["interventions"].sum() > 0


def test_shield_passes_a_safe_action_through_unchanged():
    env = gym.make("safenav/Nav2D-v0")
    inner = controllers.make("nominal", env)
    shield = controllers.make("shielded", env, inner="nominal")
    obs, info = env.reset(seed=0)
    shield.reset(seed=0)
    a = shield.act(obs, info)
    assert shield.last_result.status == "passthrough"
    np.testing.assert_allclose(a, inner.act(obs, info), atol=1e-6)


def test_shield_needs_an_inner_controller():
    env = gym.make("safenav/Nav2D-v0")
    with pytest.raises(ValueError, match="inner"):
        controllers.make("shielded", env)
    with pytest.raises(ValueError, match="inner must be a controller"):
        controllers.make("shielded", env, inner=object())
