"""The calibration study's numpy stochastic policy samples exactly as the torch actor."""

import gymnasium as gym
import numpy as np
import torch

import learners
from learners.deploy import StochasticPolicy


def test_numpy_sample_matches_the_torch_actor():
    env = gym.make("safenav/Nav2D-v0")
    ckpt = learners.pretrained("safenav/Nav2D-v0", "cac")
    pol = StochasticPolicy(env, ckpt)
    actor = learners.load_critic(ckpt).actor
    obs, _ = env.reset(seed=3)
    for seed in range(5):
        pol.reset(seed=seed)
        a = pol.act(obs, {})
        noise = np.random.default_rng(seed).standard_normal(2)
        with torch.no_grad():
            ref, _ = actor.sample(torch.as_tensor(obs[None]), torch.as_tensor(noise[None]))
        np.testing.assert_allclose(a, ref[0].numpy(), atol=1e-5)
    # Different seeds give different actions; the same seed repeats.
    pol.reset(seed=0)
    a0 = pol.act(obs, {})
    pol.reset(seed=1)
    assert not np.allclose(a0, pol.act(obs, {}))
    pol.reset(seed=0)
    np.testing.assert_array_equal(a0, pol.act(obs, {}))
