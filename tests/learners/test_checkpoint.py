"""checkpoint.pt and policy.npz round trips; the numpy PolicyController; mismatched envs."""

import json
import re
import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch

import learners
import safenav  # noqa: F401  (registers the ids)
from controllers.policy import PolicyController
from learners.checkpoint import load_checkpoint
from learners.config import TrainConfig

ENV = "safenav/Nav2D-v0"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("run")
    learners.train(
        env=ENV,
        method="cac",
        seed=0,
        steps=640,
        out=out,
        progress=False,
        learning_starts=160,
        stage2_critic_warmup=2,
        updates_per_step=0.5,
        actor_hidden=(32, 32),
        critic_hidden=(32, 32),
        batch_size=32,
        command="pytest test_checkpoint",
    )
    return out


def test_run_directory_contents(run_dir):
    for name in ("config.json", "log.csv", "checkpoint.pt", "policy.npz", "summary.json"):
        assert (run_dir / name).is_file(), name
    cfg = TrainConfig.from_dict(json.loads((run_dir / "config.json").read_text()))
    assert cfg.method == "cac" and cfg.actor_hidden == (32, 32)


def test_checkpoint_holds_everything(run_dir):
    state = load_checkpoint(run_dir / "checkpoint.pt")
    for key in (
        "actor",
        "q1",
        "q1_targ",
        "q2",
        "q2_targ",
        "actor_opt",
        "q1_opt",
        "q2_opt",
        "alpha_opt",
        "log_alpha",
        "rms_v",
        "config",
        "env_id",
        "env_kwargs",
        "observation_space",
        "action_space",
        "versions",
        "torch_generator",
    ):
        assert key in state, key
    assert state["env_id"] == ENV
    assert state["observation_space"]["shape"] == [21]
    assert state["versions"]["torch"].startswith("2.")
    assert TrainConfig.from_dict(state["config"]).method == "cac"


def test_policy_controller_matches_the_actor(run_dir):
    env = gym.make(ENV)
    ctrl = PolicyController(env, run_dir / "policy.npz")
    assert ctrl.metadata["env_id"] == ENV and ctrl.metadata["method"] == "cac"
    assert ctrl.metadata["command"] == "pytest test_checkpoint"
    critic = learners.load_critic(run_dir)
    obs, info = env.reset(seed=5)
    ctrl.reset(seed=5)
    for _ in range(20):
        a = ctrl.act(obs, info)
        with torch.no_grad():
            ref = critic.actor.act_mean(torch.as_tensor(obs)[None])[0].numpy()
        assert a.shape == env.action_space.shape and a.dtype == np.float32
        np.testing.assert_allclose(a, ref, atol=1e-5)
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    # A run directory works as well as the file.
    np.testing.assert_array_equal(
        PolicyController(env, run_dir).act(obs, info), ctrl.act(obs, info)
    )


def test_certificate_from_checkpoint(run_dir):
    critic = learners.load_critic(run_dir / "checkpoint.pt")
    env = gym.make(ENV)
    obs = np.stack([env.reset(seed=s)[0] for s in range(4)])
    c = learners.certificate(run_dir, obs)
    assert c.shape == (4,) and np.all(np.isfinite(c))
    np.testing.assert_allclose(c, critic.certificate(obs))
    np.testing.assert_allclose(critic.certificate(obs[0]), c[0])
    with torch.no_grad():
        v = critic.q1(torch.as_tensor(obs), critic.actor.act_mean(torch.as_tensor(obs)))
    np.testing.assert_allclose(
        critic.certificate(obs, action="mean"),
        (1 - critic.gamma) * v.min(0).values.numpy(),
        rtol=1e-6,
    )


def test_mismatched_env_raises_with_the_mismatch(run_dir):
    with pytest.raises(
        ValueError,
        match=r"checkpoint expects observation shape \(21,\), "
        r"env safenav/AUV2D-v0 has \(15,\)",
    ):
        PolicyController(gym.make("safenav/AUV2D-v0"), run_dir / "policy.npz")
    with pytest.raises(
        ValueError,
        match=r"checkpoint expects observation shape \(21,\), "
        r"env safenav/CartPoleSafe-v0 has \(5,\)",
    ):
        PolicyController(gym.make("safenav/CartPoleSafe-v0"), run_dir)


def test_load_critic_checks_the_env(run_dir):
    learners.load_critic(run_dir, env=gym.make(ENV))
    with pytest.raises(ValueError, match=r"checkpoint expects observation shape \(21,\), env "):
        learners.load_critic(run_dir, env=gym.make("safenav/AUV2D-v0"))


def test_mismatched_bounds_raise(run_dir):
    env = gym.make(ENV)
    env.action_space = gym.spaces.Box(-2.0, 2.0, env.action_space.shape, np.float32)
    with pytest.raises(ValueError, match="checkpoint expects action low"):
        PolicyController(env, run_dir)


def test_bad_policy_paths(run_dir, tmp_path):
    env = gym.make(ENV)
    with pytest.raises(ValueError, match="training checkpoint"):
        PolicyController(env, run_dir / "checkpoint.pt")
    with pytest.raises(FileNotFoundError):
        PolicyController(env, tmp_path / "missing.npz")
    np.savez(tmp_path / "bad.npz", layer0_weight=np.zeros((2, 2)))
    with pytest.raises(ValueError, match="no metadata"):
        PolicyController(env, tmp_path / "bad.npz")


def test_controllers_do_not_import_torch():
    import subprocess
    import sys

    code = (
        "import sys, controllers.policy; "
        "bad = [m for m in ('torch', 'learners') if m in sys.modules]; "
        "sys.exit(1 if bad else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


def test_command_line_entry_point(tmp_path):
    import subprocess
    import sys

    cmd = [
        sys.executable,
        "-m",
        "learners.train",
        "--env",
        "safenav/CartPoleSafe-v0",
        "--method",
        "balanced",
        "--seed",
        "1",
        "--steps",
        "320",
        "--out",
        str(tmp_path),
        "--learning-starts",
        "160",
        "--updates-per-step",
        "0.5",
        "--actor-hidden",
        "16,16",
        "--critic-hidden",
        "16,16",
        "--batch-size",
        "16",
        "--no-progress",
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    assert "env-steps/s" in out and "updates/s" in out
    meta = PolicyController(gym.make("safenav/CartPoleSafe-v0"), tmp_path).metadata
    assert meta["command"].startswith("python -m learners.train --env safenav/CartPoleSafe-v0")
    assert meta["method"] == "balanced" and meta["seed"] == 1


def test_pretrained_lookup(tmp_path, monkeypatch, run_dir):
    import learners.checkpoint as ck

    monkeypatch.setattr(ck, "PRETRAINED_DIR", tmp_path)
    msg = re.escape("python -m learners.reproduce --env safenav/AUV2D-v0 --methods balanced")
    with pytest.raises(FileNotFoundError, match=msg):
        learners.pretrained("safenav/AUV2D-v0", "balanced")
    with pytest.raises(ValueError, match="unknown method"):
        learners.pretrained("safenav/AUV2D-v0", "sac")
    shipped = tmp_path / "safenav__Nav2D-v0" / "cac"
    shutil.copytree(run_dir, shipped)
    assert learners.pretrained(ENV, "cac") == shipped
    PolicyController(gym.make(ENV), learners.pretrained(ENV, "cac"))


def test_a_nested_dataclass_env_option_trains_saves_and_loads(tmp_path):
    """A study passes env options coerced to dataclasses (e.g. the AUV's sonar): the run's
    config, checkpoint (weights_only) and policy.npz metadata all hold them as plain data."""
    from safenav.sensors import RangeFinder

    sonar = RangeFinder(9, 2.0 * np.pi * 8 / 9, 8.0, 0.05)
    cfg = TrainConfig(env_id="safenav/AUV2D-v0", env_kwargs={"sensor": sonar, "max_steps": 50})
    assert cfg.env_kwargs["sensor"] == {"n_beams": 9, "fov": sonar.fov, "max_range": 8.0,
                                        "noise_std": 0.05}
    out = tmp_path / "run"
    learners.train(env="safenav/AUV2D-v0", method="cac", seed=0, steps=160, out=out,
                   progress=False, env_kwargs={"sensor": sonar, "max_steps": 50},
                   learning_starts=64, stage2_critic_warmup=2, num_envs=4,
                   actor_hidden=(8,), critic_hidden=(8,), batch_size=16)
    assert load_checkpoint(out)["env_kwargs"]["sensor"]["fov"] == sonar.fov
    assert json.loads((out / "config.json").read_text())["env_kwargs"]["sensor"]["fov"] == sonar.fov
    env = gym.make("safenav/AUV2D-v0", sensor={"fov": sonar.fov}, max_steps=50)
    ctrl = PolicyController(env, out / "policy.npz")
    obs, info = env.reset(seed=0)
    assert ctrl.act(obs, info).shape == (2,)


def test_policy_action_noise_is_seeded_and_off_by_default(run_dir):
    env = gym.make(ENV)
    obs, info = env.reset(seed=0)
    plain = PolicyController(env, run_dir)
    mean = plain.act(obs, info)
    noisy = PolicyController(env, run_dir, action_noise=0.3)
    noisy.reset(seed=7)
    a1 = [noisy.act(obs, info) for _ in range(3)]
    noisy.reset(seed=7)
    a2 = [noisy.act(obs, info) for _ in range(3)]
    assert all(np.array_equal(x, y) for x, y in zip(a1, a2, strict=True))  # seeded
    assert not np.array_equal(a1[0], a1[1])                                  # noisy
    assert all(env.action_space.contains(a) for a in a1)
    # the noise is added before the tanh: atanh(action) - atanh(mean) ~ N(0, 0.3^2)
    noisy.reset(seed=1)
    z = np.array([np.arctanh(np.clip(noisy.act(obs, info), -0.999999, 0.999999))
                  for _ in range(2000)]) - np.arctanh(np.clip(mean, -0.999999, 0.999999))
    assert abs(z.mean()) < 0.03 and abs(z.std() - 0.3) < 0.03
    plain.reset(seed=3)
    assert np.array_equal(plain.act(obs, info), mean)   # default: deterministic
    for bad in (-0.1, float("nan")):
        with pytest.raises(ValueError, match="action_noise"):
            PolicyController(env, run_dir, action_noise=bad)


def test_cli_widths_accept_lists_and_reject_words():
    from learners.training import build_parser

    p = build_parser()
    for text in ("128,128", "[128, 128]", "(128,128)"):
        assert p.parse_args(["--out", "x", "--actor-hidden", text]).actor_hidden == (128, 128)
    with pytest.raises(SystemExit):
        p.parse_args(["--out", "x", "--critic-hidden", "wide"])
