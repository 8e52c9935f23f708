"""Replay buffer: preallocated numpy ring, one row per transition.

Episode ends are stored as three separate flags, because each critic gives them its own
meaning (DESIGN.md §1): ``collision`` (absorbing, unsafe), ``goal`` (absorbing, safe; only
where the task's goal is absorbing) and ``truncated`` (a time limit: NOT terminal, the
target bootstraps from ``next_obs``, which is the finished episode's last observation).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["Batch", "ReplayBuffer"]


class Batch(NamedTuple):
    obs: np.ndarray
    action: np.ndarray
    next_obs: np.ndarray
    r1: np.ndarray
    r2: np.ndarray
    r_dense: np.ndarray
    collision: np.ndarray
    goal: np.ndarray
    truncated: np.ndarray
    l_next: np.ndarray


class ReplayBuffer:
    """Fixed-capacity FIFO of transitions; rows are overwritten oldest first."""

    def __init__(self, capacity: int, obs_dim: int, act_dim: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        f32 = np.float32
        self.obs = np.zeros((capacity, obs_dim), f32)
        self.action = np.zeros((capacity, act_dim), f32)
        self.next_obs = np.zeros((capacity, obs_dim), f32)
        self.r1 = np.zeros(capacity, f32)
        self.r2 = np.zeros(capacity, f32)
        self.r_dense = np.zeros(capacity, f32)
        self.collision = np.zeros(capacity, bool)
        self.goal = np.zeros(capacity, bool)
        self.truncated = np.zeros(capacity, bool)
        self.l_next = np.zeros(capacity, f32)
        self.pos = 0
        self.size = 0

    _FIELDS = Batch._fields

    def add(self, **rows: np.ndarray) -> None:
        """Append a batch of transitions (every field of :class:`Batch`, same length)."""
        if set(rows) != set(self._FIELDS):
            raise ValueError(f"add() needs exactly the fields {self._FIELDS}; got {sorted(rows)}")
        if np.any(rows["collision"] & rows["goal"]):
            raise ValueError("a transition cannot be both a collision and a goal")
        n = len(rows["obs"])
        idx = (self.pos + np.arange(n)) % self.capacity
        for name in self._FIELDS:
            getattr(self, name)[idx] = rows[name]
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        idx = rng.integers(0, self.size, size=batch_size)
        return self._rows(idx)

    def sample_recent(self, batch_size: int, window: int, rng: np.random.Generator) -> Batch:
        """Sample uniformly, with replacement, from the ``window`` most recently added rows
        (all rows while fewer are held)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        back = rng.integers(0, min(window, self.size), size=batch_size)
        return self._rows((self.pos - 1 - back) % self.capacity)

    def _rows(self, idx: np.ndarray) -> Batch:
        return Batch(*(getattr(self, name)[idx] for name in self._FIELDS))

    def state_dict(self) -> dict[str, np.ndarray | int]:
        d: dict[str, np.ndarray | int] = {n: getattr(self, n)[: self.size] for n in self._FIELDS}
        d["pos"], d["size"], d["capacity"] = self.pos, self.size, self.capacity
        return d

    def load_state_dict(self, d: dict) -> None:
        """Restore :meth:`state_dict`; a buffer that never wrapped may grow into a larger one."""
        cap, size, pos = int(d["capacity"]), int(d["size"]), int(d["pos"])
        if cap != self.capacity:
            wrapped = size == cap and pos != 0
            if wrapped or size > self.capacity:
                raise ValueError(
                    f"cannot restore a buffer of capacity {cap} (holding {size}) "
                    f"into one of capacity {self.capacity}"
                )
            pos = size % self.capacity
        self.size, self.pos = size, pos
        for n in self._FIELDS:
            getattr(self, n)[:size] = d[n]
