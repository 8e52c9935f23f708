"""Barrier functions ``h`` (safe iff ``h >= 0``), the CLF ``l`` and the rewards of CAC.

Sign convention (DESIGN.md §1): the safe set is ``C = {s : h(s) >= 0}`` everywhere.

Navigation (:class:`NavBarrier`): for obstacle ``i`` with centre ``c_i`` and radius ``r_i``
and a robot disc of radius ``rho`` with safety margin ``mu``,

    h_i(p) = ||p - c_i|| - (r_i + rho + mu),

and for the four walls of ``[xmin, xmax] x [ymin, ymax]``, ``h = x - xmin - rho - mu`` and
so on. ``h(s) = min_i h_i(s)``; the physical clearance is ``h + mu``, a collision is
clearance < 0.

CartPole (:class:`LinearBarrier`): ``h_i(x) = A_i x + b_i`` (cart position and pole angle
inside their bounds).

Rewards (vectorised):

- safety, Eq. (1): ``r1 = exp(min(h(s') + (alpha0 - 1) h(s), 0))`` in ``(0, 1]``;
- task, Eq. (2): ``r2 = -max(l(s') + (beta0 - 1) l(s), 0)`` ``<= 0``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import casadi as ca
import numpy as np

__all__ = [
    "Barrier",
    "DistanceCLF",
    "LinearBarrier",
    "NavBarrier",
    "cbf_condition_holds",
    "check_decay",
    "nav_clearance",
    "safety_reward",
    "task_reward",
]

_BELOW_ONE = np.nextafter(1.0, 0.0)
_TINY = np.finfo(float).tiny


def check_decay(value: float, name: str) -> float:
    """Validate a decay rate in the open interval (0, 1)."""
    if not (0.0 < float(value) < 1.0):
        raise ValueError(f"{name} must lie in the open interval (0, 1), got {value}")
    return float(value)


def cbf_condition_holds(h_next, h, alpha0: float) -> np.ndarray:
    """Discrete-time CBF condition ``h(s') >= (1 - alpha0) h(s)``."""
    return np.asarray(h_next) + (alpha0 - 1.0) * np.asarray(h) >= 0.0


def safety_reward(h_next, h, alpha0: float) -> np.ndarray:
    """Eq. (1): ``exp(min(h(s') + (alpha0 - 1) h(s), 0))``.

    ``r1 == 1`` exactly when the CBF condition holds: a violation too small to change
    ``exp`` in floating point is mapped to the largest double below one, and underflow
    to the smallest positive double, so ``r1`` stays in ``(0, 1]``.
    """
    d = np.asarray(h_next, dtype=float) + (alpha0 - 1.0) * np.asarray(h, dtype=float)
    with np.errstate(under="ignore"):
        r = np.exp(np.minimum(d, 0.0))
    r = np.where(d >= 0.0, 1.0, np.clip(r, _TINY, _BELOW_ONE))
    return r if r.ndim else float(r)


def task_reward(l_next, l, beta0: float) -> np.ndarray:
    """Eq. (2): ``-max(l(s') + (beta0 - 1) l(s), 0)``."""
    d = np.asarray(l_next, dtype=float) + (beta0 - 1.0) * np.asarray(l, dtype=float)
    r = -np.maximum(d, 0.0)
    return r if r.ndim else float(r)


def _safe_norm(d: np.ndarray) -> np.ndarray:
    return np.sqrt(np.sum(d * d, axis=-1))


def nav_clearance(p, circles, bounds, robot_radius: float, mask=None) -> np.ndarray:
    """Physical clearance of a robot disc at ``p`` to every obstacle and the four walls.

    Args:
        p: positions ``(..., 2)``.
        circles: ``(m, 3)`` or ``(..., m, 3)`` rows ``[cx, cy, r]``.
        bounds: ``(4,)`` or ``(..., 4)`` ``(xmin, xmax, ymin, ymax)``.
        robot_radius: disc radius.
        mask: optional ``(..., m)`` booleans; masked-out circles read ``+inf``.

    Returns:
        ``(..., m + 4)``: obstacles first, then walls ``xmin, xmax, ymin, ymax``.
    """
    p = np.asarray(p, dtype=float)
    circles = np.asarray(circles, dtype=float)
    bounds = np.asarray(bounds, dtype=float)
    d = _safe_norm(p[..., None, :] - circles[..., :2]) - circles[..., 2] - robot_radius
    if mask is not None:
        d = np.where(mask, d, np.inf)
    walls = np.stack(
        [p[..., 0] - bounds[..., 0], bounds[..., 1] - p[..., 0],
         p[..., 1] - bounds[..., 2], bounds[..., 3] - p[..., 1]], axis=-1
    ) - robot_radius
    return np.concatenate([d, walls], axis=-1)


class Barrier(ABC):
    """A family of barriers ``h_i(x)``, safe iff every ``h_i >= 0``."""

    names: tuple[str, ...]

    @property
    def n_constraints(self) -> int:
        return len(self.names)

    @abstractmethod
    def h_all(self, x) -> np.ndarray:
        """All barrier values, ``(..., k)``."""

    @abstractmethod
    def grad_all(self, x) -> np.ndarray:
        """Gradients with respect to the full state, ``(..., k, n)``."""

    @abstractmethod
    def h_all_sym(self, x):
        """CasADi column of all barrier values for a symbolic state."""

    def h(self, x) -> np.ndarray:
        """``min_i h_i(x)``, ``(...)``."""
        return np.min(self.h_all(x), axis=-1)


class NavBarrier(Barrier):
    """Obstacle and wall barriers on the robot's position (see the module docstring).

    The geometry is public so that controllers can build their own constraints on it
    (e.g. on a look-ahead point): ``centers (m, 2)``, ``radii (m,)`` already inflated by
    ``robot_radius + safety_margin``, and ``halfspaces (4, 3)`` rows ``[a_x, a_y, b]`` with
    wall barrier ``a . p + b``.
    """

    def __init__(self, obstacles, bounds, robot_radius: float, safety_margin: float,
                 state_dim: int, position_index: tuple[int, int] = (0, 1)) -> None:
        obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 3)
        self.obstacles = obstacles
        self.bounds = tuple(float(b) for b in bounds)
        self.robot_radius = float(robot_radius)
        self.safety_margin = float(safety_margin)
        self.inflation = self.robot_radius + self.safety_margin
        self.centers = obstacles[:, :2].copy()
        self.radii = obstacles[:, 2] + self.inflation
        xmin, xmax, ymin, ymax = self.bounds
        k = self.inflation
        self.halfspaces = np.array(
            [[1.0, 0.0, -(xmin + k)], [-1.0, 0.0, xmax - k],
             [0.0, 1.0, -(ymin + k)], [0.0, -1.0, ymax - k]]
        )
        self.state_dim = int(state_dim)
        self.position_index = tuple(position_index)
        self.names = tuple(f"obstacle_{i}" for i in range(len(obstacles))) + (
            "wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax")
        for arr in (self.centers, self.radii, self.halfspaces):
            arr.flags.writeable = False

    def h_points(self, p, extra: float = 0.0) -> np.ndarray:
        """Barrier values at arbitrary positions ``(..., 2)`` with radii grown by ``extra``."""
        p = np.asarray(p, dtype=float)
        d = _safe_norm(p[..., None, :] - self.centers) - (self.radii + extra)
        w = p @ self.halfspaces[:, :2].T + self.halfspaces[:, 2] - extra
        return np.concatenate([d, w], axis=-1)

    def grad_points(self, p) -> np.ndarray:
        """Gradients of :meth:`h_points` with respect to the position, ``(..., k, 2)``."""
        p = np.asarray(p, dtype=float)
        diff = p[..., None, :] - self.centers
        n = _safe_norm(diff)[..., None]
        unit = np.divide(diff, n, out=np.zeros_like(diff), where=n > 0)
        walls = np.broadcast_to(self.halfspaces[:, :2], p.shape[:-1] + (4, 2))
        return np.concatenate([unit, walls], axis=-2)

    def h_all(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return self.h_points(x[..., list(self.position_index)])

    def grad_all(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        gp = self.grad_points(x[..., list(self.position_index)])
        out = np.zeros(gp.shape[:-1] + (self.state_dim,))
        out[..., list(self.position_index)] = gp
        return out

    def clearance(self, x) -> np.ndarray:
        """Physical clearance ``min_i h_i + safety_margin`` (negative = collision)."""
        return self.h(x) + self.safety_margin

    def h_all_sym(self, x):
        px, py = x[self.position_index[0]], x[self.position_index[1]]
        rows = [ca.sqrt((px - c[0]) ** 2 + (py - c[1]) ** 2) - r
                for c, r in zip(self.centers, self.radii, strict=True)]
        rows += [a[0] * px + a[1] * py + a[2] for a in self.halfspaces]
        return ca.vertcat(*rows)


class LinearBarrier(Barrier):
    """``h_i(x) = A_i x + b_i`` (box constraints on state components, e.g. CartPole)."""

    def __init__(self, A, b, names: tuple[str, ...]) -> None:
        A = np.asarray(A, dtype=float)
        b = np.asarray(b, dtype=float)
        if A.ndim != 2 or b.shape != (A.shape[0],) or len(names) != A.shape[0]:
            raise ValueError(
                f"LinearBarrier needs A (k, n), b (k,) and k names; got {A.shape}, {b.shape}, "
                f"{len(names)} names"
            )
        self.A, self.b, self.names = A, b, tuple(names)
        self.A.flags.writeable = False
        self.b.flags.writeable = False

    @classmethod
    def box(cls, state_dim: int, bounds: dict[int, tuple[float, float]],
            state_names: tuple[str, ...]) -> LinearBarrier:
        """Barriers ``hi - x_j >= 0`` and ``x_j - lo >= 0`` for each ``j: (lo, hi)``."""
        A, b, names = [], [], []
        for j, (lo, hi) in bounds.items():
            if not lo < hi:
                raise ValueError(f"bound on {state_names[j]} needs lo < hi, got ({lo}, {hi})")
            e = np.zeros(state_dim)
            e[j] = 1.0
            A += [-e, e]
            b += [hi, -lo]
            names += [f"{state_names[j]}_max", f"{state_names[j]}_min"]
        return cls(np.array(A), np.array(b), tuple(names))

    def h_all(self, x) -> np.ndarray:
        return np.asarray(x, dtype=float) @ self.A.T + self.b

    def grad_all(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        return np.broadcast_to(self.A, x.shape[:-1] + self.A.shape).copy()

    def h_all_sym(self, x):
        return ca.mtimes(ca.DM(self.A), x) + ca.DM(self.b)


class DistanceCLF:
    """Control Lyapunov function ``l(x) = ||x[index] - target||`` (distance to the goal)."""

    def __init__(self, target, index: tuple[int, ...]) -> None:
        self.target = np.atleast_1d(np.asarray(target, dtype=float)).copy()
        self.index = tuple(index)
        if self.target.shape != (len(self.index),):
            raise ValueError(f"target has shape {self.target.shape}, index {self.index}")
        self.target.flags.writeable = False

    def l(self, x) -> np.ndarray:  # noqa: E743 - the paper's name
        d = np.asarray(x, dtype=float)[..., list(self.index)] - self.target
        return _safe_norm(d)

    def grad(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        d = x[..., list(self.index)] - self.target
        n = _safe_norm(d)[..., None]
        out = np.zeros(x.shape)
        out[..., list(self.index)] = np.divide(d, n, out=np.zeros_like(d), where=n > 0)
        return out

    def l_sym(self, x):
        return ca.sqrt(sum((x[i] - t) ** 2 for i, t in zip(self.index, self.target, strict=True)))
