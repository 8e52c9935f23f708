"""``safenav/CartPoleSafe-v0``: the CAC paper's first experiment (continuous CartPole).

The cart must move to ``target`` while the state stays in the safe box
``|x| <= x_max``, ``|theta| <= theta_max``. The barrier is the normalised box
``h = min(1 - x/x_max, 1 + x/x_max, 1 - theta/theta_max, 1 + theta/theta_max)``
(dimensionless, 1 at the centre, 0 on the boundary); leaving the box (``h < 0``) is the
absorbing unsafe end ("collision"). The CLF is ``l = |x - target|``. There is no absorbing
goal: an episode that reaches the time limit within ``goal_tolerance`` of the target, having
stayed safe, is a success.

Observation (clipped to [-1, 1]): ``x / x_max``, ``xdot / 3``, ``theta / theta_max``,
``thetadot / 3``, ``(target - x) / (2 x_max)``. Action: ``[-1, 1]`` scaled to a force of
at most ``force_max`` N. Start: every state component uniform in ``[-0.05, 0.05]``
(``init_noise``), or per component in ``[-w_i, w_i]`` (``init_box``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import gymnasium as gym
import numpy as np

from safenav.barriers import DistanceCLF, LinearBarrier
from safenav.envs.base import BatchSim, EnvConfig, SafeEnv
from safenav.models import CartPole

__all__ = ["CartPoleEnvConfig", "CartPoleSafeEnv", "CartPoleSim"]


@dataclass(frozen=True)
class CartPoleEnvConfig(EnvConfig):
    """CartPole task settings."""

    max_steps: int = 500
    """Time limit in steps (dt = 0.02 s: 10 s)."""
    x_max: float = 2.4
    """Cart-position bound of the safe set, m."""
    theta_max: float = 0.21
    """Pole-angle bound of the safe set, rad (12 degrees)."""
    target: float = 1.0
    """Target cart position, m."""
    goal_tolerance: float = 0.1
    """Success: |x - target| within this at the time limit, m."""
    force_max: float = 10.0
    """Largest force magnitude, N."""
    init_noise: float = 0.05
    """Half-width of the uniform initial-state distribution (every component)."""
    init_box: tuple[float, float, float, float] | None = None
    """Per-component half-widths ``(x, xdot, theta, thetadot)`` of the uniform start; when
    set it replaces ``init_noise`` (e.g. risky starts: the pole already falling)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("x_max", "theta_max", "goal_tolerance", "force_max"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not abs(self.target) < self.x_max:
            raise ValueError(f"target must lie inside (-x_max, x_max), got {self.target}")
        if not 0 <= self.init_noise < min(self.x_max, self.theta_max):
            raise ValueError(f"init_noise must be in [0, min(x_max, theta_max)), got "
                             f"{self.init_noise}")
        if self.init_box is not None:
            box = tuple(float(w) for w in self.init_box)
            if len(box) != 4 or not all(np.isfinite(w) and w >= 0 for w in box):
                raise ValueError(f"init_box must be 4 finite half-widths >= 0 (x, xdot, theta, "
                                 f"thetadot), got {self.init_box}")
            if not (box[0] < self.x_max and box[2] < self.theta_max):
                raise ValueError(f"init_box must start inside the safe set: x half-width < "
                                 f"x_max = {self.x_max} and theta half-width < theta_max = "
                                 f"{self.theta_max}; got {self.init_box}")
            object.__setattr__(self, "init_box", box)


class CartPoleSim(BatchSim):
    goal_absorbing: ClassVar[bool] = False

    def __init__(self, config: CartPoleEnvConfig, n: int) -> None:
        super().__init__(config, n)
        self.model = CartPole(force_max=config.force_max)
        box = LinearBarrier.box(4, {0: (-config.x_max, config.x_max),
                                    2: (-config.theta_max, config.theta_max)},
                                self.model.state_names)
        scale = np.array([config.x_max, config.x_max, config.theta_max, config.theta_max])
        self.barrier = LinearBarrier(box.A / scale[:, None], box.b / scale, box.names)
        self.clf = DistanceCLF([config.target], (0,))
        self.states = np.zeros((n, 4))
        self.h = np.zeros(n)
        self.l = np.zeros(n)
        self.clearance = np.zeros(n)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (5,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), dtype=np.float32)
        self._starts = np.zeros((n, 4))

    def action_to_control(self, a):
        return self.config.force_max * np.clip(a, -1.0, 1.0)

    def control_to_action(self, u):
        return np.clip(u / self.config.force_max, -1.0, 1.0)

    def start_rows(self, rows, rngs) -> None:
        c = self.config
        w = np.full(4, c.init_noise) if c.init_box is None else np.asarray(c.init_box)
        for i, rng in zip(rows, rngs, strict=True):
            self.states[i] = rng.uniform(-w, w, size=4)
            self._starts[i] = self.states[i]
        self._update(rows)

    def _update(self, rows=None) -> None:
        sel = slice(None) if rows is None else rows
        self.h[sel] = self.barrier.h(self.states[sel])
        self.clearance[sel] = self.h[sel]
        self.l[sel] = self.clf.l(self.states[sel])

    def apply(self, actions) -> None:
        self.states = self.model.step(self.states, self.action_to_control(actions))
        self._update()

    def set_state(self, i: int, state: np.ndarray) -> None:
        self.states[i] = state
        self._update(np.array([i]))

    def goal_reached(self) -> np.ndarray:
        return self.l <= self.config.goal_tolerance

    def observe(self, rng, rows=None) -> np.ndarray:
        c = self.config
        st = self.states[slice(None) if rows is None else rows]
        obs = np.stack([st[:, 0] / c.x_max, st[:, 1] / 3.0, st[:, 2] / c.theta_max,
                        st[:, 3] / 3.0, (c.target - st[:, 0]) / (2 * c.x_max)], axis=1)
        return np.clip(obs, -1.0, 1.0).astype(np.float32)

    def episode_model(self, i: int) -> CartPole:
        return self.model

    def episode_barrier(self, i: int) -> LinearBarrier:
        return self.barrier

    def episode_clf(self, i: int) -> DistanceCLF:
        return self.clf

    def episode_scene(self, i: int) -> CartPoleEnvConfig:
        return self.config

    def shortest_path_length(self, i: int) -> float:
        return float(abs(self.config.target - self._starts[i, 0]))

    def render(self, i: int, trace: np.ndarray) -> np.ndarray:
        from safenav.envs.render import Canvas

        c = self.config
        x, _, th, _ = self.states[i]
        cv = Canvas((-c.x_max - 0.5, c.x_max + 0.5, -0.5, 1.5), 400)
        cv.polyline(np.array([[-c.x_max, 0.0], [c.x_max, 0.0]]), np.array([90, 90, 100]))
        cv.disc((c.target, 0.0), 0.05, np.array([40, 170, 70]))
        cv.disc((x, 0.0), 0.12, np.array([30, 110, 200]))
        tip = (x + 2 * self.model.params.half_length * np.sin(th),
               2 * self.model.params.half_length * np.cos(th))
        cv.polyline(np.array([[x, 0.0], tip]), np.array([230, 120, 40]))
        return cv.img


class CartPoleSafeEnv(SafeEnv):
    """``safenav/CartPoleSafe-v0`` (see the module docstring)."""

    sim_class: ClassVar[type[BatchSim]] = CartPoleSim
    default_config: ClassVar[CartPoleEnvConfig] = CartPoleEnvConfig()
