"""Box spaces as data, and the check that a saved policy fits an environment.

A trained policy records its observation and action spaces (:func:`space_dict`); loading
it into an environment whose spaces differ fails with a message naming the difference
(:func:`check_spaces`). Learners write these records; controllers read them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["check_spaces", "space_dict"]


def space_dict(space) -> dict[str, Any]:
    """A Box space as JSON-able data (shape, low, high, dtype)."""
    return {
        "shape": [int(s) for s in space.shape],
        "low": np.asarray(space.low).tolist(),
        "high": np.asarray(space.high).tolist(),
        "dtype": str(space.dtype),
    }


def check_spaces(expected: dict[str, Any], env, source: str = "checkpoint") -> None:
    """Raise ``ValueError`` naming the first difference between ``expected`` (a mapping with
    ``observation_space`` and ``action_space`` records) and ``env``'s spaces."""
    spec = getattr(env, "spec", None)
    name = spec.id if spec is not None and getattr(spec, "id", None) else type(env).__name__
    for kind, space in (("observation", env.observation_space), ("action", env.action_space)):
        want = expected[f"{kind}_space"]
        if tuple(space.shape) != tuple(want["shape"]):
            raise ValueError(
                f"{source} expects {kind} shape {tuple(want['shape'])}, env {name} has "
                f"{tuple(space.shape)}"
            )
        for bound in ("low", "high"):
            w = np.asarray(want[bound], dtype=np.float64)
            h = np.asarray(getattr(space, bound), dtype=np.float64)
            if not np.allclose(w, h, rtol=1e-6, atol=1e-6, equal_nan=True):
                raise ValueError(
                    f"{source} expects {kind} {bound} {w.tolist()}, env {name} has {h.tolist()}"
                )
