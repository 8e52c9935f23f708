"""The replay buffer: FIFO overwrite and sampling from the most recent rows."""

import numpy as np
import pytest

from learners.buffer import ReplayBuffer


def _filled(capacity: int, n: int) -> ReplayBuffer:
    """A buffer that has received rows 0..n-1, each row's obs[0] its index."""
    buf = ReplayBuffer(capacity, obs_dim=2, act_dim=1)
    for start in range(0, n, 3):
        k = min(3, n - start)
        idx = np.arange(start, start + k, dtype=np.float32)
        f = np.zeros(k, np.float32)
        buf.add(obs=np.stack([idx, idx], 1), action=f[:, None], next_obs=np.stack([idx, idx], 1),
                r1=f, r2=f, r_dense=f, collision=f.astype(bool), goal=f.astype(bool),
                truncated=f.astype(bool), l_next=f)
    return buf


@pytest.mark.parametrize("capacity, n", [(50, 20), (10, 23), (10, 30)])
def test_sample_recent_draws_only_the_last_window_rows(capacity, n):
    buf = _filled(capacity, n)
    rng = np.random.default_rng(0)
    got = buf.sample_recent(2000, 4, rng).obs[:, 0]
    assert set(got.astype(int)) == {n - 4, n - 3, n - 2, n - 1}  # all four, nothing older
    held = buf.sample_recent(4000, 10**6, rng).obs[:, 0]  # a window beyond the buffer
    assert set(held.astype(int)) == set(range(n - min(n, capacity), n))


def test_sample_recent_errors():
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(5, 2, 1).sample_recent(3, 2, np.random.default_rng(0))
    with pytest.raises(ValueError, match="window"):
        _filled(5, 5).sample_recent(3, 0, np.random.default_rng(0))
