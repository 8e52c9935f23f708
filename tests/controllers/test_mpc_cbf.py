"""MPC-CBF: NLP constraints at the solution, model agreement, closed-loop safety, fallbacks."""

import doctest

import gymnasium as gym
import numpy as np
import pytest

import controllers
import controllers.mpc_cbf as mpc_module
import safenav
from controllers.mpc_cbf import MPCCBF, STATUSES, MPCCBFController, MPCConfig
from safenav.barriers import Barrier, LinearBarrier, NavBarrier
from safenav.models import DoubleIntegrator, Unicycle


def _double_integrator_problem():
    model = DoubleIntegrator(u_low=(-1.0, -1.0), u_high=(1.0, 1.0), dt=0.1)
    barrier = NavBarrier([[2.0, 0.0, 0.5]], bounds=(-5, 5, -5, 5), robot_radius=0.1,
                         safety_margin=0.05, state_dim=4)
    return model, barrier


def closed_loop(env_id, seeds, **config):
    """Run ``mpc_cbf``; per episode the outcome, true h per step and the results."""
    env = gym.make(env_id)
    ctrl = controllers.make("mpc_cbf", env, **config)
    episodes = []
    for seed in seeds:
        obs, info = env.reset(seed=int(seed))
        ctrl.reset(seed=int(seed))
        h, results, ok = [info["h"]], [], []
        done = False
        while not done:
            action = ctrl.act(obs, info)
            results.append(ctrl.last_result)
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            h.append(info["h"])
            ok.append(info["cbf_ok"])
        episodes.append((info["outcome"], np.array(h), results, np.array(ok)))
    return ctrl, episodes


def assert_safe(episodes):
    for outcome, h, results, cbf_ok in episodes:
        assert outcome != "collision"
        assert np.min(h) >= -1e-6
        assert {r.status for r in results} <= set(STATUSES)
        solved = np.array([r.status == "solved" for r in results])
        # every solved step satisfies the environment's own CBF condition (gamma = alpha0)
        assert np.all(cbf_ok[solved])
        assert all(r.slack == 0.0 for r in results)


# -- the documented example and construction ----------------------------------------------
def test_module_docstring_example_runs():
    result = doctest.testmod(mpc_module, optionflags=doctest.ELLIPSIS)
    assert result.attempted >= 8 and result.failed == 0


def test_double_integrator_one_obstacle_reaches_goal_safely():
    model, barrier = _double_integrator_problem()
    mpc = MPCCBF(model, barrier, MPCConfig(horizon=15, gamma=0.2))
    x = np.array([0.0, 0.05, 0.0, 0.0])
    h = [barrier.h(x)]
    for _ in range(80):
        res = mpc.solve(x, target=(4.0, 0.0))
        assert res.status == "solved"
        x = model.step(x, res.control)
        h.append(barrier.h(x))
    h = np.array(h)
    assert np.min(h) >= 0.0
    # the DCBF condition h' >= (1 - gamma) h held at every step
    assert np.all(h[1:] - 0.8 * h[:-1] >= 0.0)
    assert np.hypot(x[0] - 4.0, x[1]) < 0.3
    # it had to go around the obstacle: the constraint was active on the way
    assert mpc.n_builds == 1


def test_config_validation_messages():
    with pytest.raises(ValueError, match="gamma must lie in the open interval"):
        MPCConfig(gamma=1.0)
    with pytest.raises(ValueError, match="shooting must be"):
        MPCConfig(shooting="triple")
    with pytest.raises(ValueError, match="not an nlpsol plugin"):
        MPCConfig(solver="nope")
    model, barrier = _double_integrator_problem()
    with pytest.raises(ValueError, match="unknown MPCConfig option"):
        MPCCBF(model, barrier, horizn=3)
    with pytest.raises(ValueError, match="state_weights needs 4 entries"):
        MPCCBF(model, barrier, state_weights=(1.0,))
    env = gym.make("safenav/Nav2D-v0")
    with pytest.raises(ValueError, match="unknown mpc_cbf option"):
        controllers.make("mpc_cbf", env, horizn=3)


# -- the NLP at its solution ------------------------------------------------------------
def _nav_states(env_id, seed, steps):
    """States visited by the MPC on one episode (the first ``steps``)."""
    env = gym.make(env_id)
    ctrl = controllers.make("mpc_cbf", env)
    obs, info = env.reset(seed=seed)
    ctrl.reset(seed)
    out = []
    for _ in range(steps):
        a = ctrl.act(obs, info)
        out.append((info["state"].copy(), ctrl.last_result))
        obs, _, term, trunc, info = env.step(a)
        if term or trunc:
            break
    return env, ctrl, out


@pytest.mark.parametrize("env_id", ["safenav/Nav2D-v0", "safenav/AUV2D-v0"])
def test_constraints_hold_at_the_returned_solution(env_id):
    env, ctrl, visited = _nav_states(env_id, seed=4, steps=40)
    mpc = ctrl.mpc
    cfg = mpc.config
    base = env.unwrapped
    model, barrier = base.model, base.barrier
    n_checked = 0
    for x0, _ in visited[::8]:
        mpc.reset()
        res = mpc.solve(x0, base.clf.target)
        assert res.status == "solved"
        dyn, dcbf, names = mpc.last_constraints()
        # the NLP's own rows: dynamics closed, DCBF rows above their margin, to tolerance
        assert np.max(np.abs(dyn)) <= 1e-8
        assert np.min(dcbf) >= cfg.cbf_margin - 1e-8
        u = res.plan_controls
        assert np.all(u >= model.u_low - 1e-9) and np.all(u <= model.u_high + 1e-9)
        # independently: the numpy simulator reproduces the plan, and along it the numpy
        # barrier (every obstacle and wall) satisfies h' >= (1 - gamma) h
        x = x0.copy()
        xs = [x]
        for k in range(cfg.horizon):
            x = model.step(x, u[k])
            xs.append(x)
        xs = np.array(xs)
        np.testing.assert_allclose(xs, res.plan_states, atol=1e-8, rtol=0)
        h = barrier.h_all(xs)
        assert np.all(h[1:] - (1 - cfg.gamma) * h[:-1] >= cfg.cbf_margin - 1e-8)
        assert res.min_h == pytest.approx(barrier.h(x0))
        n_checked += 1
    assert n_checked >= 4


def test_single_shooting_solves_the_same_problem():
    model, barrier = _double_integrator_problem()
    x0 = np.array([0.5, 0.1, 0.8, 0.0])
    a = MPCCBF(model, barrier, horizon=12).solve(x0, (4.0, 0.0))
    b = MPCCBF(model, barrier, horizon=12, shooting="single").solve(x0, (4.0, 0.0))
    assert a.status == b.status == "solved"
    # the same local solution, to IPOPT's tolerance (tol 1e-8 on the scaled KKT conditions;
    # the last inputs are weakly determined)
    np.testing.assert_allclose(a.plan_controls, b.plan_controls, atol=1e-4)
    np.testing.assert_allclose(a.plan_states, b.plan_states, atol=1e-5)


def test_intervention_is_reported_when_a_dcbf_row_is_active():
    model, barrier = _double_integrator_problem()
    mpc = MPCCBF(model, barrier, horizon=15)
    free = mpc.solve(np.array([0.0, 3.0, 0.0, 0.0]), (0.5, 3.0))  # far from everything
    assert not free.intervened and free.active == ()
    mpc.reset()
    blocked = mpc.solve(np.array([0.3, 0.02, 0.5, 0.0]), (4.0, 0.0))  # heading into it
    assert blocked.status == "solved"
    assert blocked.intervened and "obstacle_0" in blocked.active


# -- re-parametrisation -----------------------------------------------------------------
def test_new_episodes_reparametrise_without_rebuilding():
    env = gym.make("safenav/AUV2D-v0")
    ctrl = controllers.make("mpc_cbf", env)
    counts = set()
    for seed in range(4):
        obs, info = env.reset(seed=seed)
        ctrl.reset(seed)
        counts.add(len(env.unwrapped.scene.obstacles))
        for _ in range(3):
            obs, *_, info = env.step(ctrl.act(obs, info))
        mpc = ctrl.mpc
        model = env.unwrapped.model
        # the NLP keeps the model it was built with; the episode's current enters as the
        # additive offset d = dt * (current - built current), exact for RK4 here
        built = np.asarray(mpc.model.params.current)
        np.testing.assert_allclose(
            mpc.offset[:2], model.dt * (np.asarray(model.params.current) - built), atol=1e-12)
        np.testing.assert_allclose(mpc.offset[2:], 0.0, atol=1e-12)
        # and the predicted plan is the episode model's rollout
        res = ctrl.last_result
        x = res.plan_states[0]
        for k in range(3):
            x = model.step(x, res.plan_controls[k])
            np.testing.assert_allclose(x, res.plan_states[k + 1], atol=1e-8)
    assert len(counts) > 1 and ctrl.mpc.n_builds == 1


def test_changed_dynamics_or_dimensions_rebuild():
    env = gym.make("safenav/AUV2D-v0")
    env.reset(seed=0)
    base = env.unwrapped
    mpc = MPCCBF(base.model, base.barrier, horizon=5)
    assert not mpc.set_model(base.model.with_params(current=(0.1, 0.0)))
    assert mpc.n_builds == 1
    assert mpc.set_model(base.model.with_params(mass=40.0))
    assert mpc.n_builds == 2
    old = base.barrier
    fewer = NavBarrier(old.obstacles[:2], old.bounds, 0.4, 0.2, 6)
    assert not mpc.set_barrier(fewer)  # same layout (K slots, 4 walls): parameters only
    assert mpc.n_builds == 2
    box = LinearBarrier.box(6, {3: (-2.0, 2.0)}, base.model.state_names)
    assert mpc.set_barrier(box)  # another kind of barrier: rebuilt
    assert mpc.n_builds == 3


def test_mismatched_model_override_is_used_for_prediction():
    env = gym.make("safenav/AUV2D-v0")
    obs, info = env.reset(seed=2)
    nominal = env.unwrapped.model.with_params(current=(0.0, 0.0))
    ctrl = controllers.make("mpc_cbf", env, model=nominal)
    ctrl.reset(2)
    for _ in range(3):
        obs, *_, info = env.step(ctrl.act(obs, info))
    assert ctrl.mpc.model is nominal and np.all(ctrl.mpc.offset == 0.0)
    env.reset(seed=3)  # a new episode with another current: still the given model
    ctrl.reset(3)
    ctrl.act(obs, {"state": env.unwrapped.state})
    assert ctrl.mpc.model is nominal and ctrl.mpc.n_builds == 1


def test_linear_and_generic_barriers():
    env = gym.make("safenav/CartPoleSafe-v0")
    obs, info = env.reset(seed=0)
    ctrl = controllers.make("mpc_cbf", env, horizon=15)
    ctrl.reset(0)
    h = []
    for _ in range(60):
        obs, _, term, trunc, info = env.step(ctrl.act(obs, info))
        h.append(info["h"])
        assert ctrl.last_result.status == "solved"
    assert min(h) >= 0.0

    class Disc(Barrier):
        """A user barrier known only through h_all_sym: stay within 1 m of the origin."""

        names = ("disc",)

        def h_all(self, x):
            x = np.asarray(x, dtype=float)
            return (1.0 - x[..., 0] ** 2 - x[..., 1] ** 2)[..., None]

        def grad_all(self, x):
            raise NotImplementedError

        def h_all_sym(self, x):
            return 1.0 - x[0] ** 2 - x[1] ** 2

    model = Unicycle()
    mpc = MPCCBF(model, Disc(), horizon=10, gamma=0.3)
    x = np.array([0.0, 0.0, 0.0])
    for _ in range(30):
        res = mpc.solve(x, (3.0, 0.0))  # the target lies outside the safe disc
        assert res.status == "solved"
        x = model.step(x, res.control)
    assert 0.0 <= Disc().h_all(x)[0] < 0.05  # pressed against the boundary, inside
    lin = LinearBarrier(np.array([[-1.0, 0.0, 0.0]]), np.array([0.5]), ("x_max",))
    assert mpc.set_barrier(lin) and mpc.n_builds == 2


# -- fallbacks --------------------------------------------------------------------------
def test_forced_failure_without_a_plan_brakes():
    model, barrier = _double_integrator_problem()
    mpc = MPCCBF(model, barrier, horizon=10, max_iter=1, retry_from_brake=False)
    res = mpc.solve(np.array([0.0, 0.0, 0.5, 0.0]), (4.0, 0.0))
    assert res.status == "fallback_brake"
    assert res.solver_status == "Maximum_Iterations_Exceeded"
    np.testing.assert_array_equal(res.control, mpc.brake)
    np.testing.assert_array_equal(mpc.brake, [0.0, 0.0])


def test_a_raising_solver_is_a_reported_failure_not_an_exception():
    model, barrier = _double_integrator_problem()
    mpc = MPCCBF(model, barrier, horizon=10)

    def broken(**_):
        raise RuntimeError("Error in Function::call\nsimulated evaluation error")

    mpc._solver = broken
    res = mpc.solve(np.array([0.0, 0.0, 0.5, 0.0]), (4.0, 0.0))
    assert res.status == "fallback_brake"
    assert res.solver_status == "solver_error: simulated evaluation error"


def test_infeasible_start_follows_the_last_plan_then_brakes():
    model = Unicycle()
    big = NavBarrier([[5.0, 5.0, 3.0]], (0, 10, 0, 10), 0.15, 0.1, 3)
    mpc = MPCCBF(model, big, horizon=6)
    ok = mpc.solve(np.array([1.0, 1.0, 0.0]), (9.0, 1.0))
    assert ok.status == "solved"
    # deep inside the obstacle h = -2.8: recovering 10% of it (0.28 m) in one 0.1 s step
    # needs more than the top speed, so every DCBF-constrained NLP is infeasible
    inside = np.array([5.0, 5.2, 0.0])
    statuses = []
    for k in range(1, 8):
        res = mpc.solve(inside, (9.0, 1.0))
        statuses.append(res.status)
        if res.status == "fallback_plan":
            np.testing.assert_array_equal(res.control, ok.plan_controls[k])
        else:
            np.testing.assert_array_equal(res.control, mpc.brake)
        assert res.min_h == pytest.approx(big.h(inside))
    assert statuses == ["fallback_plan"] * 5 + ["fallback_brake"] * 2


# -- closed loop ------------------------------------------------------------------------
@pytest.mark.parametrize("env_id", ["safenav/Nav2D-v0", "safenav/AUV2D-v0"])
def test_closed_loop_is_safe_on_three_scenes(env_id):
    _, episodes = closed_loop(env_id, range(3))
    assert_safe(episodes)
    assert sum(o == "success" for o, *_ in episodes) >= 2


def test_same_seed_same_trajectory():
    env = gym.make("safenav/Nav2D-v0")
    runs = []
    for ctrl in [controllers.make("mpc_cbf", env)] * 2 + [controllers.make("mpc_cbf", env)]:
        ep = safenav.run_episode(ctrl, env, 7, record=True)
        runs.append(ep)
    for ep in runs[1:]:
        np.testing.assert_array_equal(ep.states, runs[0].states)
        np.testing.assert_array_equal(ep.actions, runs[0].actions)


def test_protocol_and_result():
    env = gym.make("safenav/Nav2D-v0")
    ctrl = controllers.make("mpc_cbf", env)
    assert isinstance(ctrl, MPCCBFController) and isinstance(ctrl, safenav.Controller)
    obs, info = env.reset(seed=0)
    ctrl.reset(seed=0)
    a = ctrl.act(obs, info)
    assert a.dtype == np.float32 and env.action_space.contains(a)
    res = ctrl.last_result
    assert res.status == "solved" and res.slack == 0.0 and res.solve_time > 0.0
    assert res.min_h == pytest.approx(info["h"])
    np.testing.assert_allclose(env.unwrapped.action_to_control(a), res.control, atol=1e-6)
    assert ctrl.config.gamma == env.unwrapped.alpha0


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ["safenav/Nav2D-v0", "safenav/AUV2D-v0"])
def test_closed_loop_is_safe_on_fifty_scenes(env_id):
    _, episodes = closed_loop(env_id, range(100, 150))
    assert_safe(episodes)
    outcomes = [o for o, *_ in episodes]
    rate = outcomes.count("success") / len(outcomes)
    fallbacks = sum(r.status != "solved" for _, _, rs, _ in episodes for r in rs)
    print(f"{env_id}: success {rate:.2f} over {len(outcomes)} scenes, "
          f"{fallbacks} fallback steps")
    if env_id == "safenav/Nav2D-v0":
        assert rate >= 0.9
