"""learners.averaging: the weight average of a run's last policy snapshots."""

from __future__ import annotations

import json

import numpy as np
import pytest

import learners
from controllers.policy import load_policy
from learners import averaging

ENV = "safenav/Nav2D-v0"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("avg") / "run"
    learners.train(env=ENV, method="cac", seed=0, steps=1200, out=out, progress=False,
                   stage1_fraction=0.25, learning_starts=300, stage2_critic_warmup=5,
                   updates_per_step=1.0, actor_hidden=(32, 32), critic_hidden=(32, 32),
                   batch_size=64, num_envs=8, policy_snapshot_every=200)
    return out


def _arrays(path):
    with np.load(path) as d:
        return {k: d[k] for k in d.files if k != "metadata"}, json.loads(str(d["metadata"]))


def test_average_is_the_parameter_mean_of_the_window(run):
    pols = averaging.run_policies(run)
    steps = [s for s, _ in pols]
    assert steps == sorted(steps) and steps[-1] == 1200 and len(set(steps)) == len(steps)
    path = averaging.average_policy(run, last_fraction=0.5)
    assert path == run / "policy_averaged.npz"
    avg, meta = _arrays(path)
    window = [(s, p) for s, p in pols if s >= 600]
    assert meta["averaged"]["env_steps"] == [s for s, _ in window] and len(window) >= 3
    members = [_arrays(p)[0] for _, p in window]
    for k, v in avg.items():
        assert v.dtype == np.float32
        np.testing.assert_allclose(v, np.mean([m[k] for m in members], axis=0), atol=1e-6)
    # not one of its members
    assert all(any(not np.allclose(avg[k], m[k]) for k in avg) for m in members)


def test_averaged_policy_loads_and_acts(run):
    import gymnasium as gym

    import controllers
    import safenav  # noqa: F401  (registers the environments)

    path = averaging.average_policy(run, last_fraction=0.5, out=run / "avg.npz")
    env = gym.make(ENV)
    obs, info = env.reset(seed=0)
    pi = controllers.make("policy", env, checkpoint=path)
    pi.reset(seed=0)
    assert env.action_space.contains(np.asarray(pi.act(obs, info), dtype=np.float32))
    assert averaging.main([str(run), "--last-fraction", "0.5", "--out", str(run / "b.npz")]) \
        == run / "b.npz"
    np.testing.assert_array_equal(_arrays(run / "b.npz")[0]["layer0_weight"],
                                  _arrays(path)[0]["layer0_weight"])


def test_bad_windows_and_files_are_refused_with_the_fix(run, tmp_path):
    with pytest.raises(ValueError, match="inside Stage 1"):
        averaging.average_policy(run, last_fraction=0.9)  # Stage 1 ends at 300 of 1200
    with pytest.raises(ValueError, match=r"last_fraction must be in \(0, 1\]"):
        averaging.average_policy(run, last_fraction=0.0)
    with pytest.raises(ValueError, match="at least two"):
        averaging.average_policy(run, last_fraction=0.01)
    with pytest.raises(FileNotFoundError, match=r"no config\.json"):
        averaging.average_policy(tmp_path)
    with pytest.raises(SystemExit, match="inside Stage 1"):
        averaging.main([str(run), "--last-fraction", "0.9"])
    # a snapshot of another architecture in the window
    bad = tmp_path / "run"
    (bad / "snapshots").mkdir(parents=True)
    (bad / "config.json").write_text((run / "config.json").read_text())
    for s, p in averaging.run_policies(run):
        (bad / "snapshots" / f"policy_{s:09d}.npz").write_bytes(p.read_bytes())
    arrays, meta = _arrays(bad / "snapshots" / "policy_000001200.npz")
    arrays["layer0_weight"] = arrays["layer0_weight"][:, :-1]
    np.savez(bad / "snapshots" / "policy_000001200.npz", metadata=np.array(json.dumps(meta)),
             **arrays)
    with pytest.raises(ValueError, match="layers differ"):
        averaging.average_policy(bad, last_fraction=0.5)
    with pytest.raises(ValueError, match="layers differ"):
        averaging.committee_policy(bad, last_fraction=0.5)
    with pytest.raises(ValueError, match="inside Stage 1"):
        averaging.committee_policy(run, last_fraction=0.9)


def _members_action(paths, obs):
    """tanh of the members' mean pre-tanh output, computed member by member."""
    pre = []
    for p in paths:
        x = obs.astype(np.float64)
        layers, _ = load_policy(p)
        for i, (w, b) in enumerate(layers):
            x = w.astype(np.float64) @ x + b
            if i < len(layers) - 1:
                x = np.maximum(x, 0.0)
        pre.append(x)
    return np.tanh(np.mean(pre, axis=0))


def test_committee_acts_as_the_tanh_of_its_members_mean_output(run):
    import gymnasium as gym

    import controllers
    import safenav  # noqa: F401  (registers the environments)

    path = averaging.committee_policy(run, last_fraction=0.5)
    assert path == run / "policy_committee.npz"
    arrays, meta = _arrays(path)
    window = [p for s, p in averaging.run_policies(run) if s >= 600]
    assert meta["committee"]["files"] == [str(p) for p in window] and len(window) >= 3
    assert meta["n_layers"] == len(load_policy(window[-1])[0])
    hidden = load_policy(window[-1])[0][0][0].shape[0]
    assert arrays["layer0_weight"].shape[0] == len(window) * hidden
    env = gym.make(ENV)
    pi = controllers.make("policy", env, checkpoint=path)
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs = env.observation_space.sample().astype(np.float32) * rng.uniform(0.1, 1.0)
        np.testing.assert_allclose(pi.act(obs), _members_action(window, obs), atol=2e-5)
    # the committee is not its last member
    one = _members_action(window[-1:], obs)
    assert not np.allclose(one, _members_action(window, obs), atol=1e-4)
    assert averaging.main([str(run), "--committee", "--last-fraction", "0.5", "--out",
                           str(run / "c.npz")]) == run / "c.npz"
    np.testing.assert_array_equal(_arrays(run / "c.npz")[0]["layer1_weight"],
                                  arrays["layer1_weight"])


def test_stage2_start():
    from learners.config import TrainConfig

    assert TrainConfig(method="cac", steps=1000, stage1_fraction=0.25).stage2_start() == 250
    assert TrainConfig(method="unrestricted", steps=1000).stage2_start() == 500
    for m in ("safety_only", "goal_only", "balanced"):
        assert TrainConfig(method=m, steps=1000).stage2_start() is None
