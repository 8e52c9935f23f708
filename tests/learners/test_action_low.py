"""TrainConfig.action_low: a floor on the actions the policy applies, the same in training
and in every deployment path, with the replay keeping the policy's own actions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from controllers.policy import PolicyController
from learners.config import TrainConfig
from learners.deploy import CertificateFilter, StochasticPolicy
from learners.trainer import Trainer
from learners.training import build_parser

AUV = "safenav/AUV2D-v0"
SMALL = dict(actor_hidden=(32, 32), critic_hidden=(32, 32), batch_size=32, num_envs=4)
FLOOR = (0.0, -1.0)  # forward-only surge, the yaw moment free


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


def test_config_accepts_floors_and_names_what_is_wrong():
    cfg = TrainConfig(action_low=[0, -1])  # a TOML array
    assert cfg.action_low == (0.0, -1.0) and all(type(x) is float for x in cfg.action_low)
    assert TrainConfig.from_dict(cfg.to_dict()).action_low == (0.0, -1.0)
    assert TrainConfig.from_dict(TrainConfig().to_dict()).action_low is None
    args = build_parser().parse_args(["--out", "x", "--action-low", "0,-1"])
    assert args.action_low == (0.0, -1.0)
    for bad in ((1.0,), (), (-1.5, 0.0), (True, 0.0), ("0", -1.0)):
        with pytest.raises(ValueError, match="action_low"):
            TrainConfig(action_low=bad)


def test_trainer_checks_the_floor_against_the_action_space():
    cfg = TrainConfig(env_id=AUV, steps=2000, action_low=(0.0,), **SMALL)
    with pytest.raises(ValueError, match=r"action_low has 1 floors.*2 dimensions"):
        Trainer(cfg, None, progress=False)


def _recording(env):
    """``env`` with every action it is stepped with recorded in ``env.applied``."""
    env.applied, step = [], env.step

    def recorded(actions):
        env.applied.append(np.array(actions, copy=True))
        return step(actions)

    env.step = recorded
    return env


def _run(tmp_path):
    import safenav

    env = _recording(safenav.make_vec(AUV, SMALL["num_envs"]))
    cfg = TrainConfig(env_id=AUV, method="cac", seed=2, steps=800, learning_starts=200,
                      stage2_critic_warmup=5, updates_per_step=0.5, action_low=FLOOR, **SMALL)
    tr = Trainer(cfg, tmp_path, env=env, progress=False)
    tr.train()
    return tr, env


def test_training_applies_the_floor_and_replays_the_policys_own_actions(tmp_path):
    tr, env = _run(tmp_path)
    applied = np.concatenate(env.applied)
    assert applied.shape[1] == 2 and len(applied) >= 800
    assert applied[:, 0].min() >= 0.0            # no reverse thrust was ever applied
    assert applied[:, 1].min() < -0.5            # the yaw moment is not floored
    # The replay keeps the actions before the floor, row for row with what was applied.
    kept = tr.buffer.action[: tr.buffer.size]
    assert len(kept) == len(applied)
    assert kept[:, 0].min() < -0.5
    np.testing.assert_array_equal(np.maximum(kept, np.float32(FLOOR)), applied)
    ckpt = torch.load(tmp_path / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert ckpt["config"]["action_low"] == [0.0, -1.0]


def test_every_deployment_path_applies_the_floor(tmp_path):
    _run(tmp_path)
    env = gym.make(AUV)
    obs, _ = env.reset(seed=3)
    policy = PolicyController(env, tmp_path)
    assert policy.metadata["action_low"] == [0.0, -1.0]
    noisy = PolicyController(env, tmp_path, action_noise=3.0)
    stochastic = StochasticPolicy(env, tmp_path / "checkpoint.pt")
    strict = CertificateFilter(env, tmp_path / "checkpoint.pt", threshold=1.0, samples=16)
    lax = CertificateFilter(env, tmp_path / "checkpoint.pt", threshold=1e-9)
    rng = np.random.default_rng(0)
    surges = {k: [] for k in ("policy", "noisy", "stochastic", "strict", "lax")}
    for _ in range(40):
        for name, ctrl in (("policy", policy), ("noisy", noisy), ("stochastic", stochastic),
                           ("strict", strict), ("lax", lax)):
            surges[name].append(float(ctrl.act(obs, {})[0]))
        obs, *_ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
    for name, s in surges.items():
        assert min(s) >= 0.0, name
    # The floor binds: with wide noise some surge samples fall below it and are floored
    # to exactly 0, which an unfloored tanh would almost surely never return.
    assert 0.0 in surges["noisy"] and 0.0 in surges["stochastic"]
    np.testing.assert_allclose(surges["lax"], surges["policy"], atol=1e-5)


def test_a_policy_file_whose_floor_does_not_fit_the_env_is_refused(tmp_path):
    import json

    _run(tmp_path)
    with np.load(tmp_path / "policy.npz") as data:
        arrays = dict(data)
    meta = json.loads(str(arrays["metadata"]))
    meta["action_low"] = [0.0]
    arrays["metadata"] = np.array(json.dumps(meta))
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ValueError, match="action_low has 1 floors"):
        PolicyController(gym.make(AUV), tmp_path / "bad.npz")
