"""CBF-QP filter: constraint satisfaction, agreement with an independent solver, Lie
derivatives against finite differences, relative-degree handling, infeasibility, validation."""

import doctest

import casadi as ca
import cvxpy as cp
import gymnasium as gym
import numpy as np
import pytest

import controllers.cbf_qp as cbf_module
import safenav  # noqa: F401  (registers the environments)
from controllers.cbf_qp import CBFQPConfig, CBFQPFilter
from safenav.barriers import Barrier, NavBarrier
from safenav.models import AUV3DOF, DoubleIntegrator, Unicycle


def episode_objects(env_id, seed):
    env = gym.make(env_id)
    env.reset(seed=seed)
    base = env.unwrapped
    return base.model, base.barrier, base.scene


def random_states(model, barrier, scene, rng, n):
    """States near the obstacles with random headings and (AUV) velocities."""
    xs = []
    while len(xs) < n:
        x = np.zeros(model.state_dim)
        if rng.random() < 0.7 and len(scene.obstacles):
            c = scene.obstacles[rng.integers(len(scene.obstacles))]
            ang = rng.uniform(-np.pi, np.pi)
            d = c[2] + barrier.inflation + rng.uniform(0.0, 1.0 if model.state_dim == 3 else 3.0)
            x[:2] = c[:2] + d * np.array([np.cos(ang), np.sin(ang)])
        else:
            lo, hi = np.array(scene.bounds[::2]), np.array(scene.bounds[1::2])
            x[:2] = rng.uniform(lo, hi)
        x[2] = rng.uniform(-np.pi, np.pi)
        if model.state_dim == 6:
            x[3:] = rng.uniform([-0.2, -0.2, -0.3], [1.2, 0.2, 0.3])
        if barrier.h(x) > 0.0:
            xs.append(x)
    return xs


CASES = [("safenav/Nav2D-v0", 0), ("safenav/Nav2D-v0", 1), ("safenav/AUV2D-v0", 0),
         ("safenav/AUV2D-v0", 1)]


def test_module_docstring_example_runs():
    result = doctest.testmod(cbf_module, optionflags=doctest.ELLIPSIS)
    assert result.attempted > 10 and result.failed == 0


@pytest.mark.parametrize(("env_id", "seed"), CASES)
def test_solved_action_satisfies_every_constraint(env_id, seed):
    model, barrier, scene = episode_objects(env_id, seed)
    flt = CBFQPFilter(model, barrier, passthrough=False)
    rng = np.random.default_rng(seed)
    solved = 0
    for x in random_states(model, barrier, scene, rng, 60):
        u_nom = rng.uniform(model.u_low, model.u_high)
        res = flt.filter(x, u_nom)
        assert res.status in ("solved", "infeasible")
        assert np.all(res.action >= model.u_low) and np.all(res.action <= model.u_high)
        if res.status == "solved":
            solved += 1
            rows = flt.cbf_rows(x)
            assert np.min(rows.A @ res.action + rows.b) >= -1e-6
            assert res.slack == 0.0
    assert solved >= 40


@pytest.mark.parametrize(("env_id", "seed"), CASES)
def test_safe_nominal_is_returned(env_id, seed):
    model, barrier, scene = episode_objects(env_id, seed)
    rng = np.random.default_rng(10 + seed)
    qp_filter = CBFQPFilter(model, barrier, passthrough=False)
    fast_filter = CBFQPFilter(model, barrier)
    checked = 0
    for x in random_states(model, barrier, scene, rng, 200):
        u_nom = rng.uniform(model.u_low, model.u_high)
        rows = qp_filter.cbf_rows(x)
        if np.min(rows.A @ u_nom + rows.b) < 1e-3:
            continue
        checked += 1
        res = qp_filter.filter(x, u_nom)
        assert res.status == "solved"
        np.testing.assert_allclose(res.action, u_nom, atol=1e-6 * np.max(model.u_high))
        fast = fast_filter.filter(x, u_nom)
        assert fast.status == "passthrough" and not fast.intervened
        np.testing.assert_array_equal(fast.action, u_nom)
    assert checked >= 20


def reference_qp(rows, W, u_nom, model):
    """The same QP in physical units, built independently in cvxpy and solved by OSQP."""
    u = cp.Variable(model.control_dim)
    cons = [rows.A @ u + rows.b >= 0, u >= model.u_low, u <= model.u_high]
    prob = cp.Problem(cp.Minimize(cp.quad_form(u - u_nom, W)), cons)
    prob.solve(solver=cp.OSQP, eps_abs=1e-12, eps_rel=1e-12, max_iter=200000, polishing=True)
    return prob.status, u.value


@pytest.mark.parametrize(("env_id", "seed"), CASES[::2] + [("safenav/AUV2D-v0", 3)])
def test_agrees_with_cvxpy_osqp(env_id, seed):
    model, barrier, scene = episode_objects(env_id, seed)
    flt = CBFQPFilter(model, barrier, passthrough=False)
    rng = np.random.default_rng(20 + seed)
    compared = 0
    for x in random_states(model, barrier, scene, rng, 60):  # some AUV states cannot brake in time
        u_nom = rng.uniform(model.u_low, model.u_high)
        res = flt.filter(x, u_nom)
        status, u_ref = reference_qp(flt.cbf_rows(x), flt.W, u_nom, model)
        if res.status == "infeasible":
            assert status == "infeasible"
            continue
        assert res.status == "solved" and status == "optimal"
        np.testing.assert_allclose(res.action, u_ref, atol=1e-5)
        compared += 1
    assert compared >= 30


def finite_difference_rate(fun, x, xdot, eps):
    return (fun(x + eps * xdot) - fun(x - eps * xdot)) / (2 * eps)


def test_degree_one_rows_are_hdot_plus_gamma_h():
    model, barrier, scene = episode_objects("safenav/Nav2D-v0", 2)
    gamma = 0.7
    flt = CBFQPFilter(model, barrier, gain=gamma)
    assert flt.lookahead == pytest.approx(0.15) and np.all(flt.degree == 1)
    rng = np.random.default_rng(0)
    for x in random_states(model, barrier, scene, rng, 20):
        u = rng.uniform(model.u_low, model.u_high)
        rows = flt.cbf_rows(x)
        hdot = finite_difference_rate(lambda z: flt.cbf_rows(z).h_cbf, x, model.xdot(x, u), 1e-6)
        np.testing.assert_allclose(rows.A @ u + rows.b, hdot + gamma * rows.h_cbf, atol=1e-6)
        # the look-ahead barrier is a lower bound of the true one (1-Lipschitz barrier)
        assert np.all(rows.h_cbf <= rows.h + 1e-12)


def test_degree_two_rows_are_the_hocbf():
    model, barrier, scene = episode_objects("safenav/AUV2D-v0", 2)
    k1, k2 = 0.3, 0.8
    flt = CBFQPFilter(model, barrier, hocbf_gains=(k1, k2))
    assert flt.lookahead == pytest.approx(0.5) and np.all(flt.degree == 2)
    rng = np.random.default_rng(1)

    def psi1(z):
        hdot = finite_difference_rate(lambda w: flt.cbf_rows(w).h_cbf, z, model.f(z), 1e-6)
        return hdot + k1 * flt.cbf_rows(z).h_cbf

    for x in random_states(model, barrier, scene, rng, 10):
        u = rng.uniform(model.u_low, model.u_high)
        rows = flt.cbf_rows(x)
        psi1_dot = finite_difference_rate(psi1, x, model.xdot(x, u), 1e-3)
        np.testing.assert_allclose(rows.A @ u + rows.b, psi1_dot + k2 * psi1(x),
                                   rtol=1e-4, atol=1e-4)


def test_relative_degree_and_lookahead_detection():
    nav = episode_objects("safenav/Nav2D-v0", 0)
    auv = episode_objects("safenav/AUV2D-v0", 0)
    cart = episode_objects("safenav/CartPoleSafe-v0", 0)
    f = CBFQPFilter(nav[0], nav[1], lookahead=0.0)
    assert np.all(f.degree == 1) and f.dead_inputs == (1,)        # speed only: no steering
    f = CBFQPFilter(nav[0], nav[1])
    assert f.heading == 2 and f.lookahead == 0.15 and f.dead_inputs == ()
    f = CBFQPFilter(auv[0], auv[1], lookahead=0.0)
    assert np.all(f.degree == 2) and f.dead_inputs == (1,)        # surge only
    f = CBFQPFilter(auv[0], auv[1])
    assert f.heading == 2 and f.lookahead == 0.5 and f.dead_inputs == ()
    f = CBFQPFilter(cart[0], cart[1])
    assert np.all(f.degree == 2) and f.lookahead == 0.0
    di = DoubleIntegrator((-1, -1), (1, 1), 0.1)
    f = CBFQPFilter(di, NavBarrier([[2, 0, 0.5]], (-5, 5, -5, 5), 0.1, 0.0, 4))
    assert np.all(f.degree == 2) and f.lookahead == 0.0 and f.heading is None


class SpeedBarrier(Barrier):
    """h = 1 - v_x^2 on a double integrator: relative degree 1; h = x is degree 2."""

    names = ("speed", "position")

    def h_all(self, x):
        x = np.asarray(x)
        return np.stack([1.0 - x[..., 2] ** 2, x[..., 0] + 5.0], axis=-1)

    def grad_all(self, x):
        raise NotImplementedError

    def h_all_sym(self, x):
        return ca.vertcat(1.0 - x[2] ** 2, x[0] + 5.0)


def test_mixed_relative_degree_rows():
    di = DoubleIntegrator((-1, -1), (1, 1), 0.1)
    f = CBFQPFilter(di, SpeedBarrier())
    assert f.degree.tolist() == [1, 2]
    x = np.array([0.0, 0.0, 0.9, 0.0])
    res = f.filter(x, np.array([1.0, 0.0]))
    rows = f.cbf_rows(x)
    assert res.status == "solved" and np.min(rows.A @ res.action + rows.b) >= -1e-9
    assert "speed" in res.active


def boxed_unicycle():
    """A unicycle surrounded on four sides, already inside every inflated obstacle."""
    model = Unicycle()
    obstacles = [[1.0, 0.0, 0.9], [-1.0, 0.0, 0.9], [0.0, 1.0, 0.9], [0.0, -1.0, 0.9]]
    return model, NavBarrier(obstacles, (-5, 5, -5, 5), 0.15, 0.1, 3)


def test_boxed_in_returns_documented_fallback():
    model, barrier = boxed_unicycle()
    flt = CBFQPFilter(model, barrier)
    x = np.array([0.0, 0.0, 0.3])
    res = flt.filter(x, np.array([1.0, 0.0]))
    assert res.status == "infeasible" and res.intervened and res.slack > 0.0
    assert res.min_h < 0.0
    assert np.all(np.isfinite(res.action))
    assert np.all(res.action >= model.u_low) and np.all(res.action <= model.u_high)
    # the fallback minimises the worst row-normalised violation over the input box
    rows = flt.cbf_rows(x)
    half = 0.5 * (model.u_high - model.u_low)
    norm = np.linalg.norm(rows.A * half, axis=1)

    def worst(u):
        return np.min((np.atleast_2d(u) @ rows.A.T + rows.b) / norm, axis=-1)

    grid = np.stack(np.meshgrid(np.linspace(model.u_low[0], model.u_high[0], 61),
                                np.linspace(model.u_low[1], model.u_high[1], 61)), -1)
    assert worst(res.action)[0] >= worst(grid.reshape(-1, 2)).max() - 1e-3
    # the same situation with the slack on is 'relaxed', with the same slack reported
    relaxed = CBFQPFilter(model, barrier, slack=True).filter(x, np.array([1.0, 0.0]))
    assert relaxed.status == "relaxed" and relaxed.intervened
    assert relaxed.slack == pytest.approx(res.slack, rel=1e-3)


def test_auv_too_fast_at_a_wall_is_infeasible_not_an_exception():
    model = AUV3DOF()
    barrier = NavBarrier(np.zeros((0, 3)), (0, 20, 0, 20), 0.4, 0.2, 6)
    flt = CBFQPFilter(model, barrier, lookahead=0.0)
    x = np.array([19.2, 10.0, 0.0, 1.5, 0.0, 0.0])    # 0.2 m from the inflated wall at 1.5 m/s
    res = flt.filter(x, np.array([7.0, 0.0]))
    assert res.status == "infeasible" and res.slack > 0.0
    np.testing.assert_allclose(res.action, [model.u_low[0], res.action[1]])   # full reverse
    hard = CBFQPFilter(model, barrier, lookahead=0.0, slack=True, slack_penalty=1e6)
    assert hard.filter(x, np.array([7.0, 0.0])).status == "relaxed"


def test_rows_out_of_range_are_padded_and_capacity_is_kept():
    model, barrier, scene = episode_objects("safenav/Nav2D-v0", 0)
    flt = CBFQPFilter(model, barrier, capacity=30, passthrough=False)
    assert flt.capacity == 30
    _, other, _ = episode_objects("safenav/Nav2D-v0", 5)
    flt.rebind(model, other)
    assert flt.capacity == 30
    big = NavBarrier(np.column_stack([np.arange(40) % 10 + 0.5, np.arange(40) // 10 * 2 + 1,
                                      np.full(40, 0.1)]), (0, 10, 0, 10), 0.15, 0.1, 3)
    flt.rebind(model, big)
    assert flt.capacity == 44
    x = np.array([0.5, 2.0, 0.0])
    res = flt.filter(x, np.array([1.0, 0.0]))
    rows = flt.cbf_rows(x)
    assert res.status == "solved" and np.min(rows.A @ res.action + rows.b) >= -1e-6
    near = CBFQPFilter(model, big, max_range=0.3, passthrough=False).filter(x, np.array([1, 0]))
    far_rows = rows.h > 0.3
    assert not any(barrier_name in near.active for barrier_name in
                   np.asarray(big.names)[far_rows])


def test_weight_changes_the_correction():
    model, barrier = Unicycle(), NavBarrier([[1.0, 0.2, 0.3]], (-5, 5, -5, 5), 0.15, 0.1, 3)
    x = np.array([0.35, 0.0, 0.0])
    u_nom = np.array([1.0, 0.0])
    speed_cheap = CBFQPFilter(model, barrier, weight=(1.0, 100.0)).filter(x, u_nom)
    steer_cheap = CBFQPFilter(model, barrier, weight=(100.0, 1.0)).filter(x, u_nom)
    assert abs(speed_cheap.action[1]) < abs(steer_cheap.action[1])
    assert speed_cheap.action[0] < steer_cheap.action[0]


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"gain": 0.0}, "gain"),
    ({"gain": -1.0}, "gain"),
    ({"hocbf_gains": (1.0, 0.0)}, "hocbf_gains"),
    ({"weight": (1.0, -1.0)}, "positive definite"),
    ({"weight": ((1.0, 2.0), (2.0, 1.0))}, "positive definite"),
    ({"weight": ((1.0, 0.5), (0.0, 1.0))}, "symmetric"),
    ({"weight": (1.0, 1.0, 1.0)}, "shape"),
    ({"lookahead": -0.1}, "lookahead"),
    ({"lookahead": "far"}, "lookahead"),
    ({"relative_degree": 3}, "relative_degree"),
    ({"margin": -1.0}, "margin"),
    ({"slack_penalty": 0.0}, "slack_penalty"),
    ({"no_such_option": 1}, "unknown CBF-QP option"),
    ({"heading_index": 7}, "heading_index"),
])
def test_construction_is_validated(kwargs, message):
    model, barrier = Unicycle(), NavBarrier([[1.0, 0.0, 0.3]], (-5, 5, -5, 5), 0.15, 0.1, 3)
    with pytest.raises(ValueError, match=message):
        CBFQPFilter(model, barrier, **kwargs)


def test_bad_inputs_raise_value_error():
    model, barrier = Unicycle(), NavBarrier([[1.0, 0.0, 0.3]], (-5, 5, -5, 5), 0.15, 0.1, 3)
    flt = CBFQPFilter(model, barrier)
    with pytest.raises(ValueError, match="state must be"):
        flt.filter(np.zeros(4), np.zeros(2))
    with pytest.raises(ValueError, match="u_nom must be"):
        flt.filter(np.zeros(3), np.array([np.nan, 0.0]))
    with pytest.raises(ValueError, match="ControlAffineModel"):
        CBFQPFilter(object(), barrier)
    with pytest.raises(ValueError, match="Barrier"):
        CBFQPFilter(model, object())
    with pytest.raises(TypeError, match="CBFQPConfig"):
        CBFQPFilter(model, barrier, config={"gain": 1.0})


def test_config_object_and_overrides():
    cfg = CBFQPConfig(gain=2.0, slack=True)
    model, barrier = Unicycle(), NavBarrier([[1.0, 0.0, 0.3]], (-5, 5, -5, 5), 0.15, 0.1, 3)
    flt = CBFQPFilter(model, barrier, cfg, margin=0.05)
    assert flt.config.gain == 2.0 and flt.config.slack and flt.config.margin == 0.05
    rows = flt.cbf_rows(np.zeros(3))
    np.testing.assert_allclose(rows.h_cbf, CBFQPFilter(model, barrier, cfg).cbf_rows(
        np.zeros(3)).h_cbf - 0.05)
