"""TrainConfig validation messages and the command line generated from it."""

import dataclasses

import pytest

from learners.config import METHODS, TrainConfig
from learners.training import build_parser


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("method", "sac", "TrainConfig.method must be one of"),
        ("gamma", 1.0, "TrainConfig.gamma must lie in"),
        ("delta", -0.1, "TrainConfig.delta must lie in"),
        ("delta", 1.0, "TrainConfig.delta must lie in"),
        ("stage2_step", "adam", "Adam would break"),
        ("task_reward", "sparse", "TrainConfig.task_reward"),
        ("mix_weight", 1.5, "TrainConfig.mix_weight"),
        ("steps", 5e3, "TrainConfig.steps must be an integer"),
        ("num_envs", 0, "TrainConfig.num_envs must be >= 1"),
        ("actor_hidden", (256, 0), "TrainConfig.actor_hidden"),
        ("critic_hidden", [256], "TrainConfig.critic_hidden"),
        ("stage1_fraction", 1.0, "TrainConfig.stage1_fraction"),
        ("updates_per_step", 0.0, "TrainConfig.updates_per_step"),
        ("v1_target_action", "max", "TrainConfig.v1_target_action"),
        ("actor_lr", -1e-3, "TrainConfig.actor_lr"),
        ("learning_starts", -1, "TrainConfig.learning_starts"),
        ("env_kwargs", None, "TrainConfig.env_kwargs"),
    ],
)
def test_invalid_fields_name_themselves(field, value, message):
    with pytest.raises(ValueError, match=message):
        TrainConfig(**{field: value})


def test_every_field_has_a_one_line_doc():
    from learners.training import _doc

    for f in dataclasses.fields(TrainConfig):
        assert _doc(f.name), f.name


def test_stage_split():
    assert TrainConfig(method="cac", steps=1000, stage1_fraction=0.3).stage_steps() == [
        ("stage1", 300),
        ("stage2", 700),
    ]
    assert TrainConfig(method="safety_only", steps=1000).stage_steps() == [("stage1", 1000)]
    assert TrainConfig(method="balanced", steps=1000).stage_steps() == [("single", 1000)]
    assert set(METHODS) == {"cac", "safety_only", "goal_only", "balanced", "unrestricted"}


def test_round_trip_through_dict():
    cfg = TrainConfig(
        method="balanced", mix_weight=0.2, critic_hidden=(64, 64), env_kwargs={"max_steps": 50}
    )
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown TrainConfig field"):
        TrainConfig.from_dict({"lr": 1.0})


def test_command_line_covers_every_field():
    args = build_parser().parse_args(
        [
            "--env",
            "safenav/AUV2D-v0",
            "--method",
            "unrestricted",
            "--seed",
            "3",
            "--steps",
            "1000",
            "--out",
            "x",
            "--critic-hidden",
            "128,128",
            "--target-entropy",
            "none",
            "--train-safety-critic",
            "false",
            "--env-kwargs",
            '{"max_steps": 10}',
            "--delta",
            "0.2",
        ]
    )
    fields = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)}
    cfg = TrainConfig(**fields)
    assert cfg.env_id == "safenav/AUV2D-v0" and cfg.method == "unrestricted"
    assert cfg.critic_hidden == (128, 128) and cfg.target_entropy is None
    assert cfg.train_safety_critic is False and cfg.env_kwargs == {"max_steps": 10}
    assert cfg.delta == 0.2 and cfg.seed == 3
