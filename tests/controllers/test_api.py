"""The controller registry and the public names of the CBF-QP module."""

import gymnasium as gym
import numpy as np
import pytest

import controllers
import safenav


def test_unknown_name_raises_key_error_listing_the_known_ones():
    env = gym.make("safenav/Nav2D-v0")
    with pytest.raises(KeyError) as err:
        controllers.make("nope", env)
    for name in ("nominal", "cbf_qp", "mpc_cbf", "policy", "shielded"):
        assert name in str(err.value)


@pytest.mark.parametrize("name", ["cbf_qp", "shielded"])
def test_registered_filters_follow_the_protocol(name):
    env = gym.make("safenav/AUV2D-v0")
    kwargs = {"inner": controllers.make("nominal", env)} if name == "shielded" else {}
    ctrl = controllers.make(name, env, **kwargs)
    assert isinstance(ctrl, safenav.Controller)
    obs, info = env.reset(seed=0)
    ctrl.reset(seed=0)
    a = ctrl.act(obs, info)
    assert a.dtype == np.float32 and a.shape == env.action_space.shape
    assert env.action_space.contains(a)
    res = ctrl.last_result
    assert res.status in ("passthrough", "solved") and res.slack == 0.0
    assert res.solve_time > 0.0 and res.min_h == pytest.approx(info["h"])


def test_unknown_filter_option_is_a_value_error():
    env = gym.make("safenav/Nav2D-v0")
    with pytest.raises(ValueError, match="unknown CBF-QP option"):
        controllers.make("cbf_qp", env, gian=1.0)


def test_filter_classes_are_exported_lazily():
    import controllers.cbf_qp

    assert controllers.CBFQPFilter is controllers.cbf_qp.CBFQPFilter
    assert controllers.FilterResult is controllers.cbf_qp.FilterResult


def test_mpc_classes_are_exported_lazily():
    import controllers.mpc_cbf

    assert controllers.MPCCBF is controllers.mpc_cbf.MPCCBF
    assert controllers.MPCConfig is controllers.mpc_cbf.MPCConfig
