"""Nominal go-to-goal controllers: the ``u_nom`` that the safety filters correct.

One per model type (they are *model* controllers: each reads the model, the CLF target
and the state the environment publishes, never the environment's name):

- :class:`UnicycleGoToGoal` — proportional heading and speed control;
- :class:`AUVGoToGoal` — heading and surge-speed control with damping feed-forward and
  current compensation when the model knows the current;
- :class:`LQRRegulator` — LQR about the equilibrium at the CLF target, from the model's
  own linearisation (used for CartPole).

All return the *normalised* action of the environment and saturate to the input bounds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from safenav.models import AUV3DOF, CartPole, ControlAffineModel, Unicycle

__all__ = ["AUVGoToGoal", "LQRRegulator", "NominalController", "UnicycleGoToGoal",
           "make_nominal", "wrap_angle"]


def wrap_angle(a):
    """Wrap to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


class NominalController:
    """Base: reads the current episode's model and goal from the environment."""

    def __init__(self, env) -> None:
        self.env = env

    @property
    def model(self) -> ControlAffineModel:
        return self.env.unwrapped.model

    @property
    def goal(self) -> np.ndarray:
        return self.env.unwrapped.clf.target

    def reset(self, seed: int | None = None) -> None:
        """Stateless; present for the controller protocol."""

    def control(self, x: np.ndarray) -> np.ndarray:
        """Physical control for state ``x`` (saturated)."""
        raise NotImplementedError

    def act(self, obs, info) -> np.ndarray:
        u = self.control(np.asarray(info["state"], dtype=float))
        return self.env.unwrapped.control_to_action(u).astype(np.float32)


@dataclass(frozen=True)
class UnicycleGains:
    k_v: float = 0.8
    """Speed per metre of goal distance, 1/s."""
    k_w: float = 2.5
    """Yaw rate per radian of heading error, 1/s."""


class UnicycleGoToGoal(NominalController):
    def __init__(self, env, gains: UnicycleGains | None = None) -> None:
        super().__init__(env)
        self.gains = gains or UnicycleGains()

    def control(self, x):
        m = self.model
        d = self.goal - x[:2]
        err = wrap_angle(np.arctan2(d[1], d[0]) - x[2])
        v = self.gains.k_v * np.hypot(*d) * max(np.cos(err), 0.0)
        return m.clip_control(np.array([v, self.gains.k_w * err]))


@dataclass(frozen=True)
class AUVGains:
    cruise_speed: float = 1.2
    """Surge speed far from the goal, m/s."""
    k_d: float = 0.5
    """Desired speed per metre of goal distance near the goal, 1/s."""
    k_u: float = 1.0
    """Surge-speed error gain, 1/s."""
    k_psi: float = 1.5
    """Heading error gain, 1/s^2 (scaled by inertia)."""
    k_r: float = 2.0
    """Yaw-rate damping gain, 1/s."""


class AUVGoToGoal(NominalController):
    def __init__(self, env, gains: AUVGains | None = None) -> None:
        super().__init__(env)
        self.gains = gains or AUVGains()

    def control(self, x):
        m: AUV3DOF = self.model
        p, g = m.params, self.gains
        d = self.goal - x[:2]
        dist = np.hypot(*d)
        speed = min(g.cruise_speed, g.k_d * dist)
        # Desired velocity through the water = desired ground velocity minus the current.
        water = speed * d / max(dist, 1e-9) - np.asarray(p.current, dtype=float)
        err = wrap_angle(np.arctan2(water[1], water[0]) - x[2])
        u_des = np.hypot(*water) * max(np.cos(err), 0.0)
        u, r = x[3], x[5]
        tau_u = (p.damping_u + p.quad_damping_u * abs(u)) * u + m.m11 * g.k_u * (u_des - u)
        tau_r = (p.damping_r + p.quad_damping_r * abs(r)) * r + m.m33 * (g.k_psi * err - g.k_r * r)
        return m.clip_control(np.array([tau_u, tau_r]))


class LQRRegulator(NominalController):
    """LQR about ``x* = target`` (zero velocities) using the model's linearisation."""

    def __init__(self, env, q_diag=(1.0, 1.0, 10.0, 1.0), r_diag=(0.1,)) -> None:
        super().__init__(env)
        self._q, self._r = np.diag(q_diag), np.diag(r_diag)
        self._gain_for: ControlAffineModel | None = None
        self._K = None

    def _equilibrium(self) -> np.ndarray:
        clf = self.env.unwrapped.clf
        xs = np.zeros(self.model.state_dim)
        xs[list(clf.index)] = clf.target
        return xs

    def gain(self) -> np.ndarray:
        m = self.model
        if self._gain_for is not m:
            xs = self._equilibrium()
            eps = 1e-6
            A = np.stack([(m.f(xs + eps * e) - m.f(xs - eps * e)) / (2 * eps)
                          for e in np.eye(m.state_dim)], axis=1)
            B = m.g(xs)
            P = scipy.linalg.solve_continuous_are(A, B, self._q, self._r)
            self._K = np.linalg.solve(self._r, B.T @ P)
            self._gain_for = m
        return self._K

    def control(self, x):
        return self.model.clip_control(-self.gain() @ (x - self._equilibrium()))


def make_nominal(env, **config) -> NominalController:
    """The nominal controller for the model that ``env`` publishes."""
    model = env.unwrapped.model
    for model_type, cls in ((Unicycle, UnicycleGoToGoal), (AUV3DOF, AUVGoToGoal),
                            (CartPole, LQRRegulator)):
        if isinstance(model, model_type):
            return cls(env, **config)
    raise TypeError(f"no nominal controller for model {type(model).__name__}; write one "
                    f"subclassing controllers.nominal.NominalController")
