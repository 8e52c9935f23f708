"""learners.deploy: the numpy safety critic and the certificate filter over the actor."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import learners
from controllers.policy import PolicyController
from learners.deploy import CertificateFilter, NumpySafetyCritic

NAV = "safenav/Nav2D-v0"


@pytest.fixture(scope="module")
def nav():
    env = gym.make(NAV)
    return env, learners.pretrained(NAV, "cac")


def _observations(env, n=20):
    obs, _ = env.reset(seed=5)
    out = [obs]
    rng = np.random.default_rng(0)
    for _ in range(n - 1):
        obs, *_ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        out.append(obs)
    return np.array(out)


def test_numpy_certificates_match_the_torch_critic(nav):
    env, ckpt = nav
    critic = learners.load_critic(ckpt)
    npc = NumpySafetyCritic(critic)
    obs = _observations(env)
    acts = np.random.default_rng(1).uniform(-1, 1, (len(obs), 2)).astype(np.float32)
    with torch.no_grad():
        ref = critic.q1(torch.as_tensor(obs), torch.as_tensor(acts)).min(0).values.numpy()
    got = np.array([npc.certificates(o, a[None])[0] for o, a in zip(obs, acts, strict=True)])
    np.testing.assert_allclose(got, (1 - critic.gamma) * ref, rtol=1e-4, atol=1e-5)
    # One observation against a batch of actions: the same numbers row by row.
    batch = npc.certificates(obs[0], acts)
    with torch.no_grad():
        ref0 = critic.q1(torch.as_tensor(np.repeat(obs[:1], len(acts), 0)),
                         torch.as_tensor(acts)).min(0).values.numpy()
    np.testing.assert_allclose(batch, (1 - critic.gamma) * ref0, rtol=1e-4, atol=1e-5)


def test_passthrough_is_the_deployed_policy_and_a_replacement_is_safer(nav):
    env, ckpt = nav
    deployed = PolicyController(env, ckpt)
    lax = CertificateFilter(env, ckpt, threshold=1e-9)
    strict = CertificateFilter(env, ckpt, threshold=1.0, samples=16)
    replaced = 0
    for obs in _observations(env):
        a = lax.act(obs, {})
        np.testing.assert_allclose(a, deployed.act(obs, {}), atol=1e-5)
        assert lax.last_result.status == "passthrough" and not lax.last_result.intervened
        b = strict.act(obs, {})
        r = strict.last_result
        assert r.status == "solved" and r.certificate >= r.nominal_certificate
        assert r.intervened == (not np.array_equal(b, a))
        assert np.all(np.abs(b) <= 1.0)
        replaced += r.intervened
    assert replaced > 0  # some sample of the actor beats its mean action by the critic


def test_filter_is_seeded_and_validates_its_options(nav):
    env, ckpt = nav
    obs = _observations(env, 8)
    f = CertificateFilter(env, ckpt, threshold=1.0, samples=8)

    def episode(seed):
        f.reset(seed=seed)
        return np.array([f.act(o, {}) for o in obs])

    np.testing.assert_array_equal(episode(3), episode(3))
    assert not np.array_equal(episode(3), episode(4))
    # A margin larger than any certificate gap keeps the mean action everywhere.
    wide = CertificateFilter(env, ckpt, threshold=1.0, samples=8, margin=10.0)
    narrow = CertificateFilter(env, ckpt, threshold=1.0, samples=8, margin=0.0)
    deployed = PolicyController(env, ckpt)
    changed = 0
    for o in obs:
        np.testing.assert_allclose(wide.act(o, {}), deployed.act(o, {}), atol=1e-5)
        assert wide.last_result.status == "solved" and not wide.last_result.intervened
        narrow.act(o, {})
        r = narrow.last_result
        changed += r.intervened
        assert not r.intervened or r.certificate > r.nominal_certificate
    assert changed > 0
    for bad, msg in (({"margin": -0.1}, "margin must be >= 0"),
                     ({"threshold": 0.0}, "threshold must be in"),
                     ({"threshold": 1.5}, "threshold must be in"),
                     ({"samples": 0}, "samples must be a positive integer"),
                     ({"samples": 2.5}, "samples must be a positive integer")):
        with pytest.raises(ValueError, match=msg):
            CertificateFilter(env, ckpt, **bad)
    with pytest.raises(ValueError, match="observation"):
        CertificateFilter(gym.make("safenav/AUV2D-v0"), ckpt)
