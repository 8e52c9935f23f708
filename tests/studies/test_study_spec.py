"""Malformed study files fail before any work, with a message naming the problem."""

from __future__ import annotations

import pytest

from studies.methods import scaled_model
from studies.spec import StudyError, coerce_env_options, parse_study

GOOD = """
[study]
name = "t"
envs = ["safenav/Nav2D-v0"]
methods = ["nominal"]
episodes = 3
"""


def parse(text: str, **kw):
    return parse_study(text, where="t.toml", **kw)


def test_good_study_expands_grid():
    s = parse(GOOD + '\n[[variants]]\nname = "a"\n[[variants]]\nname = "b"\n'
              'env_options = { sensor = { noise_std = 0.1 } }\n')
    assert [r.variant for r in s.runs] == ["a", "b"]
    assert s.episode_seeds == (1_000_000, 1_000_001, 1_000_002)
    assert s.runs[0].run_hash != s.runs[1].run_hash


@pytest.mark.parametrize(("edit", "message"), [
    ('methods = ["nominal", "teleport"]', "unknown method 'teleport'"),
    ('envs = ["safenav/Moon-v0"]', "unknown environment 'safenav/Moon-v0'"),
    ('episodes = 0', "episodes: must be an integer >= 1"),
    ('colour = "red"', "unknown key(s) ['colour']"),
])
def test_bad_study_table(edit, message):
    key = edit.split(" = ")[0]
    lines = [ln for ln in GOOD.splitlines() if not ln.startswith(key + " ")]
    with pytest.raises(StudyError) as e:
        parse("\n".join([*lines, edit]))
    assert message in str(e.value)
    assert "t.toml" in str(e.value)


@pytest.mark.parametrize(("extra", "message"), [
    ('[env_options."safenav/Nav2D-v0"]\nwarp_speed = 9', "unknown option 'warp_speed'"),
    ('[env_options."safenav/Nav2D-v0"]\nsensor = { beams = 4 }', "unknown option 'beams'"),
    ('[env_options."safenav/Nav2D-v0"]\nalpha0 = 1.5', "alpha0"),
    ('[env_options."safenav/AUV2D-v0"]\nmax_steps = 5', "not in study.envs"),
    ('[method_options.nominal]\ngain = 3', "gain"),
    ('[[variants]]\nname = "x"\nmodel_scale = { mass = -1 }', "positive factor"),
    ('[[variants]]\nname = "x"\nmodel_scale = { mass = 1.3 }', "Unicycle has none"),
    ('[profile]\nx = 1', "unknown top-level table(s) ['profile']"),
    ('[[variants]]\nname = "x"\nmethods = ["cbf-qp"]', "unknown method 'cbf-qp'"),
])
def test_bad_study_options(extra, message):
    with pytest.raises(StudyError) as e:
        parse(GOOD + "\n" + extra)
    assert message in str(e.value)


AUV_CAC = """
[study]
name = "t"
envs = ["safenav/AUV2D-v0"]
methods = ["cac"]
episodes = 3
"""


def test_recipes_choose_the_shipped_weights_per_study_and_variant():
    """learners.pretrained supplies the named recipe's weights; the study must give them
    the environment they were made for, or loading fails naming it."""
    from pathlib import Path

    dvl = '\n[env_options."safenav/AUV2D-v0"]\nvelocity_obs = "both"\n'
    default = parse(AUV_CAC + dvl).runs[0]
    paper = parse(AUV_CAC + '\n[recipes]\n"safenav/AUV2D-v0" = "paper"\n').runs[0]
    assert Path(paper.checkpoint).parent.name == "paper"
    assert Path(default.checkpoint).parent.name == "safenav__AUV2D-v0"
    assert paper.checkpoint_sha256 != default.checkpoint_sha256
    assert paper.run_hash != default.run_hash
    both = parse(AUV_CAC + '\n[[variants]]\nname = "new"\nenv_options = { velocity_obs = '
                 '"both" }\n[[variants]]\nname = "old"\nrecipes = { "safenav/AUV2D-v0" = '
                 '"paper" }\n')
    assert [r.checkpoint_sha256 for r in both.runs] == [default.checkpoint_sha256,
                                                         paper.checkpoint_sha256]
    with pytest.raises(StudyError, match=r"made for gymnasium\.make\('safenav/AUV2D-v0', "
                       r"velocity_obs='both'\)"):
        parse(AUV_CAC)  # the default AUV2D policies observe a DVL


@pytest.mark.parametrize(("extra", "message"), [
    ('[recipes]\n"safenav/AUV2D-v0" = "papr"', "no shipped recipe 'papr'; shipped for it: "
                                               "['forward_entropy', 'gamma997', 'paper']"),
    ('[recipes]\n"safenav/Moon-v0" = "paper"', "unknown environment 'safenav/Moon-v0'"),
    ('[recipes]\n"safenav/AUV2D-v0" = 3', "the recipe must be a name"),
    ('[recipes]\n"safenav/Nav2D-v0" = "paper"', "which is not in study.envs"),
    ('[[variants]]\nname = "x"\nrecipes = { "safenav/Nav2D-v0" = "paper" }',
     "no shipped recipe 'paper'; shipped for it: none but the default"),
])
def test_bad_recipes_are_named(extra, message):
    with pytest.raises(StudyError) as e:
        parse(AUV_CAC + "\n" + extra)
    assert message in str(e.value) and "t.toml" in str(e.value)


def test_narrowing_the_study_keeps_the_files_own_tables_valid():
    """--envs / --methods on the command line may drop an environment or method that the
    file's env_options, method_options or recipes name (studies/configs/compare.toml)."""
    text = GOOD.replace('["safenav/Nav2D-v0"]', '["safenav/Nav2D-v0", "safenav/AUV2D-v0"]') \
        .replace('["nominal"]', '["nominal", "cbf_qp"]') + \
        '\n[env_options."safenav/AUV2D-v0"]\nvelocity_obs = "both"\n' \
        '[method_options.cbf_qp]\n\n[recipes]\n"safenav/AUV2D-v0" = "paper"\n'
    s = parse(text, overrides={"envs": ["safenav/Nav2D-v0"], "methods": ["nominal"]})
    assert [(r.env_id, r.method) for r in s.runs] == [("safenav/Nav2D-v0", "nominal")]
    with pytest.raises(StudyError, match=r"not in study\.envs"):
        parse(GOOD + '\n[env_options."safenav/AUV2D-v0"]\nvelocity_obs = "both"\n',
              overrides={"envs": ["safenav/Nav2D-v0"]})


def test_missing_checkpoint_is_named():
    text = GOOD.replace('["nominal"]', '["nominal", "cac"]') + \
        '\n[checkpoints.cac]\n"safenav/Nav2D-v0" = "/nonexistent/policy.npz"\n'
    with pytest.raises(StudyError) as e:
        parse(text, skip_unavailable=True)  # a checkpoint the file names must exist
    assert "missing checkpoint for cac on safenav/Nav2D-v0" in str(e.value)
    assert "/nonexistent/policy.npz" in str(e.value)


def test_optional_variant_skips_a_named_checkpoint_not_trained_yet():
    text = GOOD.replace('["nominal"]', '["nominal", "cac"]') + (
        '\n[[variants]]\nname = "default"\nmethods = ["nominal"]\n'
        '\n[[variants]]\nname = "later"\noptional = true\n'
        '[variants.checkpoints.cac]\n"safenav/Nav2D-v0" = "/nonexistent/run"\n')
    s = parse(text, skip_unavailable=True)
    assert [(r.method, r.variant) for r in s.runs] == [("nominal", "default"),
                                                         ("nominal", "later")]
    (label, why), = s.skipped
    assert "[later]" in label and "/nonexistent/run" in why and "optional" in why
    assert not s.missing_checkpoints  # nothing for --train-missing to train: it is named
    with pytest.raises(StudyError, match="/nonexistent/run"):
        parse(text)  # strict loading still names it
    with pytest.raises(StudyError, match="optional must be true or false"):
        parse(text.replace("optional = true", 'optional = "yes"'), skip_unavailable=True)


def test_optional_variant_skips_a_run_directory_still_training(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text("{}")  # what a training writes first; no policy yet
    text = GOOD.replace('["nominal"]', '["nominal", "cac"]') + (
        '\n[[variants]]\nname = "later"\noptional = true\n'
        f'[variants.checkpoints.cac]\n"safenav/Nav2D-v0" = "{run}"\n')
    s = parse(text, skip_unavailable=True)
    assert [r.method for r in s.runs] == ["nominal"]
    (_, why), = s.skipped
    assert "holds no policy.npz yet" in why
    with pytest.raises(StudyError, match=r"holds no policy\.npz yet"):
        parse(text)


def test_unknown_profile():
    with pytest.raises(StudyError, match="unknown profile 'full'"):
        parse(GOOD, profile="full")
    s = parse(GOOD + "\n[profiles.full]\nepisodes = 7\n", profile="full")
    assert len(s.episode_seeds) == 7


def test_nested_options_keep_other_defaults():
    opts = coerce_env_options("safenav/AUV2D-v0", {"sensor": {"noise_std": 0.3},
                                                   "scene": {"n_obstacles": [2, 3]}})
    assert opts["sensor"].noise_std == 0.3
    assert opts["sensor"].n_beams == 9  # the AUV's 9-beam sonar, not the class default
    assert opts["scene"].n_obstacles == (2, 3)
    assert opts["scene"].bounds == (0.0, 20.0, 0.0, 20.0)


def test_scaled_model_multiplies_parameters():
    import gymnasium as gym

    env = gym.make("safenav/AUV2D-v0")
    env.reset(seed=3)
    true = env.unwrapped.model
    m = scaled_model(true, {"mass": 1.3, "damping": 0.7})
    assert m.params.mass == pytest.approx(1.3 * true.params.mass)
    assert m.params.damping_u == pytest.approx(0.7 * true.params.damping_u)
    assert m.params.quad_damping_r == pytest.approx(0.7 * true.params.quad_damping_r)
    assert m.params.current == true.params.current  # the episode's current is kept
    with pytest.raises(ValueError, match="no parameter 'massa'"):
        scaled_model(true, {"massa": 1.1})


def test_variant_naming_a_method_or_env_its_study_lacks_is_an_error():
    """A variant only narrows its study: a method or environment missing from the file's
    [study] would be dropped without a row, so it fails, naming what to add."""
    with pytest.raises(StudyError, match=r"'cbf_qp', which is not in the file's study\.methods "
                                         r"\['nominal'\].*add 'cbf_qp' to \[study\]\.methods"):
        parse(GOOD + '\n[[variants]]\nname = "a"\nmethods = ["nominal", "cbf_qp"]\n')
    with pytest.raises(StudyError, match=r"add 'safenav/AUV2D-v0' to \[study\]\.envs"):
        parse(GOOD + '\n[[variants]]\nname = "a"\nenvs = ["safenav/AUV2D-v0"]\n')
    # narrowing on the command line keeps such a variant valid
    two = GOOD.replace('methods = ["nominal"]', 'methods = ["nominal", "cbf_qp"]')
    s = parse(two + '\n[[variants]]\nname = "a"\nmethods = ["cbf_qp"]\n'
              '[[variants]]\nname = "b"\n', overrides={"methods": ["nominal"]})
    assert [(r.variant, r.method) for r in s.runs] == [("b", "nominal")]
    # and so does a profile that narrows the study
    prof = (two + '\n[profiles.quick]\nmethods = ["nominal"]\n'
            '[[variants]]\nname = "a"\nmethods = ["cbf_qp"]\n[[variants]]\nname = "b"\n')
    assert [(r.variant, r.method) for r in parse(prof, profile="quick").runs] == [("b", "nominal")]
