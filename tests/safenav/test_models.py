"""Dynamics: numpy and CasADi twins agree; f + g u matches the step; validation."""

import casadi as ca
import numpy as np
import pytest

from safenav.models import AUV3DOF, AUVParams, CartPole, DoubleIntegrator, Unicycle

MODELS = [
    Unicycle(),
    AUV3DOF(AUVParams(current=(0.15, -0.1))),
    CartPole(),
    DoubleIntegrator(),
]


def _random_states(model, rng, n=20):
    x = rng.normal(size=(n, model.state_dim))
    return x


def _random_controls(model, rng, n=20):
    return rng.uniform(model.u_low, model.u_high, size=(n, model.control_dim))


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_casadi_twin_agrees_with_numpy(model):
    rng = np.random.default_rng(0)
    xs, us = _random_states(model, rng), _random_controls(model, rng)
    x = ca.SX.sym("x", model.state_dim)
    F = ca.Function("F", [x], [model.f_sym(x)])
    G = ca.Function("G", [x], [model.g_sym(x)])
    step = model.step_function()
    for xi, ui in zip(xs, us, strict=True):
        np.testing.assert_allclose(np.array(F(xi)).ravel(), model.f(xi), atol=1e-9, rtol=0)
        np.testing.assert_allclose(np.array(G(xi)), model.g(xi), atol=1e-9, rtol=0)
        np.testing.assert_allclose(np.array(step(xi, ui)).ravel(), model.step(xi, ui),
                                   atol=1e-9, rtol=0)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_batched_equals_single(model):
    rng = np.random.default_rng(1)
    xs, us = _random_states(model, rng), _random_controls(model, rng)
    batched = model.step(xs, us)
    single = np.array([model.step(x, u) for x, u in zip(xs, us, strict=True)])
    np.testing.assert_allclose(batched, single, atol=1e-12)
    assert model.g(xs).shape == (len(xs), model.state_dim, model.control_dim)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_control_affine_form_is_affine(model):
    rng = np.random.default_rng(2)
    x = _random_states(model, rng, 1)[0]
    u1, u2 = _random_controls(model, rng, 2)
    mid = model.xdot(x, 0.5 * (u1 + u2))
    np.testing.assert_allclose(mid, 0.5 * (model.xdot(x, u1) + model.xdot(x, u2)), atol=1e-12)


def test_unicycle_straight_line_is_exact():
    m = Unicycle(dt=0.1)
    x = m.step(np.array([0.0, 0.0, 0.3]), np.array([1.0, 0.0]))
    np.testing.assert_allclose(x, [0.1 * np.cos(0.3), 0.1 * np.sin(0.3), 0.3], atol=1e-12)


def test_auv_current_drifts_a_vehicle_at_rest():
    m = AUV3DOF(AUVParams(current=(0.2, 0.0)), dt=0.1)
    x = m.step(np.zeros(6), np.zeros(2))
    np.testing.assert_allclose(x[:2], [0.02, 0.0], atol=1e-12)


def test_auv_reaches_a_terminal_speed_that_balances_damping():
    m = AUV3DOF()
    x = np.zeros(6)
    for _ in range(2000):
        x = m.step(x, np.array([m.u_high[0], 0.0]))
    p = m.params
    # steady state: tau = (d_u + d_uu |u|) u
    assert (p.damping_u + p.quad_damping_u * x[3]) * x[3] == pytest.approx(m.u_high[0], rel=1e-6)


def test_cartpole_upright_is_an_equilibrium():
    m = CartPole()
    np.testing.assert_allclose(m.f(np.zeros(4)), 0.0, atol=1e-15)


def test_with_params_gives_a_mismatched_copy():
    m = AUV3DOF()
    heavy = m.with_params(mass=1.3 * m.params.mass)
    assert heavy.m11 > m.m11 and m.params.mass == AUVParams().mass


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"v_range": (1.0, 0.0)}, "u_low < u_high"), ({"dt": 0.0}, "dt must be > 0"),
     ({"substeps": 0}, "substeps must be a positive integer")],
)
def test_model_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Unicycle(**kwargs)


def test_params_validation():
    with pytest.raises(ValueError, match="mass must be > 0"):
        AUVParams(mass=0.0)
    with pytest.raises(ValueError, match="damping_u must be >= 0"):
        AUVParams(damping_u=-1.0)


def test_wrong_state_shape_is_reported():
    with pytest.raises(ValueError, match="last dimension 3"):
        Unicycle().step(np.zeros(4), np.zeros(2))
