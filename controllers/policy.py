"""A learned policy, run from its deployment file ``policy.npz`` with numpy alone.

The file (written by ``learners``; this module imports neither learners nor torch) holds
the Linear layers of the actor's deterministic path and a JSON metadata string::

    x_0 = obs;  x_{i+1} = relu(W_i x_i + b_i)  (i < L - 1);  action = tanh(W_{L-1} x + b_{L-1})

``act`` returns that deterministic (mean) action, float32, in the environment's
normalised action space; with ``action_noise = sigma > 0`` it returns
``tanh(W_{L-1} x + b_{L-1} + sigma * n)`` instead, ``n`` standard normal from a generator
that :meth:`PolicyController.reset` seeds (``seed`` given: every episode draws the same
noise on every run), a fixed-width stand-in for the actor's Gaussian, which
``policy.npz`` does not store. A policy trained with a floor on its actions (metadata
``action_low``, ``learners.config.TrainConfig.action_low``) returns ``max(action,
action_low)``, as it acted in training. Construction checks that the environment's observation and
action spaces (shape and bounds) match the ones the policy was trained on, and raises a
``ValueError`` naming the mismatch otherwise. The environment id is not required to
match (a policy may be evaluated on a variant of its training environment); it is in
:attr:`PolicyController.metadata`.

Example::

    env = gymnasium.make("safenav/Nav2D-v0")
    ctrl = PolicyController(env, "runs/nav2d-cac-0/policy.npz")
    obs, info = env.reset(seed=0)
    action = ctrl.act(obs, info)
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from safenav.spaces import check_spaces

__all__ = ["POLICY_FORMAT", "PolicyController", "load_policy"]

POLICY_FORMAT = "safenav.learners.policy/1"
_ACTIVATIONS = {"relu": lambda x: np.maximum(x, 0.0, out=x)}


def _resolve(checkpoint: str | Path) -> Path:
    path = Path(checkpoint)
    if path.is_dir():
        path = path / "policy.npz"
    if path.suffix == ".pt":
        raise ValueError(
            f"{path} is a training checkpoint (torch); pass the run's policy.npz "
            "(or the run directory) instead"
        )
    if not path.is_file():
        raise FileNotFoundError(f"no policy file at {path}")
    return path


def load_policy(checkpoint: str | Path) -> tuple[list[tuple[np.ndarray, np.ndarray]], dict]:
    """The ``(W, b)`` layers and the metadata of a ``policy.npz`` (or of a run directory)."""
    path = _resolve(checkpoint)
    with np.load(path, allow_pickle=False) as data:
        if "metadata" not in data:
            raise ValueError(f"{path} has no metadata; not a {POLICY_FORMAT} file")
        meta = json.loads(str(data["metadata"]))
        if meta.get("format") != POLICY_FORMAT:
            raise ValueError(
                f"{path} has format {meta.get('format')!r}, expected {POLICY_FORMAT!r}"
            )
        layers = [
            (
                np.ascontiguousarray(data[f"layer{i}_weight"], dtype=np.float32),
                np.ascontiguousarray(data[f"layer{i}_bias"], dtype=np.float32),
            )
            for i in range(int(meta["n_layers"]))
        ]
    if meta.get("activation") not in _ACTIVATIONS or meta.get("output") != "tanh":
        raise ValueError(
            f"{path}: unsupported activation {meta.get('activation')!r} / output "
            f"{meta.get('output')!r}"
        )
    return layers, meta


class PolicyController:
    """Deterministic learned policy from ``policy.npz`` (module docstring)."""

    def __init__(self, env, checkpoint: str | Path, action_noise: float = 0.0) -> None:
        noise = float(action_noise)
        if not (np.isfinite(noise) and noise >= 0.0):
            raise ValueError(f"action_noise must be a finite number >= 0 (the standard "
                             f"deviation added before the tanh), got {action_noise!r}")
        self.action_noise = noise
        self._rng = np.random.default_rng()
        self.env = env
        self.path = _resolve(checkpoint)
        self.layers, self.metadata = load_policy(self.path)
        check_spaces(self.metadata, env)
        if self.layers[0][0].shape[1] != int(np.prod(env.observation_space.shape)):
            raise ValueError(
                f"{self.path}: first layer takes {self.layers[0][0].shape[1]} "
                f"inputs, the observation has {env.observation_space.shape}"
            )
        self._act_fn = _ACTIVATIONS[self.metadata["activation"]]
        self._shape = tuple(env.action_space.shape)
        low = self.metadata.get("action_low")
        self.action_low = None if low is None else np.asarray(low, np.float32)
        if self.action_low is not None and self.action_low.size != int(np.prod(self._shape)):
            raise ValueError(f"{self.path}: action_low has {self.action_low.size} floors, the "
                             f"action space has shape {self._shape}")

    def reset(self, seed: int | None = None) -> None:
        """Seed the action noise (``action_noise > 0``); the policy is otherwise stateless."""
        self._rng = np.random.default_rng(seed)

    def act(self, obs, info: dict[str, Any] | None = None) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32).reshape(-1)
        last = len(self.layers) - 1
        for i, (w, b) in enumerate(self.layers):
            x = w @ x + b
            if i == last:
                if self.action_noise > 0.0:
                    x = x + np.float32(self.action_noise) * self._rng.standard_normal(
                        x.shape).astype(np.float32)
                x = np.tanh(x)
                if self.action_low is not None:
                    x = np.maximum(x, self.action_low)
            else:
                x = self._act_fn(x)
        return x.reshape(self._shape)
