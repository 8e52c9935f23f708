"""safenav: one environment API for certificate-by-filter and certificate-by-reward.

Importing the package registers the gymnasium ids (entry points are strings, so this is
cheap): ``safenav/Nav2D-v0``, ``safenav/AUV2D-v0``, ``safenav/CartPoleSafe-v0``.
:func:`make_vec` builds the batched (vectorised numpy) version of any of them.
"""

from __future__ import annotations

import gymnasium as gym

from safenav.envs.base import OUTCOME_CODES, OUTCOMES, EnvConfig, SafeEnv, SafeVectorEnv, configure
from safenav.rollout import COLUMNS, Controller, rollout, run_episode

__all__ = ["COLUMNS", "ENV_IDS", "OUTCOMES", "OUTCOME_CODES", "Controller", "EnvConfig",
           "make_vec", "rollout", "run_episode"]

_ENTRY_POINTS = {
    "safenav/Nav2D-v0": "safenav.envs.nav:Nav2DEnv",
    "safenav/AUV2D-v0": "safenav.envs.nav:AUV2DEnv",
    "safenav/CartPoleSafe-v0": "safenav.envs.cartpole:CartPoleSafeEnv",
}
ENV_IDS = tuple(_ENTRY_POINTS)

for _id, _entry in _ENTRY_POINTS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_entry, disable_env_checker=False)


def env_class(env_id: str) -> type[SafeEnv]:
    """The single-environment class registered as ``env_id``."""
    if env_id not in _ENTRY_POINTS:
        raise KeyError(f"unknown safenav environment {env_id!r}; known: {list(ENV_IDS)}")
    from gymnasium.envs.registration import load_env_creator

    return load_env_creator(_ENTRY_POINTS[env_id])


def make_vec(env_id: str, num_envs: int, config: EnvConfig | None = None,
             **overrides) -> SafeVectorEnv:
    """Batched version of ``env_id`` with ``num_envs`` rows (same options as ``gym.make``)."""
    cls = env_class(env_id)
    return SafeVectorEnv(cls.sim_class, configure(cls.default_config, config, overrides),
                         num_envs)
