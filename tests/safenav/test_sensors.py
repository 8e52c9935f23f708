"""Tests for safenav.sensors.RangeFinder."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from safenav.sensors import RangeFinder

BOX = (-6.0, 6.0, -5.0, 5.0)


# --------------------------------------------------------------------------------------
# plain-loop reference
# --------------------------------------------------------------------------------------
def reference_scan(
    sensor: RangeFinder,
    pose: np.ndarray,
    circles: np.ndarray,
    bounds: np.ndarray,
    mask: np.ndarray | None = None,
) -> np.ndarray:
    """One pose, loops over beams and circles, solving the ray-circle quadratic directly."""
    x, y, heading = (float(v) for v in pose)
    xmin, xmax, ymin, ymax = (float(v) for v in bounds)
    out = []
    present = [True] * len(circles) if mask is None else [bool(v) for v in mask]
    inside = any(
        keep and (x - cx) ** 2 + (y - cy) ** 2 <= r * r
        for keep, (cx, cy, r) in zip(present, circles, strict=True)
    )
    for phi in sensor.angles():
        if inside:
            out.append(0.0)
            continue
        ux, uy = math.cos(heading + phi), math.sin(heading + phi)
        best = math.inf
        # walls
        if ux > 0:
            best = min(best, (xmax - x) / ux)
        elif ux < 0:
            best = min(best, (xmin - x) / ux)
        if uy > 0:
            best = min(best, (ymax - y) / uy)
        elif uy < 0:
            best = min(best, (ymin - y) / uy)
        # circles: |o + t u - c|^2 = r^2  ->  t^2 + 2 (f.u) t + |f|^2 - r^2 = 0, f = o - c
        for keep, (cx, cy, r) in zip(present, circles, strict=True):
            if not keep:
                continue
            fx, fy = x - cx, y - cy
            half_b = fx * ux + fy * uy
            c0 = fx * fx + fy * fy - r * r
            disc = half_b * half_b - c0
            if disc < 0:
                continue
            roots = [-half_b - math.sqrt(disc), -half_b + math.sqrt(disc)]
            nonneg = [t for t in roots if t >= 0]
            if nonneg:
                best = min(best, min(nonneg))
        out.append(min(max(best, 0.0), sensor.max_range))
    return np.array(out)


def random_scene(
    rng: np.random.Generator, m: int, bounds: tuple[float, float, float, float] = BOX
) -> np.ndarray:
    xmin, xmax, ymin, ymax = bounds
    return np.column_stack(
        [rng.uniform(xmin, xmax, m), rng.uniform(ymin, ymax, m), rng.uniform(0.1, 1.5, m)]
    )


def random_poses(
    rng: np.random.Generator, n: int, bounds: tuple[float, float, float, float] = BOX
) -> np.ndarray:
    xmin, xmax, ymin, ymax = bounds
    return np.column_stack(
        [
            rng.uniform(xmin, xmax, n),
            rng.uniform(ymin, ymax, n),
            rng.uniform(-2 * np.pi, 2 * np.pi, n),
        ]
    )


# --------------------------------------------------------------------------------------
# agreement with the reference
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "sensor",
    [
        RangeFinder(),
        RangeFinder(n_beams=1, max_range=20.0),
        RangeFinder(n_beams=16, fov=2 * np.pi, max_range=3.0),
        RangeFinder(n_beams=5, fov=0.5, max_range=8.0),
    ],
    ids=["default", "one-beam", "full-circle", "narrow"],
)
def test_single_pose_matches_reference(sensor: RangeFinder) -> None:
    rng = np.random.default_rng(0)
    for _ in range(25):
        circles = random_scene(rng, int(rng.integers(0, 8)))
        pose = random_poses(rng, 1)[0]
        got = sensor.scan(pose, circles, BOX)
        assert got.shape == (sensor.n_beams,) and got.dtype == np.float64
        np.testing.assert_allclose(
            got, reference_scan(sensor, pose, circles, np.array(BOX)), rtol=1e-9, atol=1e-9
        )


def test_batch_shared_circles_matches_reference() -> None:
    sensor = RangeFinder(n_beams=9, max_range=6.0)
    rng = np.random.default_rng(1)
    circles = random_scene(rng, 10)
    poses = random_poses(rng, 300)  # > 256 rays: exercises the rotation path too
    got = sensor.scan(poses, circles, BOX)
    assert got.shape == (300, 9)
    want = np.stack([reference_scan(sensor, p, circles, np.array(BOX)) for p in poses])
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    # batch of one and single pose agree with the batch rows
    np.testing.assert_allclose(sensor.scan(poses[3], circles, BOX), got[3], atol=1e-12)
    np.testing.assert_allclose(sensor.scan(poses[3:4], circles, BOX)[0], got[3], atol=1e-12)


def test_batch_per_pose_circles_masks_and_bounds_match_reference() -> None:
    sensor = RangeFinder(n_beams=7, fov=1.5 * np.pi, max_range=7.0)
    rng = np.random.default_rng(2)
    n_pose, m = 120, 6
    bounds = np.column_stack(
        [
            rng.uniform(-8, -5, n_pose),
            rng.uniform(5, 8, n_pose),
            rng.uniform(-8, -5, n_pose),
            rng.uniform(5, 8, n_pose),
        ]
    )
    circles = np.stack([random_scene(rng, m) for _ in range(n_pose)])
    mask = rng.random((n_pose, m)) < 0.6
    # padding rows hold garbage that must be ignored
    garbage = rng.choice([np.nan, np.inf, -np.inf, 0.0, -3.0], size=circles.shape)
    circles = np.where(mask[:, :, None], circles, garbage)
    poses = random_poses(rng, n_pose, (-4.5, 4.5, -4.5, 4.5))
    got = sensor.scan(poses, circles, bounds, mask=mask)
    assert got.shape == (n_pose, 7)
    assert np.all(np.isfinite(got))
    want = np.stack(
        [reference_scan(sensor, poses[i], circles[i], bounds[i], mask[i]) for i in range(n_pose)]
    )
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_shared_circles_with_shared_or_per_pose_mask() -> None:
    sensor = RangeFinder(n_beams=11)
    rng = np.random.default_rng(3)
    circles = random_scene(rng, 8)
    circles[5] = [np.nan, np.nan, np.nan]
    shared = np.ones(8, dtype=bool)
    shared[5] = False
    poses = random_poses(rng, 40)
    got = sensor.scan(poses, circles, BOX, mask=shared)
    np.testing.assert_allclose(got, sensor.scan(poses, np.delete(circles, 5, 0), BOX), atol=1e-12)
    per_pose = np.tile(shared, (40, 1))
    per_pose[::2, 0] = False
    got2 = sensor.scan(poses, circles, BOX, mask=per_pose)
    want2 = np.stack(
        [reference_scan(sensor, poses[i], circles, np.array(BOX), per_pose[i]) for i in range(40)]
    )
    np.testing.assert_allclose(got2, want2, rtol=1e-9, atol=1e-9)
    # single pose with a mask
    np.testing.assert_allclose(sensor.scan(poses[1], circles, BOX, mask=shared), got[1], atol=1e-12)


# --------------------------------------------------------------------------------------
# hand-checked cases
# --------------------------------------------------------------------------------------
def test_hand_checked_circle_and_wall() -> None:
    sensor = RangeFinder(n_beams=9, fov=np.pi, max_range=10.0)
    centre = sensor.n_beams // 2
    assert sensor.angles()[centre] == 0.0
    box = (-10.0, 4.0, -10.0, 10.0)
    assert sensor.scan([0.0, 0.0, 0.0], [[3.0, 0.0, 1.0]], box)[centre] == pytest.approx(2.0)
    assert sensor.scan([0.0, 0.0, 0.0], np.zeros((0, 3)), box)[centre] == pytest.approx(4.0)
    assert sensor.scan([0.0, 0.0, 0.0], [], box)[centre] == pytest.approx(4.0)
    # facing +y: the wall at y = 10; beam at -pi/2 (right side) sees the wall x = 4
    ranges = sensor.scan([0.0, 0.0, np.pi / 2], [], box)
    assert ranges[centre] == pytest.approx(10.0)
    assert ranges[0] == pytest.approx(4.0)
    # a beam at 45 degrees into the corner x = 4 hits first
    diag = RangeFinder(n_beams=1, max_range=10.0).scan([0.0, 0.0, np.pi / 4], [], (-1, 4, -1, 5))
    assert diag[0] == pytest.approx(4.0 * np.sqrt(2.0))


def test_max_range_clipping() -> None:
    sensor = RangeFinder(n_beams=9, max_range=2.5)
    ranges = sensor.scan([0.0, 0.0, 0.0], [[4.0, 0.0, 1.0]], (-100.0, 100.0, -100.0, 100.0))
    np.testing.assert_array_equal(ranges, np.full(9, 2.5))
    close = sensor.scan([0.0, 0.0, 0.0], [[2.0, 0.0, 0.5]], (-100.0, 100.0, -100.0, 100.0))
    assert close[4] == pytest.approx(1.5)
    assert close.max() == 2.5


def test_inside_circle_reads_zero() -> None:
    sensor = RangeFinder(n_beams=12, fov=2 * np.pi)
    circles = np.array([[4.0, 4.0, 0.5], [0.2, -0.1, 0.5]])
    np.testing.assert_array_equal(sensor.scan([0.0, 0.0, 1.0], circles, BOX), np.zeros(12))
    poses = np.array([[0.0, 0.0, 1.0], [-3.0, -3.0, 0.0]])
    got = sensor.scan(poses, circles, BOX)
    np.testing.assert_array_equal(got[0], np.zeros(12))
    assert np.all(got[1] > 0)


def test_angles() -> None:
    np.testing.assert_array_equal(RangeFinder(n_beams=1).angles(), [0.0])
    np.testing.assert_allclose(
        RangeFinder(n_beams=3, fov=np.pi).angles(), [-np.pi / 2, 0, np.pi / 2]
    )
    full = RangeFinder(n_beams=4, fov=2 * np.pi).angles()
    np.testing.assert_allclose(full, [-np.pi, -np.pi / 2, 0.0, np.pi / 2])
    sensor = RangeFinder()
    a = sensor.angles()
    a[0] = 99.0  # a copy: the sensor is unaffected
    assert sensor.angles()[0] == -np.pi / 2


def test_infinite_bounds_mean_no_wall() -> None:
    sensor = RangeFinder(n_beams=3, max_range=50.0)
    box = (-np.inf, 4.0, -np.inf, np.inf)
    np.testing.assert_allclose(sensor.scan([0.0, 0.0, 0.0], [], box), [50.0, 4.0, 50.0])


def test_empty_batch() -> None:
    assert RangeFinder().scan(np.zeros((0, 3)), [[1.0, 1.0, 0.5]], BOX).shape == (0, 9)


# --------------------------------------------------------------------------------------
# noise
# --------------------------------------------------------------------------------------
def test_noise_is_reproducible_and_bounded() -> None:
    sensor = RangeFinder(n_beams=9, max_range=3.0, noise_std=0.5)
    rng = np.random.default_rng(4)
    circles, poses = random_scene(rng, 5), random_poses(rng, 50)
    a = sensor.scan(poses, circles, BOX, rng=np.random.default_rng(7))
    b = sensor.scan(poses, circles, BOX, rng=np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    assert np.all((a >= 0.0) & (a <= 3.0))
    assert not np.array_equal(a, sensor.scan(poses, circles, BOX, rng=np.random.default_rng(8)))


def test_noise_std_on_open_scene() -> None:
    box = (-10.0, 10.0, -10.0, 10.0)
    sensor = RangeFinder(n_beams=9, max_range=20.0, noise_std=0.2)
    clean = RangeFinder(n_beams=9, max_range=20.0)
    poses = np.zeros((2000, 3))
    noisy = sensor.scan(poses, [], box, rng=np.random.default_rng(5))
    err = noisy - clean.scan(poses, [], box)
    assert abs(err.mean()) < 0.01
    assert err.std() == pytest.approx(0.2, rel=0.03)


def test_zero_noise_ignores_rng() -> None:
    sensor = RangeFinder()
    rng = np.random.default_rng(0)
    state = rng.bit_generator.state
    sensor.scan([0.0, 0.0, 0.0], [], BOX, rng=rng)
    assert rng.bit_generator.state == state


# --------------------------------------------------------------------------------------
# properties
# --------------------------------------------------------------------------------------
finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    n_beams=st.integers(1, 24),
    fov=st.floats(1e-3, 2 * np.pi),
    max_range=st.floats(1e-3, 50.0),
    noise_std=st.sampled_from([0.0, 0.3]),
    poses=arrays(np.float64, st.tuples(st.integers(1, 6), st.just(3)), elements=finite),
    circles=arrays(
        np.float64,
        st.tuples(st.integers(0, 6), st.just(3)),
        elements=st.one_of(st.floats(-1e3, 1e3), st.sampled_from([np.nan, np.inf, -np.inf, -1.0])),
    ),
    mask_seed=st.integers(0, 2**31 - 1),
)
def test_ranges_always_within_limits_and_never_nan(
    n_beams: int,
    fov: float,
    max_range: float,
    noise_std: float,
    poses: np.ndarray,
    circles: np.ndarray,
    mask_seed: int,
) -> None:
    sensor = RangeFinder(n_beams=n_beams, fov=fov, max_range=max_range, noise_std=noise_std)
    rng = np.random.default_rng(mask_seed)
    # Unmasked rows must be valid: mask out every row with non-finite values or a negative
    # radius, plus a random extra subset.
    valid_rows = np.all(np.isfinite(circles), axis=1) & (circles[:, 2] >= 0)
    mask = valid_rows & (rng.random(len(circles)) < 0.8)
    lo = np.min(poses[:, :2]) - 1.0
    hi = np.max(poses[:, :2]) + 1.0
    bounds = (lo, hi, lo, hi)  # every pose is inside
    out = sensor.scan(poses, circles, bounds, mask=mask, rng=rng)
    assert out.shape == (len(poses), n_beams)
    assert not np.any(np.isnan(out))
    assert np.all((out >= 0.0) & (out <= max_range))


# --------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_beams": 0}, r"n_beams must be an integer >= 1"),
        ({"n_beams": 2.0}, r"n_beams must be an integer >= 1"),
        ({"n_beams": True}, r"n_beams must be an integer >= 1"),
        ({"fov": 0.0}, r"fov must satisfy 0 < fov <= 2\*pi"),
        ({"fov": 7.0}, r"fov must satisfy 0 < fov <= 2\*pi"),
        ({"fov": float("nan")}, r"fov must be a finite real number"),
        ({"max_range": 0.0}, r"max_range must be > 0"),
        ({"max_range": "5"}, r"max_range must be a finite real number"),
        ({"noise_std": -0.1}, r"noise_std must be >= 0"),
    ],
)
def test_constructor_validation(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        RangeFinder(**kwargs)  # type: ignore[arg-type]


def test_scan_validation() -> None:
    sensor = RangeFinder(n_beams=3)
    ok_pose, ok_circles = np.zeros(3), np.array([[2.0, 2.0, 0.5]])
    with pytest.raises(ValueError, match=r"rng is required when noise_std > 0"):
        RangeFinder(noise_std=0.1).scan(ok_pose, ok_circles, BOX)
    with pytest.raises(ValueError, match=r"rng must be a numpy.random.Generator"):
        RangeFinder(noise_std=0.1).scan(ok_pose, ok_circles, BOX, rng=0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"poses must have shape \(3,\) or \(B, 3\)"):
        sensor.scan(np.zeros(2), ok_circles, BOX)
    with pytest.raises(ValueError, match=r"poses must have shape"):
        sensor.scan(np.zeros((4, 2)), ok_circles, BOX)
    with pytest.raises(ValueError, match=r"poses must be finite"):
        sensor.scan([0.0, np.nan, 0.0], ok_circles, BOX)
    with pytest.raises(ValueError, match=r"circles must have shape \(m, 3\)"):
        sensor.scan(ok_pose, np.zeros((2, 2)), BOX)
    with pytest.raises(ValueError, match=r"circles must have shape \(m, 3\)"):
        sensor.scan(ok_pose, np.zeros((1, 2, 3)), BOX)  # per-pose circles need a batch
    with pytest.raises(ValueError, match=r"per-pose circles must have shape \(B, m, 3\)"):
        sensor.scan(np.zeros((4, 3)), np.zeros((3, 2, 3)), BOX)
    with pytest.raises(ValueError, match=r"circles\[1\] must be finite with radius >= 0"):
        sensor.scan(ok_pose, [[2.0, 2.0, 0.5], [1.0, np.nan, 1.0]], BOX)
    with pytest.raises(ValueError, match=r"circles\[0\] must be finite with radius >= 0"):
        sensor.scan(ok_pose, [[2.0, 2.0, -0.5]], BOX)
    with pytest.raises(ValueError, match=r"circles\[2, 0\] must be finite"):
        bad = np.ones((4, 1, 3))
        bad[2, 0, 2] = -1.0
        sensor.scan(np.zeros((4, 3)), bad, BOX)
    with pytest.raises(ValueError, match=r"mask must be a boolean array"):
        sensor.scan(ok_pose, ok_circles, BOX, mask=np.ones(1))
    with pytest.raises(ValueError, match=r"mask must have shape \(1,\)"):
        sensor.scan(ok_pose, ok_circles, BOX, mask=np.ones(2, dtype=bool))
    with pytest.raises(ValueError, match=r"mask must have shape \(1,\) or \(4, 1\)"):
        sensor.scan(np.zeros((4, 3)), ok_circles, BOX, mask=np.ones((3, 1), dtype=bool))
    with pytest.raises(ValueError, match=r"bounds must have shape \(4,\)"):
        sensor.scan(ok_pose, ok_circles, (0.0, 1.0, 0.0))
    with pytest.raises(ValueError, match=r"bounds must have shape \(4,\) or \(4, 4\)"):
        sensor.scan(np.zeros((4, 3)), ok_circles, np.zeros((3, 4)))
    with pytest.raises(ValueError, match=r"bounds need xmin < xmax and ymin < ymax"):
        sensor.scan(ok_pose, ok_circles, (1.0, -1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match=r"bounds\[1\] needs xmin < xmax"):
        sensor.scan(np.zeros((2, 3)), ok_circles, [BOX, (0.0, 1.0, np.nan, 1.0)])
