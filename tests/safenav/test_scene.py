"""Scenes: validation messages and the seeded, reachability-checked generator."""

import numpy as np
import pytest

from safenav.scene import Scene, SceneConfig, generate_scene


def _scene(**kw):
    base = dict(obstacles=[[5.0, 5.0, 1.0]], bounds=(0, 10, 0, 10), start=(1.0, 1.0, 0.0),
                goal=(9.0, 9.0))
    base.update(kw)
    return Scene(**base)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"obstacles": [[5.0, 5.0, -1.0]]}, r"obstacles\[0\] has radius -1.0"),
        ({"start": (5.0, 5.2, 0.0)}, "start .* lies inside obstacle 0"),
        ({"goal": (11.0, 5.0)}, "goal .* lies outside the bounds"),
        ({"bounds": (10, 0, 0, 10)}, "xmin < xmax"),
        ({"robot_radius": 0.0}, "robot_radius must be > 0"),
        ({"start": (1.0, np.nan, 0.0)}, "start .* must be finite"),
        ({"goal": (1.0, 2.0, 3.0)}, r"goal \(x, y\) must have shape \(2,\)"),
    ],
)
def test_scene_validation_names_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        _scene(**kw)


def test_scene_is_immutable_and_round_trips():
    s = _scene()
    with pytest.raises(ValueError):
        s.obstacles[0, 0] = 1.0
    assert Scene(**s.to_dict()).to_dict() == s.to_dict()


def test_generator_is_seeded_and_reachable():
    cfg = SceneConfig()
    a = generate_scene(cfg, np.random.default_rng(7))
    b = generate_scene(cfg, np.random.default_rng(7))
    assert a.to_dict() == b.to_dict()
    for seed in range(20):
        s = generate_scene(cfg, np.random.default_rng(seed))
        assert cfg.n_obstacles[0] <= len(s.obstacles) <= cfg.n_obstacles[1]
        assert np.hypot(*(s.goal - s.start[:2])) >= cfg.min_start_goal_distance
        assert np.isfinite(s.shortest_path_length())


def test_generator_gives_up_with_advice():
    cfg = SceneConfig(n_obstacles=(60, 60), radius_range=(1.5, 2.0), max_tries=5)
    with pytest.raises(RuntimeError, match="lower the obstacle density"):
        generate_scene(cfg, np.random.default_rng(0))


@pytest.mark.parametrize(
    ("kw", "match"),
    [({"n_obstacles": (5, 2)}, "n_obstacles"), ({"radius_range": (0.0, 1.0)}, "radius_range"),
     ({"min_start_goal_distance": 100.0}, "min_start_goal_distance")],
)
def test_scene_config_validation(kw, match):
    with pytest.raises(ValueError, match=match):
        SceneConfig(**kw)
