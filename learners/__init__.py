"""learners: SAC-based Certificated Actor-Critic (CAC) and its baselines, as one trainer.

- :mod:`learners.restricted` — Eq. (3), the restricted direction (pure functions);
- :mod:`learners.config` — :class:`TrainConfig` (the five methods are configurations);
- :mod:`learners.trainer` — the SAC core, Stage 1, Stage 2, collection, logging;
- :mod:`learners.checkpoint` — ``checkpoint.pt``, ``policy.npz``, the safety critic;
- :mod:`learners.deploy` — the stochastic actor and the certificate filter (the actor's
  mean action filtered by its own safety critic) as numpy controllers;
- ``python -m learners.train`` / :func:`train` — the entry point.

Note: ``learners.train`` is the function; the command-line module is run with ``-m``.
"""

from learners.checkpoint import (
    SafetyCritic,
    certificate,
    load_checkpoint,
    load_critic,
    make_env,
    pretrained,
)
from learners.config import METHODS, TrainConfig
from learners.restricted import (
    PreconditionedStep,
    RestrictedResult,
    preconditioned_restricted_step,
    restricted_direction,
    restricted_direction_closed_form,
)
from learners.trainer import Trainer
from learners.training import train

__all__ = [
    "METHODS",
    "PreconditionedStep",
    "RestrictedResult",
    "SafetyCritic",
    "TrainConfig",
    "Trainer",
    "certificate",
    "load_checkpoint",
    "load_critic",
    "make_env",
    "preconditioned_restricted_step",
    "pretrained",
    "restricted_direction",
    "restricted_direction_closed_form",
    "train",
]
