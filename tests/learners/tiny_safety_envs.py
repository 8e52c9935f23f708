"""Tiny batched environments with known safety values, for the certificate tests.

They implement the interface the trainer needs from ``safenav.make_vec`` (same-step
autoreset, ``info`` arrays ``r1, r2, r_dense, l, outcome, final_obs``). The value of every
state is known in closed form whatever the policy does:

- ``ending="timeout"``: the observation is a position ``x in [0, 1]`` that the action
  moves; ``r1 = 1`` at every step and the episode is truncated at the horizon (not
  terminal; time is not observed, so the truncated state is an ordinary state):
  ``V1 = 1 / (1 - gamma)`` everywhere, ``c = 1``.

The other two observe the time within the episode, ``t / horizon``:

- ``ending="collision"``: ``r1 = 1`` until step ``horizon``, where a collision with
  ``r1 = exp(-1)`` ends it (absorbing, unsafe): from step ``t`` (0-based)
  ``V1 = sum_{k < horizon - t - 1} gamma^k + gamma^(horizon - t - 1) exp(-1)``.
- ``ending="goal"``: as collision, but the goal is reached at the horizon with ``r1 = 1``
  (absorbing, safe): ``V1 = 1 / (1 - gamma)``, ``c = 1``.
"""

from __future__ import annotations

import math

import numpy as np
from gymnasium import spaces

SUCCESS, COLLISION, TIMEOUT = 1, 2, 3


class TinyVecEnv:
    def __init__(self, num_envs: int, horizon: int, ending: str) -> None:
        assert ending in ("timeout", "collision", "goal")
        self.num_envs, self.horizon, self.ending = num_envs, horizon, ending
        self.single_observation_space = spaces.Box(0.0, 1.0, (1,), np.float32)
        self.single_action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.alpha0, self.beta0 = 0.1, 0.1
        self.t = np.zeros(num_envs, dtype=np.int64)
        self.x = np.zeros(num_envs)
        self.rng = np.random.default_rng(0)

    def _obs(self) -> np.ndarray:
        if self.ending == "timeout":
            return self.x.astype(np.float32)[:, None]
        return (self.t / self.horizon).astype(np.float32)[:, None]

    def reset(self, seed: int | None = None):
        self.rng = np.random.default_rng(seed)
        self.t[:] = 0
        self.x = self.rng.uniform(0.0, 1.0, self.num_envs)
        return self._obs(), {}

    def step(self, actions):
        actions = np.asarray(actions, dtype=float).reshape(self.num_envs)
        assert np.all(np.abs(actions) <= 1.0)
        self.t += 1
        self.x = np.clip(self.x + 0.2 * actions, 0.0, 1.0)
        end = self.t >= self.horizon
        terminated = end & (self.ending != "timeout")
        truncated = end & (self.ending == "timeout")
        r1 = np.ones(self.num_envs)
        outcome = np.zeros(self.num_envs, dtype=np.int64)
        if self.ending == "collision":
            r1[end] = math.exp(-1.0)
            outcome[end] = COLLISION
        elif self.ending == "goal":
            outcome[end] = SUCCESS
        else:
            outcome[end] = TIMEOUT
        final_obs = self._obs()
        self.t[end] = 0
        self.x[end] = self.rng.uniform(0.0, 1.0, int(end.sum()))
        obs = self._obs()
        info = {
            "r1": r1,
            "r2": np.zeros(self.num_envs),
            "r_dense": np.zeros(self.num_envs),
            "l": np.zeros(self.num_envs),
            "outcome": outcome,
            "final_obs": final_obs,
        }
        return obs, r1.copy(), terminated, truncated, info

    def true_certificate(self, t: int, gamma: float) -> float:
        """``(1 - gamma) V1`` at step ``t`` of an episode (module docstring)."""
        if self.ending in ("timeout", "goal"):
            return 1.0
        k = self.horizon - t - 1
        return (1.0 - gamma) * ((1.0 - gamma**k) / (1.0 - gamma) + gamma**k * math.exp(-1.0))
