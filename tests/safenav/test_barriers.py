"""Barriers, CLF and the rewards of DESIGN.md §1."""

import casadi as ca
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from safenav.barriers import (
    DistanceCLF,
    LinearBarrier,
    NavBarrier,
    cbf_condition_holds,
    check_decay,
    safety_reward,
    task_reward,
)

finite = st.floats(-1e6, 1e6, allow_nan=False)
alphas = st.floats(1e-6, 1 - 1e-6)


@given(finite, finite, alphas)
def test_r1_in_unit_interval_and_one_iff_cbf_holds(h_next, h, alpha):
    r = safety_reward(h_next, h, alpha)
    assert 0.0 < r <= 1.0
    assert (r == 1.0) == bool(cbf_condition_holds(h_next, h, alpha))


@given(finite, finite, alphas)
def test_r2_nonpositive_and_zero_iff_clf_decreases(l_next, l, beta):
    r = task_reward(l_next, l, beta)
    assert r <= 0.0
    assert (r == 0.0) == (l_next + (beta - 1) * l <= 0)


def test_rewards_vectorised_and_exact_values():
    h = np.array([1.0, 1.0, 1.0])
    h_next = np.array([1.0, 0.9, 0.5])
    r = safety_reward(h_next, h, 0.1)
    np.testing.assert_allclose(r, [1.0, 1.0, np.exp(0.5 - 0.9)])
    np.testing.assert_allclose(task_reward(np.array([2.0, 0.5]), np.array([1.0, 1.0]), 0.1),
                               [-(2.0 - 0.9), 0.0])


def test_decay_validation():
    for bad in (0.0, 1.0, -0.5, 1.5):
        with pytest.raises(ValueError, match=r"alpha0 must lie in the open interval \(0, 1\)"):
            check_decay(bad, "alpha0")


def _nav_barrier():
    obstacles = np.array([[3.0, 3.0, 0.5], [6.0, 4.0, 1.0]])
    return NavBarrier(obstacles, (0, 10, 0, 8), robot_radius=0.2, safety_margin=0.1,
                      state_dim=3)


def test_nav_barrier_values_by_hand():
    b = _nav_barrier()
    h = b.h_all(np.array([3.0, 1.0, 0.0]))
    np.testing.assert_allclose(h[0], 2.0 - 0.8)
    np.testing.assert_allclose(h[1], np.hypot(3, 3) - 1.3)
    np.testing.assert_allclose(h[2:], [3.0 - 0.3, 7.0 - 0.3, 1.0 - 0.3, 7.0 - 0.3])
    assert b.h(np.array([3.0, 1.0, 0.0])) == pytest.approx(0.7)
    assert b.clearance(np.array([3.0, 1.0, 0.0])) == pytest.approx(0.8)


def test_nav_barrier_gradient_matches_finite_differences():
    b = _nav_barrier()
    rng = np.random.default_rng(0)
    for x in rng.uniform([0.5, 0.5, -3], [9.5, 7.5, 3], size=(20, 3)):
        g = b.grad_all(x)
        eps = 1e-6
        fd = np.stack([(b.h_all(x + eps * e) - b.h_all(x - eps * e)) / (2 * eps)
                       for e in np.eye(3)], axis=-1)
        np.testing.assert_allclose(g, fd, atol=1e-6)


def test_nav_barrier_casadi_twin():
    b = _nav_barrier()
    x = ca.SX.sym("x", 3)
    fn = ca.Function("h", [x], [b.h_all_sym(x)])
    for xi in np.random.default_rng(1).uniform(0, 8, size=(10, 3)):
        np.testing.assert_allclose(np.array(fn(xi)).ravel(), b.h_all(xi), atol=1e-12)


def test_linear_barrier_box_and_gradient():
    lb = LinearBarrier.box(4, {0: (-2.0, 2.0), 2: (-0.2, 0.2)}, ("x", "xd", "th", "thd"))
    h = lb.h_all(np.array([1.5, 9.0, -0.1, 9.0]))
    np.testing.assert_allclose(h, [0.5, 3.5, 0.3, 0.1])
    assert lb.grad_all(np.zeros((3, 4))).shape == (3, 4, 4)
    x = ca.SX.sym("x", 4)
    fn = ca.Function("h", [x], [lb.h_all_sym(x)])
    np.testing.assert_allclose(np.array(fn([1.5, 9.0, -0.1, 9.0])).ravel(), h)


def test_clf_distance_and_gradient():
    clf = DistanceCLF([3.0, 4.0], (0, 1))
    assert clf.l(np.zeros(3)) == pytest.approx(5.0)
    np.testing.assert_allclose(clf.grad(np.zeros(3)), [-0.6, -0.8, 0.0])
    np.testing.assert_allclose(clf.grad(np.array([3.0, 4.0, 1.0])), 0.0)
