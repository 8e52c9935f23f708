"""Box spaces as data, and the check that a saved policy fits an environment.

A trained policy records its observation and action spaces (:func:`space_dict`); loading
it into an environment whose spaces differ fails with a message naming the difference
(:func:`check_spaces`). Learners write these records; controllers read them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["check_spaces", "deployment_options", "make_call", "space_dict"]


def space_dict(space) -> dict[str, Any]:
    """A Box space as JSON-able data (shape, low, high, dtype)."""
    return {
        "shape": [int(s) for s in space.shape],
        "low": np.asarray(space.low).tolist(),
        "high": np.asarray(space.high).tolist(),
        "dtype": str(space.dtype),
    }


def deployment_options(expected: dict[str, Any]) -> dict[str, Any] | None:
    """The environment options a saved policy is meant to be evaluated with, from its
    record: the training config's ``eval_env_kwargs`` where training used training-only
    options (e.g. exploring starts), else its ``env_kwargs``; None when unrecorded."""
    config = expected.get("config") or {}
    if config.get("eval_env_kwargs") is not None:
        return dict(config["eval_env_kwargs"])
    if expected.get("env_kwargs") is not None:
        return dict(expected["env_kwargs"])
    return None


def make_call(env_id: str, options: dict[str, Any]) -> str:
    """``gymnasium.make(...)`` as text, for messages: ``env_id`` with ``options``."""
    return f"gymnasium.make({env_id!r}" + "".join(
        f", {k}={v!r}" for k, v in sorted(options.items())) + ")"


def _how_to_match(expected: dict[str, Any]) -> str:
    env_id, options = expected.get("env_id"), deployment_options(expected)
    if not env_id or options is None:
        return ""
    return (f"; it was made for {make_call(env_id, options)}" if options
            else f"; it was made for gymnasium.make({env_id!r}) with default options")


def check_spaces(expected: dict[str, Any], env, source: str = "checkpoint") -> None:
    """Raise ``ValueError`` naming the first difference between ``expected`` (a mapping with
    ``observation_space`` and ``action_space`` records) and ``env``'s spaces, and, where the
    record names them (``env_id``, ``env_kwargs``, ``config``), the environment options
    that give the expected spaces."""
    spec = getattr(env, "spec", None)
    name = spec.id if spec is not None and getattr(spec, "id", None) else type(env).__name__
    for kind, space in (("observation", env.observation_space), ("action", env.action_space)):
        want = expected[f"{kind}_space"]
        if tuple(space.shape) != tuple(want["shape"]):
            raise ValueError(
                f"{source} expects {kind} shape {tuple(want['shape'])}, env {name} has "
                f"{tuple(space.shape)}{_how_to_match(expected)}"
            )
        for bound in ("low", "high"):
            w = np.asarray(want[bound], dtype=np.float64)
            h = np.asarray(getattr(space, bound), dtype=np.float64)
            if not np.allclose(w, h, rtol=1e-6, atol=1e-6, equal_nan=True):
                raise ValueError(
                    f"{source} expects {kind} {bound} {w.tolist()}, env {name} has "
                    f"{h.tolist()}{_how_to_match(expected)}"
                )
