"""The certificate c(s) = (1 - gamma) V1(s) against its closed-form value on tiny tasks."""

import numpy as np
import pytest
import torch
from tiny_safety_envs import TinyVecEnv

import learners

GAMMA = 0.9
HORIZON = 5


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def _train(ending: str, out, steps: int) -> tuple[TinyVecEnv, learners.SafetyCritic]:
    env = TinyVecEnv(4, HORIZON, ending)
    learners.train(
        env="tiny",
        method="safety_only",
        seed=0,
        steps=steps,
        out=out,
        progress=False,
        env_instance=env,
        num_envs=4,
        gamma=GAMMA,
        actor_hidden=(32, 32),
        critic_hidden=(64, 64),
        batch_size=64,
        learning_starts=200,
        critic_lr=3e-3,
        tau=0.05,
    )
    return env, learners.load_critic(out)


def test_always_safe_certificate_approaches_one(tmp_path):
    # r1 = 1 at every step and time-limit truncations only: V1 = 1/(1-gamma), c = 1.
    env, critic = _train("timeout", tmp_path, steps=2000)  # bootstraps through truncations
    c = critic.certificate(np.linspace(0.0, 1.0, 11, dtype=np.float32)[:, None])
    np.testing.assert_allclose(c, 1.0, atol=0.05)


def test_safe_goal_is_absorbing_at_one(tmp_path):
    # The goal is reached at the horizon: absorbing and safe, bootstrapped with 1/(1-gamma).
    env, critic = _train("goal", tmp_path, steps=1400)
    obs = (np.arange(HORIZON) / HORIZON).astype(np.float32)[:, None]
    np.testing.assert_allclose(critic.certificate(obs), 1.0, atol=0.05)


def test_unavoidable_collision_stays_far_below_one(tmp_path):
    # Every episode collides at the horizon whatever the actions: the certificate must
    # match its closed form (1 - gamma^k (1 - e^-1)) and stay far below 1.
    env, critic = _train("collision", tmp_path, steps=1400)
    obs = (np.arange(HORIZON) / HORIZON).astype(np.float32)[:, None]
    c = critic.certificate(obs)
    truth = np.array([env.true_certificate(t, GAMMA) for t in range(HORIZON)])
    np.testing.assert_allclose(c, truth, atol=0.03)
    assert np.all(c < 0.5)
    # The "mean" action gives the same value here (it cannot change the outcome).
    np.testing.assert_allclose(critic.certificate(obs, action="mean"), truth, atol=0.03)
