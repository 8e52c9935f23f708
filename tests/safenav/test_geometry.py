"""Tests for safenav.geometry: shortest paths among inflated circular obstacles."""

from __future__ import annotations

import numpy as np
import pytest

from safenav.geometry import segment_clear, shortest_path, shortest_path_length

BOX = (-10.0, 10.0, -10.0, 10.0)


def exact_around_disc(a: float, r: float) -> float:
    """Exact shortest path from (-a, 0) to (a, 0) around a disc of radius r at the origin."""
    return 2.0 * np.sqrt(a * a - r * r) + r * (np.pi - 2.0 * np.arccos(r / a))


def min_clearance(waypoints: np.ndarray, circles: np.ndarray, inflate: float) -> float:
    """Smallest (distance to centre) / (inflated radius) over points densely sampled on the path."""
    t = np.linspace(0.0, 1.0, 2001)[:, None, None]
    p, q = waypoints[:-1][None], waypoints[1:][None]
    pts = (p + t * (q - p)).reshape(-1, 2)
    dist = np.linalg.norm(pts[:, None, :] - circles[None, :, :2], axis=-1)
    return float(np.min(dist / (circles[:, 2] + inflate)[None, :]))


def assert_valid_path(
    length: float,
    waypoints: np.ndarray,
    start: np.ndarray,
    goal: np.ndarray,
    circles: np.ndarray,
    bounds: tuple[float, float, float, float],
    inflate: float,
) -> None:
    assert waypoints.ndim == 2 and waypoints.shape[1] == 2 and waypoints.shape[0] >= 2
    np.testing.assert_array_equal(waypoints[0], start)
    np.testing.assert_array_equal(waypoints[-1], goal)
    seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    assert length == pytest.approx(float(seg.sum()), rel=1e-12)
    if len(circles):
        assert min_clearance(waypoints, circles, inflate) >= 1.0 - 1e-8
    xmin, xmax, ymin, ymax = bounds
    assert np.all(waypoints[:, 0] >= xmin + inflate - 1e-12)
    assert np.all(waypoints[:, 0] <= xmax - inflate + 1e-12)
    assert np.all(waypoints[:, 1] >= ymin + inflate - 1e-12)
    assert np.all(waypoints[:, 1] <= ymax - inflate + 1e-12)
    assert np.all(segment_clear(waypoints[:-1], waypoints[1:], circles, inflate=inflate))


# --------------------------------------------------------------------------------------
# hand-checked cases
# --------------------------------------------------------------------------------------
def test_no_obstacles_is_straight_line_exactly() -> None:
    start, goal = np.array([-3.0, 1.0]), np.array([4.0, -2.0])
    length, wp = shortest_path(start, goal, np.zeros((0, 3)), BOX)
    assert length == np.hypot(7.0, 3.0)
    np.testing.assert_array_equal(wp, np.stack([start, goal]))
    assert shortest_path_length(start, goal, [], BOX) == np.hypot(7.0, 3.0)


def test_start_equals_goal() -> None:
    p = np.array([1.0, 2.0])
    length, wp = shortest_path(p, p, [[5.0, 5.0, 1.0]], BOX)
    assert length == 0.0
    np.testing.assert_array_equal(wp, np.stack([p, p]))


@pytest.mark.parametrize("sides", [8, 16, 32, 64])
@pytest.mark.parametrize(("a", "r", "inflate"), [(4.0, 1.0, 0.0), (3.0, 2.0, 0.5), (5.0, 0.3, 0.2)])
def test_single_disc_on_the_line(sides: int, a: float, r: float, inflate: float) -> None:
    circles = np.array([[0.0, 0.0, r]])
    start, goal = np.array([-a, 0.0]), np.array([a, 0.0])
    length, wp = shortest_path(start, goal, circles, BOX, inflate=inflate, sides=sides)
    exact = exact_around_disc(a, r + inflate)
    assert length >= exact * (1.0 - 1e-9)
    assert length <= exact / np.cos(np.pi / sides)
    assert_valid_path(length, wp, start, goal, circles, BOX, inflate)


@pytest.mark.parametrize("rotation", [0.0, 0.1, 0.7, 2.0])
def test_single_disc_rotated_and_shifted(rotation: float) -> None:
    """The bound does not depend on how the polygon's vertices line up with the path."""
    a, r, sides = 4.0, 1.5, 12
    centre = np.array([1.0, -2.0])
    d = np.array([np.cos(rotation), np.sin(rotation)])
    start, goal = centre - a * d, centre + a * d
    circles = np.array([[*centre, r]])
    length, wp = shortest_path(start, goal, circles, BOX, sides=sides)
    exact = exact_around_disc(a, r)
    assert exact * (1.0 - 1e-9) <= length <= exact / np.cos(np.pi / sides)
    assert_valid_path(length, wp, start, goal, circles, BOX, 0.0)


def test_endpoints_touching_the_disc() -> None:
    """Endpoints on the inflated boundary (inside the polygon overhang) still get the bound."""
    r, sides = 1.0, 8
    circles = np.array([[0.0, 0.0, r]])
    for phi in np.linspace(0.0, 2.0 * np.pi, 13)[:-1]:
        start = r * np.array([np.cos(phi), np.sin(phi)])
        goal = -start
        length, wp = shortest_path(start, goal, circles, BOX, sides=sides)
        exact = np.pi * r
        assert exact * (1.0 - 1e-9) <= length <= exact / np.cos(np.pi / sides)
        assert_valid_path(length, wp, start, goal, circles, BOX, 0.0)


def test_obstacle_off_the_line_does_not_block() -> None:
    circles = np.array([[0.0, 2.0, 1.0], [3.0, -3.0, 1.5]])
    start, goal = np.array([-5.0, 0.0]), np.array([5.0, 0.0])
    length, wp = shortest_path(start, goal, circles, BOX, inflate=0.5)
    assert length == 10.0
    np.testing.assert_array_equal(wp, np.stack([start, goal]))


def test_tangent_obstacle_does_not_block() -> None:
    """A disc exactly touching the segment leaves it feasible (open interiors)."""
    circles = np.array([[0.0, 1.0, 0.75]])
    length, wp = shortest_path([-5.0, 0.0], [5.0, 0.0], circles, BOX, inflate=0.25)
    assert length == 10.0
    assert wp.shape == (2, 2)


def test_wall_of_circles_is_unreachable() -> None:
    ys = np.linspace(-10.0, 10.0, 11)
    circles = np.column_stack([np.zeros_like(ys), ys, np.full_like(ys, 1.2)])
    length, wp = shortest_path([-5.0, 0.0], [5.0, 0.0], circles, BOX, inflate=0.1)
    assert length == np.inf
    assert wp.shape == (0, 2)
    assert shortest_path_length([-5.0, 0.0], [5.0, 0.0], circles, BOX, inflate=0.1) == np.inf


def test_gap_closed_by_inflation() -> None:
    """Two discs leave a gap of width 1 near the middle; the wall gaps are closed.

    With inflate < 0.5 the path goes through the gap; with inflate > 0.5 it is closed and
    the goal is unreachable.
    """
    box = (-5.0, 5.0, -5.0, 5.0)
    circles = np.array([[0.0, 3.0, 2.5], [0.0, -3.0, 2.5]])  # gap y in (-0.5, 0.5)
    open_len = shortest_path_length([-4.0, 0.0], [4.0, 0.0], circles, box, inflate=0.3)
    assert open_len == 8.0  # the straight line fits through the gap
    length, wp = shortest_path([-4.0, 2.0], [4.0, 2.0], circles, box, inflate=0.3)
    assert np.isfinite(length) and length > 8.0
    assert_valid_path(length, wp, np.array([-4.0, 2.0]), np.array([4.0, 2.0]), circles, box, 0.3)
    closed = shortest_path_length([-4.0, 0.0], [4.0, 0.0], circles, box, inflate=0.6)
    assert closed == np.inf


def test_random_scenes_paths_are_feasible() -> None:
    rng = np.random.default_rng(1234)
    box = (-6.0, 6.0, -6.0, 6.0)
    checked = 0
    for _ in range(12):
        m = int(rng.integers(3, 15))
        circles = np.column_stack([rng.uniform(-5, 5, (m, 2)), rng.uniform(0.3, 1.2, m)])
        inflate = float(rng.choice([0.0, 0.2]))
        points = []
        while len(points) < 2:
            p = rng.uniform(-5.7, 5.7, 2)
            if np.all(np.linalg.norm(p - circles[:, :2], axis=1) > circles[:, 2] + inflate):
                points.append(p)
        start, goal = points
        length, wp = shortest_path(start, goal, circles, box, inflate=inflate, sides=16)
        if np.isfinite(length):
            assert length >= np.linalg.norm(goal - start) - 1e-12
            assert_valid_path(length, wp, start, goal, circles, box, inflate)
            checked += 1
        else:
            assert wp.shape == (0, 2)
    assert checked >= 6


def test_more_sides_never_much_worse() -> None:
    """Refining the polygons converges towards the exact length from above."""
    circles = np.array([[0.0, 0.0, 1.0], [2.5, 1.0, 0.8], [-2.0, -1.5, 0.7]])
    start, goal = np.array([-5.0, 0.5]), np.array([5.0, 0.2])
    lengths = [shortest_path_length(start, goal, circles, BOX, sides=s) for s in (8, 32, 128)]
    assert lengths[2] <= lengths[1] <= lengths[0]
    # every approximation is >= the exact length >= L_128 cos(pi/128)
    assert min(lengths) >= lengths[2] * np.cos(np.pi / 128)


def test_zero_radius_circle_is_ignored() -> None:
    length = shortest_path_length([-1.0, 0.0], [1.0, 0.0], [[0.0, 0.0, 0.0]], BOX)
    assert length == 2.0


# --------------------------------------------------------------------------------------
# segment_clear
# --------------------------------------------------------------------------------------
def test_segment_clear_vectorised() -> None:
    circles = np.array([[0.0, 0.0, 1.0]])
    p = np.array([[-2.0, 0.0], [-2.0, 1.0], [-2.0, 1.5], [2.0, 0.0], [-2.0, 0.5]])
    q = np.array([[2.0, 0.0], [2.0, 1.0], [2.0, 1.5], [3.0, 0.0], [-1.2, 0.5]])
    np.testing.assert_array_equal(segment_clear(p, q, circles), [False, True, True, True, True])
    np.testing.assert_array_equal(
        segment_clear(p, q, circles, inflate=0.5), [False, False, True, True, False]
    )
    assert segment_clear(p, q, np.zeros((0, 3))).all()
    assert segment_clear(p[0], q[0], circles).shape == ()
    # broadcasting: one start against many ends
    assert segment_clear(p[0], q, circles).shape == (5,)


# --------------------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------------------
def test_start_inside_obstacle_raises() -> None:
    circles = np.array([[5.0, 5.0, 1.0], [0.0, 0.0, 1.0], [9.0, 9.0, 0.5], [3.0, 0.0, 1.0]])
    with pytest.raises(ValueError, match=r"start .* inside inflated obstacle 3"):
        shortest_path([3.5, 0.0], [-5.0, 0.0], circles, BOX)
    with pytest.raises(ValueError, match=r"goal .* inside inflated obstacle 1"):
        shortest_path([-5.0, 0.0], [0.0, 1.2], circles, BOX, inflate=0.5)


def test_endpoint_outside_shrunk_rectangle_raises() -> None:
    with pytest.raises(ValueError, match=r"start .* outside the rectangle"):
        shortest_path([9.8, 0.0], [0.0, 0.0], [], BOX, inflate=0.5)
    with pytest.raises(ValueError, match=r"goal .* outside the rectangle"):
        shortest_path([0.0, 0.0], [0.0, -11.0], [], BOX)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"start": [0.0, 0.0, 0.0]}, r"start must have shape \(2,\)"),
        ({"goal": [np.nan, 0.0]}, r"goal must be finite"),
        ({"circles": [[0.0, 0.0]]}, r"circles must have shape \(m, 3\)"),
        ({"circles": [[5.0, 5.0, 1.0], [0.0, 5.0, -1.0]]}, r"circles\[1\] has negative radius"),
        ({"circles": [[np.inf, 5.0, 1.0]]}, r"circles\[0\] must be finite"),
        ({"bounds": (0.0, 1.0, 2.0)}, r"bounds must have shape \(4,\)"),
        ({"bounds": (1.0, -1.0, -1.0, 1.0)}, r"xmin < xmax"),
        ({"bounds": (-1.0, 1.0, 1.0, 1.0)}, r"ymin < ymax"),
        ({"inflate": -0.1}, r"inflate must be a finite number >= 0"),
        ({"inflate": 5.0, "bounds": (-2.0, 2.0, -2.0, 2.0)}, r"inflate=5.0 is too large"),
        ({"sides": 2}, r"sides must be an integer >= 3"),
        ({"sides": 8.0}, r"sides must be an integer >= 3"),
    ],
)
def test_validation_errors(kwargs: dict[str, object], match: str) -> None:
    args: dict[str, object] = {
        "start": [0.0, 0.0],
        "goal": [1.0, 1.0],
        "circles": [[5.0, 5.0, 1.0]],
        "bounds": BOX,
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        shortest_path(**args)  # type: ignore[arg-type]


def test_segment_clear_validation() -> None:
    with pytest.raises(ValueError, match=r"p must have shape \(\.\.\., 2\)"):
        segment_clear([0.0, 0.0, 0.0], [1.0, 1.0], [])
    with pytest.raises(ValueError, match=r"must broadcast"):
        segment_clear(np.zeros((3, 2)), np.zeros((4, 2)), [])
    with pytest.raises(ValueError, match=r"negative radius"):
        segment_clear([0.0, 0.0], [1.0, 1.0], [[0.0, 0.0, -1.0]])
