"""Environments: gymnasium conformance, determinism, episode semantics, batching."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import safenav
from safenav.barriers import safety_reward, task_reward

IDS = list(safenav.ENV_IDS)


@pytest.mark.parametrize("env_id", IDS)
def test_check_env(env_id):
    env = gym.make(env_id, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    frame = env.unwrapped.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_trajectory(env_id):
    runs = []
    for _ in range(2):
        env = gym.make(env_id)
        obs, _ = env.reset(seed=3)
        rng = np.random.default_rng(0)
        traj = [obs]
        for _ in range(40):
            obs, r, term, trunc, info = env.step(env.action_space.sample() * 0 +
                                                 rng.uniform(-1, 1, env.action_space.shape))
            traj.append(np.concatenate([obs, [r], info["state"]]))
            if term or trunc:
                break
        runs.append(traj)
    assert len(runs[0]) == len(runs[1])
    for a, b in zip(*runs, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("env_id", IDS)
def test_info_rewards_follow_design(env_id):
    env = gym.make(env_id, reward="mix", mix_weight=0.3)
    base = env.unwrapped
    obs, info = env.reset(seed=1)
    for _ in range(30):
        h, l = info["h"], info["l"]
        obs, r, term, trunc, info = env.step(env.action_space.sample())
        assert info["r1"] == safety_reward(info["h"], h, base.alpha0)
        assert info["r2"] == task_reward(info["l"], l, base.beta0)
        assert r == pytest.approx(0.3 * info["r1"] + 0.7 * info["r2"])
        assert info["h"] == pytest.approx(float(base.barrier.h(info["state"])))
        if term or trunc:
            break


@pytest.mark.parametrize("env_id", IDS)
def test_nan_action_is_rejected_without_corrupting_state(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    before = env.unwrapped.state
    bad = np.full(env.action_space.shape, np.nan, dtype=np.float32)
    with pytest.raises(ValueError, match="finite"):
        env.step(bad)
    np.testing.assert_array_equal(env.unwrapped.state, before)


def test_bad_options_are_reported():
    with pytest.raises(ValueError, match=r"alpha0 must lie in the open interval"):
        gym.make("safenav/Nav2D-v0", alpha0=1.5)
    with pytest.raises(ValueError, match="unknown option"):
        gym.make("safenav/Nav2D-v0", not_an_option=1)
    with pytest.raises(ValueError, match="reward must be one of"):
        gym.make("safenav/CartPoleSafe-v0", reward="fast")


def _drive_into_obstacle(env_id):
    env = gym.make(env_id)
    base = env.unwrapped
    for seed in range(50):
        obs, info = env.reset(seed=seed)
        c = base.scene.obstacles[0, :2]
        for _ in range(base.config.max_steps):
            x = info["state"]
            heading = np.arctan2(c[1] - x[1], c[0] - x[0])
            err = (heading - x[2] + np.pi) % (2 * np.pi) - np.pi
            obs, r, term, trunc, info = env.step(np.array([1.0, np.clip(2 * err, -1, 1)]))
            if term or trunc:
                break
        if info["outcome"] == "collision":
            return info, term, trunc
    raise AssertionError("never collided")


@pytest.mark.parametrize("env_id", ["safenav/Nav2D-v0", "safenav/AUV2D-v0"])
def test_collision_is_terminal(env_id):
    info, term, trunc = _drive_into_obstacle(env_id)
    assert term and not trunc and info["clearance"] < 0 and info["h"] < 0


def test_goal_is_terminal_and_time_limit_truncates():
    import controllers

    env = gym.make("safenav/Nav2D-v0")
    ctrl = controllers.make("nominal", env)
    df = safenav.rollout(ctrl, env, range(5))
    assert set(df.outcome) <= {"success", "collision", "timeout"}
    env = gym.make("safenav/Nav2D-v0", max_steps=3)
    obs, info = env.reset(seed=0)
    for _t in range(3):
        obs, r, term, trunc, info = env.step(np.zeros(2, dtype=np.float32))
    assert trunc and not term and info["outcome"] == "timeout"


def test_cartpole_success_is_graded_at_the_time_limit():
    import controllers

    env = gym.make("safenav/CartPoleSafe-v0", max_steps=400)
    df = safenav.rollout(controllers.make("nominal", env), env, [0])
    assert df.outcome[0] == "success" and df.steps[0] == 400


@pytest.mark.parametrize("env_id,extra", [(e, {}) for e in IDS] + [
    ("safenav/Nav2D-v0", {"sonar_memory": 10}), ("safenav/AUV2D-v0", {"sonar_memory": 10})])
def test_vector_rows_reproduce_single_env(env_id, extra):
    kw = {"sensor": safenav.env_class(env_id).default_config.sensor.__class__(
        9, np.pi, 8.0, 0.0)} if env_id == "safenav/AUV2D-v0" else {}
    kw.update(extra)
    n = 3
    vec = safenav.make_vec(env_id, n, max_steps=25, **kw)
    obs_v, _ = vec.reset(seed=10)
    singles = [gym.make(env_id, max_steps=25, **kw) for _ in range(n)]
    obs_s = [e.reset(seed=10 + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_array_equal(obs_v, np.stack(obs_s))
    rng = np.random.default_rng(0)
    for _ in range(60):
        a = rng.uniform(-1, 1, (n, *vec.single_action_space.shape)).astype(np.float32)
        obs_v, r_v, term_v, trunc_v, info_v = vec.step(a)
        for i, e in enumerate(singles):
            o, r, term, trunc, info = e.step(a[i])
            assert r == r_v[i] and term == term_v[i] and trunc == trunc_v[i]
            assert info["r1"] == info_v["r1"][i]
            assert safenav.OUTCOME_CODES[info["outcome"]] == info_v["outcome"][i]
            if term or trunc:
                np.testing.assert_array_equal(o, info_v["final_obs"][i])
                o, _ = e.reset()
            np.testing.assert_array_equal(o, obs_v[i])


@pytest.mark.parametrize("env_id", IDS)
def test_probe_reproduces_observations_and_leaves_the_episode_alone(env_id):
    kw = {"sensor": safenav.env_class(env_id).default_config.sensor.__class__(
        9, np.pi, 8.0, 0.0)} if env_id == "safenav/AUV2D-v0" else {}
    env = gym.make(env_id, **kw)
    obs, info = env.reset(seed=5)
    for _ in range(3):
        obs, _, _, _, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    base = env.unwrapped
    before = base.state
    states = np.stack([info["state"], info["state"] + 0.01])
    p_obs, p_clear, p_h = base.probe(states)
    np.testing.assert_array_equal(base.state, before)
    assert p_h[0] == pytest.approx(info["h"]) and p_clear[0] == pytest.approx(info["clearance"])
    if env_id != "safenav/Nav2D-v0":  # Nav2D's observation includes the last action
        np.testing.assert_allclose(p_obs[0], obs, atol=1e-6)
    obs2, *_ = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert np.all(np.isfinite(obs2))


@pytest.mark.parametrize("env_id,gap", [("safenav/Nav2D-v0", (0.0, 0.5)),
                                        ("safenav/AUV2D-v0", (0.2, 1.0))])
def test_approach_start_places_the_robot_near_an_obstacle_facing_it(env_id, gap):
    opts = {"approach_start": gap}
    if env_id == "safenav/AUV2D-v0":
        opts["start_speed"] = 1.0
    env = gym.make(env_id, **opts)
    base = env.unwrapped
    speeds = []
    for seed in range(30):
        env.reset(seed=seed)
        scene, x = base.scene, base.sim.states[0]
        np.testing.assert_allclose(x[:3], scene.start)
        assert np.isfinite(scene.shortest_path_length())
        h = base.sim.h[0]
        assert 0.0 <= h <= gap[1] + 1e-9
        # Some obstacle's safe set is a drawn gap away, and the robot faces it (+-30 deg).
        hj = (np.hypot(*(scene.obstacles[:, :2] - x[:2]).T) - scene.obstacles[:, 2]
              - scene.inflation)
        bearing = np.arctan2(*(scene.obstacles[:, 1::-1] - x[1::-1]).T) - x[2]
        bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
        assert np.any((hj >= gap[0] - 1e-9) & (hj <= gap[1] + 1e-9)
                      & (np.abs(bearing) <= np.pi / 6 + 1e-9))
        if x.shape[0] > 3:
            speeds.append(x[3])
    if speeds:
        assert 0.0 <= min(speeds) and max(speeds) <= 1.0 and np.ptp(speeds) > 0.3
    # Off by default: the same seed gives the generator's own start.
    plain = gym.make(env_id)
    plain.reset(seed=0)
    env.reset(seed=0)
    assert not np.allclose(plain.unwrapped.scene.start, env.unwrapped.scene.start)


def test_approach_prob_moves_a_fraction_of_the_starts():
    plain, some = gym.make("safenav/AUV2D-v0"), gym.make(
        "safenav/AUV2D-v0", approach_start=(0.2, 1.0), approach_prob=0.5)
    moved = []
    for seed in range(60):
        plain.reset(seed=seed)
        some.reset(seed=seed)
        h = some.unwrapped.sim.h[0]
        moved.append(not np.allclose(plain.unwrapped.scene.start, some.unwrapped.scene.start))
        if moved[-1]:
            assert 0.0 <= h <= 1.0 + 1e-9
    assert 15 <= sum(moved) <= 45  # about half of 60


def test_start_options_are_validated():
    with pytest.raises(ValueError, match="approach_start must be"):
        gym.make("safenav/Nav2D-v0", approach_start=(1.0, 0.5))
    with pytest.raises(ValueError, match="approach_prob must lie"):
        gym.make("safenav/Nav2D-v0", approach_start=(0.0, 0.5), approach_prob=1.5)
    with pytest.raises(ValueError, match="start_speed applies to robot='auv' only"):
        gym.make("safenav/Nav2D-v0", start_speed=0.5)


def test_nested_options_replace_fields_of_a_dataclass_option():
    env = gym.make("safenav/AUV2D-v0", sensor={"fov": 2.0})
    sensor = env.unwrapped.config.sensor
    assert sensor.fov == 2.0 and sensor.n_beams == 9 and sensor.noise_std == 0.05
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['beams'\] for sensor"):
        gym.make("safenav/AUV2D-v0", sensor={"beams": 3})


def test_cartpole_init_box_draws_each_component_from_its_own_width():
    box = (1.0, 0.5, 0.15, 1.5)
    env = gym.make("safenav/CartPoleSafe-v0", init_box=list(box))
    starts = np.array([env.reset(seed=s)[1]["state"] for s in range(300)])
    assert np.all(np.abs(starts) <= np.array(box))
    # each component fills its own width (not init_noise's 0.05 for all)
    assert np.all(np.abs(starts).max(axis=0) > 0.9 * np.array(box))
    plain = gym.make("safenav/CartPoleSafe-v0")
    assert np.all(np.abs(plain.reset(seed=0)[1]["state"]) <= 0.05)
    with pytest.raises(ValueError, match="init_box must start inside the safe set"):
        gym.make("safenav/CartPoleSafe-v0", init_box=(1.0, 0.0, 0.3, 0.0))
    with pytest.raises(ValueError, match="init_box must be 4 finite half-widths"):
        gym.make("safenav/CartPoleSafe-v0", init_box=(1.0, 0.0, 0.1))


def test_auv_velocity_obs_measures_water_and_ground_velocity():
    """'ground' is the over-ground velocity in the body frame (model xdot rotated by -psi),
    'both' appends it to the default water-relative features; the rest is unchanged."""
    envs = {k: gym.make("safenav/AUV2D-v0", velocity_obs=k) for k in ("water", "ground", "both")}
    assert envs["water"].observation_space.shape == (15,)
    assert envs["ground"].observation_space.shape == (15,)
    assert envs["both"].observation_space.shape == (17,)
    obs = {k: e.reset(seed=4)[0] for k, e in envs.items()}
    for _ in range(30):
        obs = {k: e.step(np.array([1.0, 0.3], dtype=np.float32))[0] for k, e in envs.items()}
    base = envs["both"].unwrapped
    x = base.sim.states[0]
    current = base.sim.currents[0]
    assert np.linalg.norm(current) > 0.05  # the seed draws a noticeable current
    xdot = base.sim.episode_model(0).f(x)[:2]
    c, s = np.cos(x[2]), np.sin(x[2])
    ground = np.array([c * xdot[0] + s * xdot[1], -s * xdot[0] + c * xdot[1]])
    scale = np.asarray(base.config.auv_speed_scale)
    np.testing.assert_allclose(obs["both"][-2:], ground / scale[:2], atol=1e-6)
    np.testing.assert_allclose(obs["both"][:-2], obs["water"], atol=1e-6)
    np.testing.assert_allclose(obs["ground"][:-3], obs["water"][:-3], atol=1e-6)
    np.testing.assert_allclose(obs["ground"][-3:-1], ground / scale[:2], atol=1e-6)
    np.testing.assert_allclose(obs["ground"][-1], obs["water"][-1], atol=1e-6)
    assert not np.allclose(obs["ground"][-3:-1], obs["water"][-3:-1], atol=1e-3)
    with pytest.raises(ValueError, match="velocity_obs must be one of"):
        gym.make("safenav/AUV2D-v0", velocity_obs="dvl")
    with pytest.raises(ValueError, match="velocity_obs applies to robot='auv' only"):
        gym.make("safenav/Nav2D-v0", velocity_obs="ground")


def _one_obstacle_auv(**options):
    """A noise-free AUV2D row with one obstacle of radius 1 m centred at (13, 10)."""
    sensor = safenav.env_class("safenav/AUV2D-v0").default_config.sensor.__class__(
        9, np.pi, 8.0, 0.0)
    env = gym.make("safenav/AUV2D-v0", sensor=sensor, **options)
    env.reset(seed=0)
    sim = env.unwrapped.sim
    sim.circles[0] = 0.0
    sim.circles[0, 0] = (13.0, 10.0, 1.0)
    sim.mask[0] = False
    sim.mask[0, 0] = True
    return env, sim


def test_sonar_memory_remembers_returns_behind_the_robot():
    """Facing the obstacle from 3 m, only the centre beam returns (2 m); after turning away
    by pi - 0.3 rad the sonar sees nothing, and the memory puts that return in sector 0
    (bearing -pi + 0.3) for exactly sonar_memory observations."""
    env, sim = _one_obstacle_auv(velocity_obs="both", sonar_memory=4)
    assert env.observation_space.shape == (17 + 8,)
    sim.set_state(0, np.array([10.0, 10.0, 0.0, 0.0, 0.0, 0.0]))
    obs = sim.observe(None)[0]
    assert np.sum(obs[:9] < 1.0) == 1 and obs[4] == pytest.approx(2.0 / 8.0)
    np.testing.assert_allclose(obs[-8:], [1, 1, 1, 1, 0.25, 1, 1, 1], atol=1e-6)
    sim.states[0, 2] = np.pi - 0.3       # turn without clearing the memory
    for _ in range(3):
        obs = sim.observe(None)[0]
        np.testing.assert_array_equal(obs[:9], np.ones(9))
        np.testing.assert_allclose(obs[-8:], [0.25, 1, 1, 1, 1, 1, 1, 1], atol=1e-6)
    obs = sim.observe(None)[0]          # the 2-m return is now 4 observations old: forgotten
    np.testing.assert_array_equal(obs[-8:], np.ones(8))
    np.testing.assert_array_equal(obs[:17], env.unwrapped.sim.observe(None)[0][:17])


def test_sonar_memory_is_cleared_by_set_state_and_reset():
    env, sim = _one_obstacle_auv(sonar_memory=30, memory_sectors=4)
    assert env.observation_space.shape == (15 + 4,)
    sim.set_state(0, np.array([10.0, 10.0, 0.0, 0.0, 0.0, 0.0]))
    assert sim.observe(None)[0][-4:].min() == pytest.approx(0.25)
    sim.set_state(0, np.array([10.0, 10.0, np.pi, 0.0, 0.0, 0.0]))
    np.testing.assert_array_equal(sim.observe(None)[0][-4:], np.ones(4))
    sim.set_state(0, np.array([10.0, 10.0, 0.0, 0.0, 0.0, 0.0]))
    sim.observe(None)
    assert sim.memory_valid[0].any()
    env.reset(seed=1)
    assert sim.memory_valid[0].sum() == sim.memory_valid[0, 0].sum()  # only the new scan


def test_sonar_memory_options_are_validated():
    assert gym.make("safenav/AUV2D-v0").observation_space.shape == (15,)  # off by default
    assert gym.make("safenav/Nav2D-v0", sonar_memory=5).observation_space.shape == (21 + 8,)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="sonar_memory must be a non-negative integer"):
            gym.make("safenav/AUV2D-v0", sonar_memory=bad)
    with pytest.raises(ValueError, match="memory_sectors must be >= 1"):
        gym.make("safenav/AUV2D-v0", sonar_memory=5, memory_sectors=0)
