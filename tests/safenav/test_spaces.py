"""safenav.spaces: a saved policy's space record against an environment's spaces."""

import gymnasium as gym
import pytest

import safenav  # noqa: F401  (registers the environments)
from safenav.spaces import check_spaces, deployment_options, space_dict


def record(env_id: str, env_kwargs: dict, eval_env_kwargs: dict | None = None) -> dict:
    env = gym.make(env_id, **(eval_env_kwargs if eval_env_kwargs is not None else env_kwargs))
    return {"env_id": env_id, "env_kwargs": env_kwargs,
            "config": {"env_kwargs": env_kwargs, "eval_env_kwargs": eval_env_kwargs},
            "observation_space": space_dict(env.observation_space),
            "action_space": space_dict(env.action_space)}


def test_matching_spaces_pass():
    check_spaces(record("safenav/AUV2D-v0", {"velocity_obs": "both"}),
                 gym.make("safenav/AUV2D-v0", velocity_obs="both"))


def test_deployment_options_prefer_the_evaluation_options():
    train = {"velocity_obs": "both", "approach_prob": 0.5}
    assert deployment_options(record("safenav/AUV2D-v0", train, {"velocity_obs": "both"})) == {
        "velocity_obs": "both"}
    assert deployment_options(record("safenav/AUV2D-v0", {"velocity_obs": "both"})) == {
        "velocity_obs": "both"}
    assert deployment_options({"observation_space": {}, "action_space": {}}) is None


def test_a_mismatch_says_which_environment_the_policy_was_made_for():
    rec = record("safenav/AUV2D-v0", {"velocity_obs": "both", "approach_prob": 0.5},
                 {"velocity_obs": "both"})
    with pytest.raises(ValueError, match=r"observation shape \(17,\), env safenav/AUV2D-v0 has "
                       r"\(15,\); it was made for gymnasium\.make\('safenav/AUV2D-v0', "
                       r"velocity_obs='both'\)$"):
        check_spaces(rec, gym.make("safenav/AUV2D-v0"))
    with pytest.raises(ValueError, match=r"with default options$"):
        check_spaces(record("safenav/AUV2D-v0", {}), gym.make("safenav/Nav2D-v0"))


def test_a_record_without_its_environment_still_names_the_mismatch():
    rec = record("safenav/AUV2D-v0", {})
    del rec["env_id"], rec["env_kwargs"], rec["config"]
    with pytest.raises(ValueError, match=r"env safenav/Nav2D-v0 has \(21,\)$"):
        check_spaces(rec, gym.make("safenav/Nav2D-v0"))
