"""Control-affine dynamics models with numpy and CasADi twins from one source.

Every model is ``xdot = f(x) + g(x) u`` (continuous time), stepped by the simulator with
classic fourth-order Runge–Kutta over ``dt`` (``substeps`` equal sub-intervals, zero-order
hold on ``u``). The right-hand sides are written once, against a tiny math namespace
(``_NP`` or ``_CA``), so the numpy version (batched over any leading axes) and the
CasADi-symbolic version used by MPC are the same expressions; tests assert that they
agree to 1e-9.

Models are immutable. Parameters that change per episode (the AUV's ocean current) live
in the model's parameters; an environment publishes the model of the current episode as
``env.unwrapped.model``. ``with_params(...)`` returns a copy with changed parameters, which
is how a controller is given a mismatched nominal model.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np

__all__ = ["AUV3DOF", "AUVParams", "CartPole", "CartPoleParams", "ControlAffineModel",
           "DoubleIntegrator", "Unicycle"]

_NP = SimpleNamespace(sin=np.sin, cos=np.cos, abs=np.abs)
_CA = SimpleNamespace(sin=ca.sin, cos=ca.cos, abs=ca.fabs)


def _rk4(rhs, x, u, dt: float, substeps: int):
    """Classic RK4 with zero-order hold; works on numpy arrays and CasADi expressions."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = rhs(x, u)
        k2 = rhs(x + 0.5 * h * k1, u)
        k3 = rhs(x + 0.5 * h * k2, u)
        k4 = rhs(x + h * k3, u)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


class ControlAffineModel(ABC):
    """``xdot = f(x) + g(x) u`` with box input bounds ``u_low <= u <= u_high``.

    Subclasses implement ``_f(xs, m)`` and ``_g(xs, m)`` on the list of state components
    ``xs`` with math namespace ``m``; everything else is derived here.
    """

    state_names: tuple[str, ...]
    control_names: tuple[str, ...]
    position_index: tuple[int, ...] = (0, 1)
    """State components that are the robot's position (barriers and CLFs act on them)."""

    def __init__(self, u_low, u_high, dt: float, substeps: int = 1) -> None:
        u_low = np.asarray(u_low, dtype=float)
        u_high = np.asarray(u_high, dtype=float)
        if u_low.shape != (self.control_dim,) or u_high.shape != (self.control_dim,):
            raise ValueError(
                f"u_low and u_high must have shape ({self.control_dim},), "
                f"got {u_low.shape} and {u_high.shape}"
            )
        if not np.all(u_low < u_high):
            raise ValueError(f"need u_low < u_high componentwise, got {u_low} and {u_high}")
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        if int(substeps) != substeps or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps}")
        self.u_low, self.u_high = u_low, u_high
        self.u_low.flags.writeable = False
        self.u_high.flags.writeable = False
        self.dt = float(dt)
        self.substeps = int(substeps)

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def control_dim(self) -> int:
        return len(self.control_names)

    @abstractmethod
    def _f(self, xs: list, m: SimpleNamespace) -> list: ...

    @abstractmethod
    def _g(self, xs: list, m: SimpleNamespace) -> list[list]: ...

    # --- numpy, batched over leading axes -------------------------------------------
    def _check_state(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape[-1:] != (self.state_dim,):
            raise ValueError(
                f"{type(self).__name__} state must have last dimension {self.state_dim} "
                f"({', '.join(self.state_names)}), got shape {x.shape}"
            )
        return x

    def f(self, x) -> np.ndarray:
        """Drift ``f(x)``, shape ``(..., n)``."""
        x = self._check_state(x)
        xs = [x[..., i] for i in range(self.state_dim)]
        return np.stack(np.broadcast_arrays(*self._f(xs, _NP)), axis=-1)

    def g(self, x) -> np.ndarray:
        """Input matrix ``g(x)``, shape ``(..., n, m)``."""
        x = self._check_state(x)
        xs = [x[..., i] for i in range(self.state_dim)]
        rows = [np.stack(np.broadcast_arrays(*row, x[..., 0]), axis=-1)[..., :-1]
                for row in self._g(xs, _NP)]
        return np.stack(rows, axis=-2)

    def xdot(self, x, u) -> np.ndarray:
        """``f(x) + g(x) u``, batched (evaluated componentwise, without forming ``g``)."""
        x = self._check_state(x)
        return self._xdot(x, np.asarray(u, dtype=float))

    def _xdot(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        xs = [x[..., i] for i in range(self.state_dim)]
        us = [u[..., j] for j in range(self.control_dim)]
        out = np.empty(np.broadcast_shapes(x.shape[:-1], u.shape[:-1]) + (self.state_dim,))
        for i, (fi, gi) in enumerate(zip(self._f(xs, _NP), self._g(xs, _NP), strict=True)):
            acc = fi
            for gij, uj in zip(gi, us, strict=True):
                acc = acc + gij * uj
            out[..., i] = acc
        return out

    def step(self, x, u) -> np.ndarray:
        """State after ``dt`` under constant ``u`` (RK4, ``substeps`` sub-intervals)."""
        x = self._check_state(x)
        u = np.asarray(u, dtype=float)
        return _rk4(self._xdot, x, u, self.dt, self.substeps)

    def clip_control(self, u) -> np.ndarray:
        return np.clip(u, self.u_low, self.u_high)

    # --- CasADi twins ----------------------------------------------------------------
    def f_sym(self, x):
        """Symbolic ``f(x)`` (column vector) for a CasADi ``SX``/``MX`` state."""
        xs = [x[i] for i in range(self.state_dim)]
        return ca.vertcat(*self._f(xs, _CA))

    def g_sym(self, x):
        """Symbolic ``g(x)`` (n x m) for a CasADi state."""
        xs = [x[i] for i in range(self.state_dim)]
        return ca.vertcat(*[ca.horzcat(*row) for row in self._g(xs, _CA)])

    def xdot_sym(self, x, u):
        return self.f_sym(x) + ca.mtimes(self.g_sym(x), u)

    def step_sym(self, x, u):
        """Symbolic discrete step, the same RK4 as :meth:`step`."""
        return _rk4(self.xdot_sym, x, u, self.dt, self.substeps)

    def step_function(self) -> ca.Function:
        """A CasADi ``Function('F', [x, u], [x_next])`` of the discrete step."""
        x = ca.SX.sym("x", self.state_dim)
        u = ca.SX.sym("u", self.control_dim)
        return ca.Function("F", [x, u], [self.step_sym(x, u)], ["x", "u"], ["x_next"])

    # --- parameters ------------------------------------------------------------------
    def position(self, x) -> np.ndarray:
        return np.asarray(x, dtype=float)[..., list(self.position_index)]

    def with_params(self, **changes: Any) -> ControlAffineModel:
        """A copy of this model with some parameters changed (e.g. a mismatched model)."""
        raise TypeError(f"{type(self).__name__} has no parameters to change")


class Unicycle(ControlAffineModel):
    """Kinematic unicycle: state ``(x, y, heading)``, control ``(speed v, yaw rate w)``.

    ``xdot = v cos(theta), ydot = v sin(theta), thetadot = w``; ``f = 0``.
    """

    state_names = ("x", "y", "heading")
    control_names = ("v", "omega")

    def __init__(self, v_range=(-0.25, 1.0), omega_max: float = 2.0, dt: float = 0.1,
                 substeps: int = 1) -> None:
        super().__init__((v_range[0], -omega_max), (v_range[1], omega_max), dt, substeps)

    def _f(self, xs, m):
        zero = 0.0 * xs[0]
        return [zero, zero, zero]

    def _g(self, xs, m):
        th = xs[2]
        return [[m.cos(th), 0.0 * th], [m.sin(th), 0.0 * th], [0.0 * th, 1.0 + 0.0 * th]]


@dataclass(frozen=True)
class AUVParams:
    """Planar 3-DOF AUV parameters (Fossen's manoeuvring model, diagonal inertia).

    Scale and coefficients follow a REMUS-100-class torpedo vehicle (mass ~31 kg,
    length ~1.6 m; added-mass values after Prestero, 2001), with damping and actuator
    limits chosen so that the top surge speed is ~1.55 m/s and the top yaw rate ~0.5 rad/s.
    They are illustrative, not an identified vehicle.
    """

    mass: float = 30.5
    """Rigid-body mass, kg."""
    inertia_z: float = 3.45
    """Yaw moment of inertia, kg m^2."""
    added_mass_u: float = 0.93
    """Surge added mass -X_udot, kg."""
    added_mass_v: float = 35.5
    """Sway added mass -Y_vdot, kg."""
    added_mass_r: float = 4.88
    """Yaw added inertia -N_rdot, kg m^2."""
    damping_u: float = 2.0
    """Linear surge damping -X_u, kg/s."""
    damping_v: float = 20.0
    """Linear sway damping -Y_v, kg/s."""
    damping_r: float = 5.0
    """Linear yaw damping -N_r, kg m^2/s."""
    quad_damping_u: float = 1.62
    """Quadratic surge damping -X_{u|u|}, kg/m."""
    quad_damping_v: float = 131.0
    """Quadratic sway damping -Y_{v|v|}, kg/m."""
    quad_damping_r: float = 9.4
    """Quadratic yaw damping -N_{r|r|}, kg m^2."""
    current: tuple[float, float] = (0.0, 0.0)
    """Irrotational ocean current in the world frame, m/s (a disturbance)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name == "current":
                continue
            value = getattr(self, f.name)
            positive = f.name in ("mass", "inertia_z")
            if not (value > 0 if positive else value >= 0):
                raise ValueError(f"{f.name} must be {'> 0' if positive else '>= 0'}, got {value}")
        if np.shape(self.current)[-1:] != (2,):
            raise ValueError(f"current must be (cx, cy) in m/s, got {self.current}")


class AUV3DOF(ControlAffineModel):
    """Underactuated planar AUV: state ``(x, y, psi, u, v, r)``, control ``(tau_u, tau_r)``.

    ``(u, v, r)`` are surge, sway and yaw rate *relative to the water*. With an irrotational
    constant current ``V_c`` the manoeuvring equations reduce to (Fossen 2011, §10.3)::

        xdot   = u cos psi - v sin psi + V_cx
        ydot   = u sin psi + v cos psi + V_cy
        psidot = r
        m11 udot = m22 v r - (d_u + d_uu |u|) u + tau_u
        m22 vdot = -m11 u r - (d_v + d_vv |v|) v
        m33 rdot = (m11 - m22) u v - (d_r + d_rr |r|) r + tau_r

    with ``m11 = m - X_udot`` etc. Sway is unactuated. The position barrier therefore has
    relative degree 2 in the forces (controllers handle this; see ``controllers``).

    The input box is symmetric by default (surge force in ``[-7, 7]`` N, yaw moment in
    ``[-5, 5]`` N m), so that an environment's zero normalised action is zero thrust. (An
    earlier asymmetric ``[-10, 7]`` N range mapped the zero action to -1.5 N: a learned
    policy that "does little" then drifted backwards, blind behind its forward sonar.)
    """

    state_names = ("x", "y", "psi", "u", "v", "r")
    control_names = ("tau_u", "tau_r")

    def __init__(self, params: AUVParams | None = None, tau_u_range=(-7.0, 7.0),
                 tau_r_max: float = 5.0, dt: float = 0.1, substeps: int = 1) -> None:
        super().__init__((tau_u_range[0], -tau_r_max), (tau_u_range[1], tau_r_max), dt, substeps)
        self.params = params if params is not None else AUVParams()
        self._tau_u_range = tuple(tau_u_range)
        self._tau_r_max = float(tau_r_max)
        p = self.params
        self.m11 = p.mass + p.added_mass_u
        self.m22 = p.mass + p.added_mass_v
        self.m33 = p.inertia_z + p.added_mass_r
        self._current = np.asarray(p.current, dtype=float)

    def _f(self, xs, m):
        p = self.params
        _, _, psi, u, v, r = xs
        cx, cy = (self._current[..., 0], self._current[..., 1]) if m is _NP else p.current
        return [
            u * m.cos(psi) - v * m.sin(psi) + cx,
            u * m.sin(psi) + v * m.cos(psi) + cy,
            r,
            (self.m22 * v * r - (p.damping_u + p.quad_damping_u * m.abs(u)) * u) / self.m11,
            (-self.m11 * u * r - (p.damping_v + p.quad_damping_v * m.abs(v)) * v) / self.m22,
            ((self.m11 - self.m22) * u * v - (p.damping_r + p.quad_damping_r * m.abs(r)) * r)
            / self.m33,
        ]

    def _g(self, xs, m):
        z = 0.0 * xs[0]
        return [[z, z], [z, z], [z, z],
                [1.0 / self.m11 + z, z], [z, z], [z, 1.0 / self.m33 + z]]

    def with_params(self, **changes: Any) -> AUV3DOF:
        """Copy with changed :class:`AUVParams` fields (e.g. ``current=(0, 0)``)."""
        return AUV3DOF(dataclasses.replace(self.params, **changes), self._tau_u_range,
                       self._tau_r_max, self.dt, self.substeps)


@dataclass(frozen=True)
class CartPoleParams:
    """Cart-pole constants of the classic benchmark (Barto, Sutton & Anderson 1983)."""

    gravity: float = 9.8
    """m/s^2."""
    cart_mass: float = 1.0
    """kg."""
    pole_mass: float = 0.1
    """kg."""
    half_length: float = 0.5
    """Half the pole length, m."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if not getattr(self, f.name) > 0:
                raise ValueError(f"{f.name} must be > 0, got {getattr(self, f.name)}")


class CartPole(ControlAffineModel):
    """Cart-pole with a continuous force: state ``(x, xdot, theta, thetadot)``, control ``F``.

    The classic equations (theta = 0 upright) are affine in ``F``::

        a = m_p l thetadot^2 sin(theta) / M,          M = m_c + m_p
        D = l (4/3 - m_p cos^2(theta) / M)
        thetaddot = (g sin(theta) - cos(theta) a) / D  -  cos(theta) / (M D) * F
        xddot     = a - m_p l cos(theta) thetaddot / M
    """

    state_names = ("x", "xdot", "theta", "thetadot")
    control_names = ("force",)
    position_index = (0,)

    def __init__(self, params: CartPoleParams | None = None, force_max: float = 10.0,
                 dt: float = 0.02, substeps: int = 1) -> None:
        super().__init__((-force_max,), (force_max,), dt, substeps)
        self.params = params if params is not None else CartPoleParams()
        self._force_max = float(force_max)

    def _parts(self, xs, m):
        p = self.params
        total = p.cart_mass + p.pole_mass
        _, _, th, thd = xs
        a = p.pole_mass * p.half_length * thd**2 * m.sin(th) / total
        den = p.half_length * (4.0 / 3.0 - p.pole_mass * m.cos(th) ** 2 / total)
        th_acc0 = (p.gravity * m.sin(th) - m.cos(th) * a) / den
        th_accF = -m.cos(th) / (total * den)
        k = p.pole_mass * p.half_length * m.cos(th) / total
        return a, th_acc0, th_accF, k, total

    def _f(self, xs, m):
        a, th_acc0, _, k, _ = self._parts(xs, m)
        return [xs[1], a - k * th_acc0, xs[3], th_acc0]

    def _g(self, xs, m):
        _, _, th_accF, k, total = self._parts(xs, m)
        z = 0.0 * xs[0]
        return [[z], [1.0 / total - k * th_accF], [z], [th_accF]]

    def with_params(self, **changes: Any) -> CartPole:
        return CartPole(dataclasses.replace(self.params, **changes), self._force_max,
                        self.dt, self.substeps)


class DoubleIntegrator(ControlAffineModel):
    """Planar double integrator: state ``(x, y, vx, vy)``, control ``(ax, ay)``.

    The smallest model with relative degree 2 in its position barrier; used in the
    controllers' examples and tests.
    """

    state_names = ("x", "y", "vx", "vy")
    control_names = ("ax", "ay")

    def __init__(self, u_low=(-1.0, -1.0), u_high=(1.0, 1.0), dt: float = 0.1,
                 substeps: int = 1) -> None:
        super().__init__(u_low, u_high, dt, substeps)

    def _f(self, xs, m):
        z = 0.0 * xs[0]
        return [xs[2], xs[3], z, z]

    def _g(self, xs, m):
        z = 0.0 * xs[0]
        return [[z, z], [z, z], [1.0 + z, z], [z, 1.0 + z]]
