"""Eq. (3): the cvxpy solve against the closed form, the constraints, the degenerate cases."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import learners.restricted as restricted_module
from learners.restricted import (
    DEFAULT_TOLERANCES,
    REDUCED_ACCURACY,
    preconditioned_restricted_step,
    restricted_direction,
    restricted_direction_closed_form,
)

REL = 1e-6


def _tolerance(status: str) -> float:
    """The agreement with the closed form that a solve with this status promises
    (learners/restricted.py, the comment on CLARABEL_SETTINGS)."""
    if status.endswith(DEFAULT_TOLERANCES):
        return 1e-3
    return REDUCED_ACCURACY if status == "optimal_inaccurate" else REL


def _rel_err(e, ref, g2):
    return np.linalg.norm(e - ref) / max(np.linalg.norm(g2), 1e-300)


def _check_constraints(e, g1, g2, delta):
    n1, n2, ne = np.linalg.norm(g1), np.linalg.norm(g2), np.linalg.norm(e)
    # e . g1 >= 0, to rounding relative to the scale of the inputs.
    assert e @ g1 >= -1e-8 * max(1.0, n1 * n2)
    assert ne <= n2 * (1 + 1e-6)
    if ne > 1e-9 * n2 and n1 > 0 and delta > 0:
        assert (e @ g1) / (ne * n1) >= delta - 1e-6


def _pair(seed: int, n: int, mix: float, scale: float):
    """g2 = mix * g1 + noise: mix < 0 makes the constraint bind, mix ~ -1 nearly antiparallel."""
    rng = np.random.default_rng(seed)
    g1 = rng.normal(size=n)
    g2 = mix * g1 * math.sqrt(n) / np.linalg.norm(g1) + rng.normal(size=n)
    return scale * g1, scale * g2


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.one_of(st.integers(2, 20), st.integers(21, 10_000)),
    mix=st.floats(-30.0, 30.0),
    scale=st.sampled_from([1e-6, 1e-2, 1.0, 1e3]),
    delta=st.one_of(st.just(0.0), st.floats(0.0, 0.999)),
)
def test_agrees_with_closed_form_and_is_feasible(seed, n, mix, scale, delta):
    g1, g2 = _pair(seed, n, mix, scale)
    res = restricted_direction(g1, g2, delta)
    ref = restricted_direction_closed_form(g1, g2, delta)
    assert _rel_err(res.e, ref, g2) <= _tolerance(res.status), res.status
    _check_constraints(res.e, g1, g2, delta)
    _check_constraints(ref, g1, g2, delta)
    cos12 = g1 @ g2 / (np.linalg.norm(g1) * np.linalg.norm(g2))
    assert res.active == (cos12 < delta) or abs(cos12 - delta) < 1e-12
    assert res.norm_ratio == pytest.approx(np.linalg.norm(res.e) / np.linalg.norm(g2))


@pytest.mark.parametrize("n", [2, 10, 1000, 10_000])
@pytest.mark.parametrize("delta", [0.0, 0.2, 0.7])
def test_random_unit_scale(n, delta):
    rng = np.random.default_rng(n)
    for _ in range(5):
        g1, g2 = rng.normal(size=n), rng.normal(size=n) - rng.uniform(0, 2) * rng.normal(size=n)
        g2 -= rng.uniform(0, 3) * g1
        res = restricted_direction(g1, g2, delta)
        ref = restricted_direction_closed_form(g1, g2, delta)
        assert _rel_err(res.e, ref, g2) <= _tolerance(res.status)
        assert res.e @ g1 >= -1e-8
        assert np.linalg.norm(res.e) <= np.linalg.norm(g2) * (1 + 1e-6)
        if np.linalg.norm(res.e) > 0 and delta > 0:
            assert res.cos_e_g1 >= delta - 1e-6


def test_inactive_constraint_returns_g2():
    g1 = np.array([1.0, 0.0, 0.0])
    g2 = np.array([1.0, 2.0, -1.0])
    res = restricted_direction(g1, g2)
    assert not res.active
    np.testing.assert_allclose(res.e, g2, rtol=1e-7, atol=1e-6)
    assert res.norm_ratio == pytest.approx(1.0, abs=1e-6)


def test_active_constraint_projects_onto_boundary():
    # g2 at 135 degrees from g1: the optimum is the unit-length direction at 90 degrees.
    g1 = np.array([1.0, 0.0])
    g2 = np.array([-1.0, 1.0])
    res = restricted_direction(g1, g2)
    assert res.active
    np.testing.assert_allclose(res.e, [0.0, math.sqrt(2.0)], atol=1e-6)
    assert res.cos_e_g1 == pytest.approx(0.0, abs=1e-6)
    assert res.cos_g1_g2 == pytest.approx(-1 / math.sqrt(2.0))


def test_enhancement_tilts_toward_g1():
    g1 = np.array([1.0, 0.0])
    g2 = np.array([0.0, 2.0])  # orthogonal: feasible for delta = 0, not for delta = 0.5
    np.testing.assert_allclose(restricted_direction(g1, g2, 0.0).e, g2, atol=1e-6)
    res = restricted_direction(g1, g2, 0.5)
    assert res.active
    np.testing.assert_allclose(res.e, 2.0 * np.array([0.5, math.sqrt(0.75)]), atol=1e-6)
    assert res.cos_e_g1 == pytest.approx(0.5, abs=1e-6)


def test_enhancement_with_no_positive_direction_gives_zero():
    # cos(g1, g2) = -0.6: with delta = 0.9 every feasible e has e . g2 < 0, so e = 0.
    g1 = np.array([1.0, 0.0])
    g2 = np.array([-0.6, 0.8])
    res = restricted_direction(g1, g2, 0.9)
    np.testing.assert_allclose(res.e, 0.0, atol=1e-6)
    np.testing.assert_array_equal(restricted_direction_closed_form(g1, g2, 0.9), 0.0)


@pytest.mark.parametrize("n", [2, 50, 10_000])
def test_degenerate_cases(n):
    rng = np.random.default_rng(0)
    g = rng.normal(size=n)
    zero = np.zeros(n)
    cases = {
        "g2_zero": (g, zero, zero, False),
        "g1_zero": (zero, g, g, False),
        "parallel": (g, 2.5 * g, 2.5 * g, False),
        "antiparallel": (g, -0.5 * g, zero, True),
    }
    for name, (g1, g2, expected, active) in cases.items():
        for delta in (0.0, 0.4):
            res = restricted_direction(g1, g2, delta)
            assert res.status == f"degenerate:{name}"
            assert res.active == active
            np.testing.assert_array_equal(res.e, expected)
            np.testing.assert_array_equal(restricted_direction_closed_form(g1, g2, delta), expected)
    both_zero = restricted_direction(zero, zero)
    np.testing.assert_array_equal(both_zero.e, zero)
    assert math.isnan(both_zero.norm_ratio) and math.isnan(both_zero.cos_g1_g2)


def test_nearly_parallel_is_continuous():
    rng = np.random.default_rng(1)
    g1 = rng.normal(size=100)
    noise = rng.normal(size=100)
    for eps in (1e-3, 1e-6, 1e-9, 1e-12):
        for sign in (1.0, -1.0):
            g2 = sign * g1 + eps * noise
            res = restricted_direction(g1, g2)
            ref = restricted_direction_closed_form(g1, g2)
            assert _rel_err(res.e, ref, g2) <= REL
            assert res.e @ g1 >= -1e-8


@pytest.mark.parametrize(
    ("g1", "g2", "match"),
    [
        ([1.0, np.nan], [1.0, 0.0], "g1 contains NaN or inf"),
        ([1.0, 0.0], [np.inf, 0.0], "g2 contains NaN or inf"),
        ([1.0, 0.0], [1.0, 0.0, 0.0], "same shape"),
        ([[1.0, 0.0]], [[1.0, 0.0]], "1-D"),
        ([], [], "non-empty"),
    ],
)
def test_bad_inputs_raise(g1, g2, match):
    with pytest.raises(ValueError, match=match):
        restricted_direction(g1, g2)
    with pytest.raises(ValueError, match=match):
        restricted_direction_closed_form(g1, g2)


@pytest.mark.parametrize("delta", [-0.1, 1.0, 1.5, math.nan])
def test_bad_delta_raises(delta):
    with pytest.raises(ValueError, match="delta must lie in"):
        restricted_direction([1.0, 0.0], [0.0, 1.0], delta)


def test_bad_on_failure_raises():
    with pytest.raises(ValueError, match="on_failure"):
        restricted_direction([1.0, 0.0], [0.0, 1.0], on_failure="ignore")


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(2, 3000),
    mix=st.floats(-10.0, 10.0),
    delta=st.one_of(st.just(0.0), st.floats(0.0, 0.9)),
    spread=st.floats(0.0, 8.0),
)
def test_preconditioned_step_does_no_harm(seed, n, mix, delta, spread):
    g1, g2 = _pair(seed, n, mix, 1.0)
    rng = np.random.default_rng(seed + 1)
    p = np.exp(rng.uniform(-spread, spread, size=n))  # RMSprop-like, up to e^±8 apart
    out = preconditioned_restricted_step(g1, g2, p, delta)
    assert out.step @ g1 >= -1e-8 * max(1.0, np.linalg.norm(g1) * np.linalg.norm(g2))
    s = np.sqrt(p)
    np.testing.assert_allclose(out.step, s * out.restricted.e)
    ref = restricted_direction_closed_form(s * g1, s * g2, delta)
    assert _rel_err(out.restricted.e, ref, s * g2) <= _tolerance(out.restricted.status)


@pytest.mark.parametrize("delta", [0.0, 0.3, 0.69, 0.9])
def test_near_degenerate_accuracy(delta):
    """cos(g1, g2) within 1e-10..1e-3 of delta, on both sides: the cone constraint is just
    binding or just slack, where Clarabel stops at its reduced tolerances most often. The
    direction keeps the accuracy its status promises, and feasibility holds to rounding."""
    rng = np.random.default_rng(int(delta * 100))
    statuses = set()
    for _ in range(60):
        eps = rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-10.0, -3.0)
        th = math.acos(min(1.0, delta + eps)) * rng.choice([-1.0, 1.0])
        g1, g2 = np.array([1.0, 0.0, 0.0]), 3.0 * np.array([math.cos(th), math.sin(th), 0.0])
        res = restricted_direction(g1, g2, delta)
        ref = restricted_direction_closed_form(g1, g2, delta)
        statuses.add(res.status)
        assert _rel_err(res.e, ref, g2) <= _tolerance(res.status), (eps, res.status)
        _check_constraints(res.e, g1, g2, delta)
    assert statuses <= {"optimal", "optimal_inaccurate"}


def test_default_tolerance_retry_is_marked(monkeypatch):
    """When the tight settings fail (here: one iteration allowed), Clarabel's defaults are
    tried and the status says so; the constraints still hold to rounding."""
    monkeypatch.setattr(restricted_module, "CLARABEL_SETTINGS", {"max_iter": 1})
    g1, g2 = np.array([1.0, 0.0, 0.0]), np.array([-1.0, 2.0, 0.5])
    res = restricted_direction(g1, g2)
    assert res.status == "optimal" + DEFAULT_TOLERANCES
    ref = restricted_direction_closed_form(g1, g2)
    assert _rel_err(res.e, ref, g2) <= _tolerance(res.status)
    _check_constraints(res.e, g1, g2, 0.0)


def test_preconditioned_without_conflict_is_the_preconditioned_gradient():
    g1 = np.array([1.0, 1.0, 0.0])
    g2 = np.array([2.0, 1.0, 1.0])
    p = np.array([0.5, 2.0, 4.0])
    out = preconditioned_restricted_step(g1, g2, p)
    np.testing.assert_allclose(out.step, p * g2, rtol=1e-7)


@pytest.mark.parametrize(
    ("p", "match"),
    [([1.0, 1.0], "shape"), ([1.0, 0.0, 1.0], "positive"), ([1, np.nan, 1], "finite")],
)
def test_preconditioner_validation(p, match):
    with pytest.raises(ValueError, match=match):
        preconditioned_restricted_step(np.ones(3), np.ones(3), np.asarray(p, dtype=float))


def _solve_with_cvxpy(red, a, b, c, opts):
    """The reference path: ``problem.solve`` on fresh parameter values."""
    import warnings

    import cvxpy as cp

    assert not red.compiled
    red.a.value, red.b.value, red.c.value = a, b, c
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        red.problem.solve(solver=cp.CLARABEL, warm_start=False, **opts)
    return np.asarray(red.z.value).tobytes(), str(red.problem.status)


@pytest.mark.filterwarnings("ignore:Solution may be inaccurate")
@pytest.mark.parametrize("delta", [0.0, 0.3, 0.95])
def test_compiled_solve_is_cvxpys_solve_bit_for_bit(delta):
    """Writing b into the compiled problem gives Clarabel the input problem.solve builds:
    the same z to the last bit and the same status, at both tolerance settings, for
    general and nearly (anti)parallel objectives."""
    rng = np.random.default_rng(7)
    fast, ref = restricted_module._Reduced(), restricted_module._Reduced(compiled=False)
    a = np.array([1.0, 0.0])
    angles = [*rng.uniform(-np.pi, np.pi, 40),
              *(np.array([0.0, np.pi, np.pi / 2, -np.pi / 2]) + 1e-9)]
    for opts in (restricted_module.CLARABEL_SETTINGS, {}):
        for th in angles:
            b = np.array([math.cos(th), math.sin(th)])
            fast._solve_once(a, b, delta, opts)
            got = np.asarray(fast.z.value).tobytes(), str(fast.problem.status)
            assert got == _solve_with_cvxpy(ref, a, b, delta, opts), th
    assert all(v is not None for v in fast._compiled.values())  # the compiled path ran


def test_compiled_solve_falls_back_to_problem_solve(monkeypatch):
    """Where the compiled objective is not a signed selection of b (another cvxpy version),
    every solve goes through problem.solve, with the same results."""
    red = restricted_module._Reduced()
    monkeypatch.setattr(red, "_compile", lambda a, c, settings: None)
    ref = restricted_module._Reduced(compiled=False)
    a, b = np.array([1.0, 0.0]), np.array([-0.6, 0.8])
    red._solve_once(a, b, 0.0, {})
    assert set(red._compiled.values()) == {None}
    assert (np.asarray(red.z.value).tobytes(), str(red.problem.status)) == \
        _solve_with_cvxpy(ref, a, b, 0.0, {})
