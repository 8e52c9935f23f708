"""studies.collisions: the contact geometry, and the replay of a real study's collisions."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from studies import collisions, compare

BOUNDS = (0.0, 10.0, 0.0, 10.0)


def test_anatomy_of_a_robot_reversing_into_an_obstacle_behind_it():
    # heading +x, moving -x at 0.5 m/s (0.05 m per 0.1 s step) into a disc behind it
    states = np.array([[2.05, 5.0, 0.0], [2.0, 5.0, 0.0]])
    obstacles = np.array([[1.3, 5.0, 0.5], [8.0, 8.0, 0.5]])
    a = collisions.anatomy(states, obstacles, BOUNDS, robot_radius=0.2, dt=0.1, fov=math.pi)
    assert a["speed"] == pytest.approx(-0.5)
    assert abs(a["contact_bearing"]) == pytest.approx(180.0)
    assert a["outside_fov"] and a["contact"] == "obstacle"
    assert a["contact_gap"] == pytest.approx(0.0, abs=1e-12)
    # the same contact seen by an all-round sensor is inside its view
    assert not collisions.anatomy(states, obstacles, BOUNDS, 0.2, 0.1, 2 * math.pi)["outside_fov"]


def test_anatomy_of_a_robot_driving_into_a_wall_on_its_left():
    heading = math.pi / 2 - math.radians(30)  # the top wall is 30 degrees to the left
    states = np.array([[5.0, 9.7, heading], [5.0 + 0.1 * math.cos(heading),
                                             9.7 + 0.1 * math.sin(heading), heading]])
    a = collisions.anatomy(states, np.zeros((0, 3)), BOUNDS, 0.2, 0.1, math.pi)
    assert a["speed"] == pytest.approx(1.0)
    assert a["contact"] == "wall" and a["contact_bearing"] == pytest.approx(30.0)
    assert not a["outside_fov"]
    with pytest.raises(ValueError, match="states must be"):
        collisions.anatomy(states[:1], np.zeros((0, 3)), BOUNDS, 0.2, 0.1, math.pi)


def test_drive_reads_the_command_and_the_water_speed_at_contact():
    # AUV rows x, y, psi, u, v, r: reversing through the water at 0.3 m/s
    states = np.array([[0.0, 0.0, 0.0, -0.2, 0.0, 0.0], [0.0, 0.0, 0.0, -0.3, 0.0, 0.0]])
    actions = np.array([[0.5, 0.0]] * 5 + [[-0.5, 0.1]] * 10)  # 15 steps of 0.1 s
    d = collisions.drive(states, actions, dt=0.1, surge_index=3)
    assert d["command"] == pytest.approx(-0.5)  # the last second only
    assert d["water_surge"] == pytest.approx(-0.3)
    assert math.isnan(collisions.drive(states[:, :3], actions, 0.1, None)["water_surge"])
    with pytest.raises(ValueError, match="actions must be"):
        collisions.drive(states, np.zeros((0, 2)), 0.1, 3)


def test_collisions_replays_every_collision_of_a_study(tmp_path):
    out = tmp_path / "cmp"
    compare.main(["--episodes", "6", "--methods", "nominal", "--envs", "safenav/Nav2D-v0",
                  "--out", str(out), "--workers", "1", "--no-progress", "--no-figures"])
    episodes = pd.read_csv(out / "episodes.csv")
    n_hit = int((episodes.outcome == "collision").sum())
    assert n_hit > 0, "the nominal controller collides on some of these scenes"
    summary = collisions.main([str(out), "--workers", "1"])
    df = pd.read_csv(out / "collisions.csv")
    assert len(df) == n_hit and set(df.outcome) == {"collision"}  # replays are exact
    assert sorted(df.seed) == sorted(episodes.seed[episodes.outcome == "collision"])
    assert (df.contact_gap <= 1e-9).all()  # touching (or inside) what it hit
    assert not df.outside_fov.any()  # Nav2D's range finder sees all round
    assert df.command.between(-1.0, 1.0).all() and df.water_surge.isna().all()  # unicycle
    assert summary.backwards_through_water.isna().all()
    assert int(summary.collisions.iloc[0]) == n_hit and int(summary.episodes.iloc[0]) == 6
    assert (out / "collisions.md").read_text().startswith("| env |")
    before = (out / "collisions.md").read_text()
    again = collisions.main([str(out), "--no-replay"])
    pd.testing.assert_frame_equal(again, summary)
    assert (out / "collisions.md").read_text() == before
    with pytest.raises(ValueError, match=r"methods \['cac'\] are not in"):
        collisions.collision_anatomy(out, ["cac"])
    with pytest.raises(FileNotFoundError, match="point at the folder a study wrote"):
        collisions.collision_anatomy(tmp_path)


def test_pooled_anatomy_counts_blind_reverses_over_variants():
    df = pd.DataFrame({
        "env": ["E"] * 5, "method": ["m", "m", "m", "m", "k"],
        "variant": ["seed 1", "seed 1", "seed 2", "seed 2", "seed 1"],
        "outcome": ["collision"] * 5,
        "speed": [-0.5, 0.3, -0.2, -0.1, -1.0],
        "outside_fov": [True, True, False, True, True],
    })
    pooled = collisions.pool_anatomy(df).set_index("method")
    assert pooled.loc["m", "variants_hit"] == 2 and pooled.loc["m", "collisions"] == 4
    # Blind: backwards and outside the view (rows 0 and 3); row 2 is backwards in view.
    assert (pooled.loc["m", "blind_reverses"], pooled.loc["m", "other"]) == (2, 2)
    assert (pooled.loc["k", "blind_reverses"], pooled.loc["k", "other"]) == (1, 0)


def test_no_replay_needs_an_earlier_replay(tmp_path):
    with pytest.raises(SystemExit, match="2"):
        collisions.main([str(tmp_path), "--no-replay"])
