r"""MPC-CBF: receding-horizon NLP with discrete-time CBF constraints (CasADi, IPOPT).

At every step the controller solves, for the measured state ``x0``,

.. code-block:: text

    min_{u_0..u_{N-1}, x_1..x_{N+M}}
          sum_{k=1}^{N-1} q  ||x_k[I] - target||^2  +  q_N ||x_N[I] - target||^2
        + sum_{k=0}^{N-1} r  ||u_k / s||^2
        + r_d ||(u_0 - u_prev) / s||^2 + sum_{k=1}^{N-1} r_d ||(u_k - u_{k-1}) / s||^2
        + sum_{k=1}^{N}   (x_k - x_ref)' diag(w) (x_k - x_ref)
    s.t.  x_0 = x0                                       (measured state)
          x_{k+1} = F(x_k, u_k') + d,        k = 0..N+M-1  (the model's RK4 step_sym)
          h_j(x_{k+1}) - (1 - gamma) h_j(x_k) >= eps,    k = 0..N+M-1, every row j  (DCBF)
          u_low <= u_k <= u_high,            k = 0..N-1

with ``u_k' = u_min(k, N-1)``: the horizon ``N`` is followed by a tail of ``M``
(``tail_steps``) steps that hold the last input and carry only the DCBF rows: a plan must
stay safe M steps beyond its horizon, which makes it much less likely to end where no
later plan can continue (see :class:`MPCConfig`; it is not a terminal invariant set).
``I`` are the CLF's state indices (the position), ``s`` the half-range of the inputs,
``x_ref`` the state that is ``target`` on ``I`` and zero elsewhere, ``d`` an additive model
offset (zero unless set, see :meth:`MPCCBF.set_model`) and ``eps`` a small margin
(``cbf_margin``) that absorbs the solver's constraint tolerance, so that the DCBF rows hold
*exactly* (not only to 1e-8) at the returned plan.

The barrier rows ``h_j`` come from the barrier object, as NLP *parameters* wherever its
geometry allows, so that a new episode re-parametrises the problem instead of rebuilding it:

- a :class:`~safenav.barriers.NavBarrier` (anything with ``centers``, ``radii``,
  ``halfspaces`` and ``position_index``): the ``K`` obstacles nearest to the robot at the
  current step, ``h_i = ||p - c_i|| - r_i`` with centre and inflated radius as parameters
  (slots padded with far-away dummies when there are fewer), and every wall half-space
  ``a . p + b`` with ``(a, b)`` as parameters;
- a :class:`~safenav.barriers.LinearBarrier` (anything with ``A`` and ``b``): every row
  ``A_j x + b_j`` with ``A`` and ``b`` as parameters;
- any other :class:`~safenav.barriers.Barrier`: its symbolic ``h_all_sym`` rows, fixed in
  the NLP (a different barrier object of this kind rebuilds it).

The NLP is built once with ``casadi.nlpsol`` on SX expressions (multiple shooting by
default; ``shooting="single"`` eliminates the states, measured ~2x slower here) and
re-solved with new parameter values, warm-started from the previous plan shifted by one
step (primal, and IPOPT's multipliers when the obstacle slots are unchanged). With no
previous plan the guess is the rollout of ``guess_policy`` (the environment's nominal
controller in :class:`MPCCBFController`); a failed solve is retried once from the braking
rollout.

Guarantees and limits:

- With the exact model and a successful solve, the applied control satisfies
  ``h_j(x_1) >= (1 - gamma) h_j(x_0)`` for every constrained row, so ``h`` decays at most
  geometrically and ``h(x_0) >= 0`` keeps ``h >= 0`` at every later step. Before a control
  is returned as ``"solved"`` its successor is re-simulated and checked against *every*
  barrier row (not only the ``K`` obstacles in the NLP).
- The guarantee is for the discrete model at the sampling instants (what the environment
  checks); between samples the continuous path is not constrained.
- IPOPT returns local solutions; the NLP is non-convex (circles), and the MPC can stall in
  front of obstacle pairs or concave pockets (a deadlock that is safe but never reaches the
  goal). Recursive feasibility is not guaranteed (no terminal set): for a robot that cannot
  stop within the horizon the NLP can become infeasible.
- A solver failure (or a failed check) applies the next control of the last verified plan,
  which with the exact model still satisfies the DCBF chain for the rest of its horizon
  (``status="fallback_plan"``); with no plan left it applies the braking control
  (``status="fallback_brake"``, by default the input nearest to zero), which certifies
  nothing. Both are reported, never hidden; there is no slack.
- Under model mismatch the DCBF holds for the *predicted* successor only: the true ``h``
  can fall faster, by up to the one-step prediction error, and ``h >= 0`` is no longer
  implied (the margin ``eps`` is far too small to cover it).

Example (a double integrator and one circular obstacle; ``controllers.cbf_qp`` shows how
such a model is written as a user-defined ``ControlAffineModel``)::

    >>> import numpy as np
    >>> from safenav.barriers import NavBarrier
    >>> from safenav.models import DoubleIntegrator
    >>> from controllers.mpc_cbf import MPCCBF, MPCConfig
    >>> model = DoubleIntegrator(u_low=(-1.0, -1.0), u_high=(1.0, 1.0), dt=0.1)
    >>> barrier = NavBarrier([[2.0, 0.0, 0.5]], bounds=(-5, 5, -5, 5), robot_radius=0.1,
    ...                      safety_margin=0.05, state_dim=4)
    >>> mpc = MPCCBF(model, barrier, MPCConfig(horizon=15, gamma=0.2))
    >>> x = np.array([0.0, 0.05, 0.0, 0.0])
    >>> for _ in range(80):
    ...     res = mpc.solve(x, target=(4.0, 0.0))
    ...     x = model.step(x, res.control)
    ...     assert barrier.h(x) >= 0.0
    >>> res.status
    'solved'
    >>> bool(np.hypot(x[0] - 4.0, x[1]) < 0.3)
    True
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import casadi as ca
import numpy as np

from safenav.barriers import Barrier
from safenav.models import ControlAffineModel

__all__ = ["MPCCBF", "STATUSES", "MPCCBFController", "MPCConfig", "MPCResult", "make_mpc_cbf"]

STATUSES = ("solved", "fallback_plan", "fallback_brake")
"""``solved``: the NLP was solved and its first control passed the DCBF check;
``fallback_plan``: the solve or the check failed, the next control of the last verified
plan was applied; ``fallback_brake``: failed with no plan left, the braking control."""


@dataclass(frozen=True)
class MPCConfig:
    """Settings of the MPC-CBF (see the module docstring for the NLP they enter)."""

    horizon: int = 20
    """Prediction horizon N in model steps."""
    gamma: float = 0.1
    """DCBF decay in (0, 1): h(x_{k+1}) >= (1 - gamma) h(x_k)."""
    n_obstacles: int = 6
    """K: circular obstacles in the NLP (the K nearest at each step; padded with dummies)."""
    goal_weight: float = 1.0
    """q: stage weight on the squared distance of x[I] to the target, 1/m^2."""
    terminal_weight: float = 10.0
    """q_N: terminal weight on the squared distance to the target."""
    control_weight: float = 0.01
    """r: weight on the squared input, each input scaled by its half-range."""
    rate_weight: float = 0.05
    """r_d: weight on the squared input change between steps (scaled likewise)."""
    state_weights: tuple[float, ...] | None = None
    """w: optional diagonal weights on x - x_ref (e.g. to regulate velocities); None = 0."""
    tail_steps: int = 10
    """M: the DCBF chain is also imposed for M steps past the horizon with the last input
    held (no extra inputs). Without it the AUV (relative degree 2, unactuated sway, a
    current) planned into wedges between obstacles that no later plan could leave, then
    drifted into collision (2 of 50 scenes); with M = 10, none of them. Costs ~1.5x."""
    cbf_margin: float = 1e-6
    """eps: the DCBF rows are imposed as >= eps so that they hold exactly at the solution."""
    shooting: str = "multiple"
    """'multiple' (states are variables, dynamics are constraints) or 'single'."""
    solver: str = "ipopt"
    """A casadi nlpsol plugin; IPOPT is the tested default."""
    max_iter: int = 100
    """Solver iteration limit; reaching it is a failure (fallback)."""
    warm_start_dual: bool = True
    """Also warm-start IPOPT's multipliers from the shifted previous solution."""
    solver_options: tuple[tuple[str, Any], ...] = ()
    """Extra nlpsol options as (name, value) pairs, e.g. (('ipopt.mu_strategy', 'adaptive'),)."""
    retry_from_brake: bool = True
    """After a failed solve, solve once more from the braking rollout (a feasible guess for
    a robot that can stop) before falling back."""
    active_tol: float = 1e-4
    """A DCBF row within this of its bound counts as active (an intervention)."""
    check_tol: float = 1e-8
    """Tolerance of the numpy DCBF check of the first control (below cbf_margin)."""
    brake_control: tuple[float, ...] | None = None
    """Control applied when no verified plan is left; None = the input nearest to zero."""
    dummy_distance: float = 1e3
    """Distance from the robot at which unused obstacle slots are placed, m."""

    def __post_init__(self) -> None:
        # TOML and JSON give lists; keep the config hashable and immutable.
        for name in ("state_weights", "brake_control"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(float(v) for v in value))
        opts = self.solver_options.items() if isinstance(self.solver_options, dict) \
            else self.solver_options
        object.__setattr__(self, "solver_options", tuple((str(k), v) for k, v in opts))
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"horizon must be a positive integer, got {self.horizon}")
        if not 0.0 < self.gamma < 1.0:
            raise ValueError(f"gamma must lie in the open interval (0, 1), got {self.gamma}")
        if int(self.tail_steps) != self.tail_steps or self.tail_steps < 0:
            raise ValueError(f"tail_steps must be an integer >= 0, got {self.tail_steps}")
        if int(self.n_obstacles) != self.n_obstacles or self.n_obstacles < 0:
            raise ValueError(f"n_obstacles must be an integer >= 0, got {self.n_obstacles}")
        for name in ("goal_weight", "terminal_weight", "control_weight", "rate_weight",
                     "cbf_margin", "active_tol", "check_tol"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.state_weights is not None and any(not w >= 0 for w in self.state_weights):
            raise ValueError(f"state_weights must all be >= 0, got {self.state_weights}")
        if self.shooting not in ("multiple", "single"):
            raise ValueError(f"shooting must be 'multiple' or 'single', got {self.shooting!r}")
        if not ca.has_nlpsol(self.solver):
            raise ValueError(f"solver {self.solver!r} is not an nlpsol plugin of this casadi")
        if int(self.max_iter) != self.max_iter or self.max_iter < 1:
            raise ValueError(f"max_iter must be a positive integer, got {self.max_iter}")
        if not self.dummy_distance > 0:
            raise ValueError(f"dummy_distance must be > 0, got {self.dummy_distance}")


class MPCResult(NamedTuple):
    """What one MPC step returns (and what the rollout reads from ``last_result``)."""

    action: np.ndarray
    """The returned action: the physical control for :meth:`MPCCBF.solve`, the normalised
    environment action for :class:`MPCCBFController`."""
    control: np.ndarray
    """The physical control applied."""
    status: str
    """One of :data:`STATUSES`."""
    slack: float
    """Always 0: the DCBF rows are hard constraints (no relaxation)."""
    min_h: float
    """min_j h_j(x0) over every barrier row at the measured state."""
    solve_time: float
    """Wall time of the whole MPC step, s."""
    intervened: bool
    """True when a DCBF row is active (within ``active_tol``) anywhere in the plan."""
    iterations: int
    """Solver iterations."""
    active: tuple[str, ...]
    """Names of the barrier rows whose DCBF constraint is active somewhere in the plan."""
    solver_status: str
    """The solver's own return status (e.g. IPOPT's 'Solve_Succeeded')."""
    plan_states: np.ndarray
    """Predicted states x_0..x_N, (N + 1, n), of the plan the control came from."""
    plan_controls: np.ndarray
    """Controls u_0..u_{N-1}, (N, m), of that plan (the applied one first)."""


def _base_solver_options(config: MPCConfig) -> dict[str, Any]:
    opts: dict[str, Any] = {"print_time": False, "error_on_fail": False}
    if config.solver == "ipopt":
        opts.update({
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.max_iter": int(config.max_iter),
            # The DCBF rows carry their own margin; the dynamics must close tightly so
            # that the numpy model reproduces the plan.
            "ipopt.constr_viol_tol": 1e-9,
            "ipopt.acceptable_constr_viol_tol": 1e-9,
            # Measured on the navigation tasks: with the shifted primal-dual warm start the
            # adaptive barrier update needs 2-4 iterations where the monotone one needs 5-13.
            "ipopt.mu_strategy": "adaptive",
        })
        if config.warm_start_dual:
            opts.update({"ipopt.warm_start_init_point": "yes",
                         "ipopt.warm_start_bound_push": 1e-6,
                         "ipopt.warm_start_mult_bound_push": 1e-6})
    elif config.solver in ("sqpmethod", "blocksqp"):
        opts.update({"print_header": False, "print_iteration": False,
                     "print_status": False, "max_iter": int(config.max_iter)})
    opts.update(dict(config.solver_options))
    return opts


class _Rows:
    """How a barrier's rows enter the NLP: symbolic rows over parameters, and their values."""

    def __init__(self, barrier: Barrier, state_dim: int, config: MPCConfig) -> None:
        self.kind = self._classify(barrier, state_dim, config)
        if self.kind == "nav":
            self.n_param = 3 * self.n_slots + 3 * self.n_walls
        elif self.kind == "linear":
            self.n_param = self.n_rows * (state_dim + 1)
        else:
            self.n_param = 0
        self.barrier = barrier
        self.state_dim = state_dim
        self.config = config

    def _classify(self, barrier, state_dim, config):
        if all(hasattr(barrier, a) for a in ("centers", "radii", "halfspaces", "position_index")):
            self.n_slots = int(config.n_obstacles)
            self.n_walls = int(np.shape(barrier.halfspaces)[0])
            self.pos = tuple(int(i) for i in barrier.position_index)
            self.n_rows = self.n_slots + self.n_walls
            return "nav"
        if hasattr(barrier, "A") and hasattr(barrier, "b"):
            A = np.asarray(barrier.A, dtype=float)
            if A.ndim != 2 or A.shape[1] != state_dim:
                raise ValueError(f"barrier.A must have shape (k, {state_dim}), got {A.shape}")
            self.n_rows = A.shape[0]
            return "linear"
        if not hasattr(barrier, "h_all_sym"):
            raise TypeError(f"barrier {type(barrier).__name__} has neither NavBarrier geometry, "
                            f"LinearBarrier rows nor h_all_sym; subclass safenav.barriers.Barrier")
        probe = barrier.h_all_sym(ca.SX.sym("x", state_dim))
        self.n_rows = int(probe.numel())
        return "fixed"

    def signature(self, barrier: Barrier) -> tuple:
        """Barriers with equal signatures share one NLP (only parameter values differ)."""
        if self.kind == "nav" and all(hasattr(barrier, a) for a in
                                      ("centers", "radii", "halfspaces", "position_index")):
            return ("nav", int(np.shape(barrier.halfspaces)[0]),
                    tuple(int(i) for i in barrier.position_index))
        if self.kind == "linear" and hasattr(barrier, "A") and hasattr(barrier, "b"):
            return ("linear", np.shape(barrier.A))
        return ("fixed", id(barrier))

    def own_signature(self) -> tuple:
        return self.signature(self.barrier)

    def sym(self, x, p):
        """Column of the ``n_rows`` barrier values at symbolic state ``x``."""
        if self.kind == "nav":
            px, py = x[self.pos[0]], x[self.pos[1]]
            rows = []
            for i in range(self.n_slots):
                cx, cy, r = p[3 * i], p[3 * i + 1], p[3 * i + 2]
                rows.append(ca.sqrt((px - cx) ** 2 + (py - cy) ** 2) - r)
            off = 3 * self.n_slots
            for j in range(self.n_walls):
                ax, ay, b = p[off + 3 * j], p[off + 3 * j + 1], p[off + 3 * j + 2]
                rows.append(ax * px + ay * py + b)
            return ca.vertcat(*rows)
        if self.kind == "linear":
            n, k = self.state_dim, self.n_rows
            A = ca.reshape(p[: k * n], k, n)
            return ca.mtimes(A, x) + p[k * n: k * n + k]
        return self.barrier.h_all_sym(x)

    def values(self, barrier: Barrier, x0: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
        """Parameter values for ``barrier`` at state ``x0`` and the names of the NLP rows."""
        if self.kind == "nav":
            centers = np.asarray(barrier.centers, dtype=float).reshape(-1, 2)
            radii = np.asarray(barrier.radii, dtype=float).reshape(-1)
            p = x0[list(self.pos)]
            slots = np.zeros((self.n_slots, 3))
            dummy = p + self.config.dummy_distance / np.sqrt(2.0)
            slots[:, :2] = dummy
            names: list[str] = ["dummy"] * self.n_slots
            if len(centers) and self.n_slots:
                h = np.hypot(*(p - centers).T) - radii
                nearest = np.sort(np.argsort(h, kind="stable")[: self.n_slots])
                slots[: len(nearest), :2] = centers[nearest]
                slots[: len(nearest), 2] = radii[nearest]
                all_names = tuple(barrier.names)
                names[: len(nearest)] = [all_names[i] for i in nearest]
            walls = np.asarray(barrier.halfspaces, dtype=float).reshape(self.n_walls, 3)
            wall_names = tuple(barrier.names)[len(centers):]
            return (np.concatenate([slots.ravel(), walls.ravel()]),
                    tuple(names) + tuple(wall_names))
        if self.kind == "linear":
            A = np.asarray(barrier.A, dtype=float)
            b = np.asarray(barrier.b, dtype=float)
            return np.concatenate([A.ravel(order="F"), b]), tuple(barrier.names)
        return np.zeros(0), tuple(barrier.names)


class MPCCBF:
    """Receding-horizon MPC with DCBF constraints for any :class:`ControlAffineModel`.

    Args:
        model: the prediction model (its ``step_sym`` enters the NLP).
        barrier: the barrier whose rows are constrained (see the module docstring).
        config: :class:`MPCConfig`; keyword ``overrides`` replace its fields.
        target_index: state indices that track the target (default ``model.position_index``).
        guess_policy: optional feedback law ``u = policy(x)`` (physical control) whose
            rollout through the model is the initial guess when there is no previous plan
            (e.g. a nominal go-to-goal controller); by default the braking control. It
            matters: from a zero-control guess a unicycle facing away from the goal settles
            on the local solution "reverse all the way" instead of turning.
    """

    def __init__(self, model: ControlAffineModel, barrier: Barrier,
                 config: MPCConfig | None = None, *, target_index: tuple[int, ...] | None = None,
                 guess_policy: Callable[[np.ndarray], np.ndarray] | None = None,
                 **overrides: Any) -> None:
        config = config if config is not None else MPCConfig()
        if overrides:
            known = {f.name for f in dataclasses.fields(MPCConfig)}
            unknown = sorted(set(overrides) - known)
            if unknown:
                raise ValueError(f"unknown MPCConfig option(s) {unknown}; known: {sorted(known)}")
            config = dataclasses.replace(config, **overrides)
        self.config = config
        n = model.state_dim
        self.target_index = tuple(model.position_index if target_index is None else target_index)
        if not self.target_index or any(not 0 <= i < n for i in self.target_index):
            raise ValueError(f"target_index must be indices into the {n}-dim state, "
                             f"got {self.target_index}")
        if config.state_weights is not None and len(config.state_weights) != n:
            raise ValueError(f"state_weights needs {n} entries ({', '.join(model.state_names)}), "
                             f"got {len(config.state_weights)}")
        if config.brake_control is not None and len(config.brake_control) != model.control_dim:
            raise ValueError(f"brake_control needs {model.control_dim} entries, "
                             f"got {config.brake_control}")
        self.model = model
        self.barrier = barrier
        self.guess_policy = guess_policy
        self.offset = np.zeros(n)
        self._model_seen = model
        self.n_builds = 0
        self._build()

    # -- construction -----------------------------------------------------------------
    def _build(self) -> None:
        cfg, model = self.config, self.model
        n, m, N = model.state_dim, model.control_dim, int(cfg.horizon)
        t = len(self.target_index)
        rows = _Rows(self.barrier, n, cfg)
        self._rows = rows
        nb = rows.n_rows
        P = ca.SX.sym("p", n + t + n + m + rows.n_param)
        x0, target = P[:n], P[n: n + t]
        offset, u_prev = P[n + t: 2 * n + t], P[2 * n + t: 2 * n + t + m]
        bar_p = P[2 * n + t + m:]
        U = ca.SX.sym("U", m, N)
        half = 0.5 * (model.u_high - model.u_low)
        x_ref = ca.SX.zeros(n)
        for j, i in enumerate(self.target_index):
            x_ref[i] = target[j]
        w = None if cfg.state_weights is None else ca.DM(cfg.state_weights)

        # Stages N..T-1 are the tail: the last input held, DCBF rows, no cost.
        T = N + int(cfg.tail_steps)
        if cfg.shooting == "multiple":
            Xv = ca.SX.sym("X", n, T)
            states = [x0] + [Xv[:, k] for k in range(T)]
        else:
            Xv = None
            states = [x0]
        cost = 0
        g_stage = []
        h_prev = rows.sym(x0, bar_p)
        for k in range(T):
            uk = U[:, min(k, N - 1)]
            pred = model.step_sym(states[k], uk) + offset
            if cfg.shooting == "multiple":
                xk1 = states[k + 1]
                dyn = [xk1 - pred]
            else:
                xk1 = pred
                states.append(xk1)
                dyn = []
            h_next = rows.sym(xk1, bar_p)
            g_stage.append(ca.vertcat(*dyn, h_next - (1.0 - cfg.gamma) * h_prev))
            h_prev = h_next
            if k >= N:
                continue
            du = uk - (u_prev if k == 0 else U[:, k - 1])
            cost += cfg.control_weight * ca.sumsqr(uk / half) + cfg.rate_weight * ca.sumsqr(
                du / half)
            e = ca.vertcat(*[xk1[i] for i in self.target_index]) - target
            cost += (cfg.terminal_weight if k == N - 1 else cfg.goal_weight) * ca.sumsqr(e)
            if w is not None:
                dx = xk1 - x_ref
                cost += ca.dot(w * dx, dx)
        z = ca.veccat(U) if Xv is None else ca.vertcat(ca.vec(U), ca.vec(Xv))
        g = ca.vertcat(*g_stage)
        self._solver = ca.nlpsol("mpc_cbf", cfg.solver, {"x": z, "f": cost, "g": g, "p": P},
                                 _base_solver_options(cfg))
        self._states_fn = ca.Function("states", [z, P], [ca.horzcat(*states[: N + 1])])
        self._g_fn = ca.Function("g", [z, P], [g])
        xs, us, ds = ca.SX.sym("x", n), ca.SX.sym("U", m, N), ca.SX.sym("d", n)
        roll, x_k = [], xs
        for k in range(T):
            x_k = model.step_sym(x_k, us[:, min(k, N - 1)]) + ds
            roll.append(x_k)
        self._rollout_fn = ca.Function("rollout", [xs, us, ds], [ca.horzcat(*roll)])
        n_dyn = n if cfg.shooting == "multiple" else 0
        self._dims = (n, m, N, nb, n_dyn)
        self._T = T
        lb_stage = np.concatenate([np.zeros(n_dyn), np.full(nb, cfg.cbf_margin)])
        ub_stage = np.concatenate([np.zeros(n_dyn), np.full(nb, np.inf)])
        self._lbg, self._ubg = np.tile(lb_stage, T), np.tile(ub_stage, T)
        inf = np.full(n * T if Xv is not None else 0, np.inf)
        self._lbx = np.concatenate([np.tile(model.u_low, N), -inf])
        self._ubx = np.concatenate([np.tile(model.u_high, N), inf])
        brake = (np.clip(0.0, model.u_low, model.u_high) if cfg.brake_control is None
                 else np.asarray(cfg.brake_control, dtype=float))
        self._brake = model.clip_control(brake)
        self._step_np = model.step
        self._step_fn = model.step_function()
        self.n_builds += 1
        self.reset()

    @property
    def brake(self) -> np.ndarray:
        """The braking control of the last fallback (``brake_control`` clipped to bounds)."""
        return self._brake.copy()

    def barrier_parameters(self, x0) -> tuple[np.ndarray, tuple[str, ...]]:
        """The barrier parameter values the NLP gets at state ``x0``, and its row names.

        For a NavBarrier: ``K`` rows ``[cx, cy, r]`` (nearest obstacles, then dummies) and
        the wall rows ``[ax, ay, b]``, flattened; for a LinearBarrier: ``A`` (column-major)
        then ``b``; otherwise empty.
        """
        return self._rows.values(self.barrier, np.asarray(x0, dtype=float))

    def reset(self) -> None:
        """Forget the previous plan (call at the start of every episode)."""
        self._plan: tuple[np.ndarray, np.ndarray] | None = None  # (U (N, m), X (N+1, n))
        self._plan_age = 0
        self._lam: tuple[np.ndarray, np.ndarray] | None = None
        self._slot_names: tuple[str, ...] | None = None
        self._u_prev: np.ndarray | None = None
        self._last: tuple[np.ndarray, np.ndarray, tuple[str, ...]] | None = None

    # -- re-parametrisation -----------------------------------------------------------
    def set_barrier(self, barrier: Barrier) -> bool:
        """Use ``barrier`` from now on; returns True when the NLP had to be rebuilt."""
        if barrier is self.barrier:
            return False
        same = self._rows.signature(barrier) == self._rows.own_signature()
        self.barrier = barrier
        self._rows.barrier = barrier
        if not same:
            self._build()
        return not same

    def set_model(self, model: ControlAffineModel, probes: int = 4) -> bool:
        """Use ``model`` from now on; returns True when the NLP had to be rebuilt.

        A model whose discrete step differs from the built one by a constant offset ``d``
        (checked to 1e-9 on ``probes`` seeded random states and controls) is taken by
        setting the parameter ``d``: the AUV's ocean current, which adds a constant to the
        position rate of dynamics that do not depend on the position, is exactly such an
        offset (``d = dt * current``, also under RK4). Any other change of dynamics
        rebuilds the NLP.
        """
        if model is self._model_seen:
            return False
        self._model_seen = model
        if model is self.model:
            self.offset = np.zeros(model.state_dim)
            return False
        if (model.state_dim, model.control_dim) == (self.model.state_dim, self.model.control_dim) \
                and np.array_equal(model.u_low, self.model.u_low) \
                and np.array_equal(model.u_high, self.model.u_high):
            rng = np.random.default_rng(0)
            xs = rng.normal(size=(probes, model.state_dim))
            us = rng.uniform(model.u_low, model.u_high, size=(probes, model.control_dim))
            diff = np.asarray(model.step(xs, us)) - np.asarray(self.model.step(xs, us))
            if np.all(np.isfinite(diff)) and np.max(np.abs(diff - diff[0])) <= 1e-9:
                self.offset = diff[0].copy()
                return False
        self.model = model
        self.offset = np.zeros(model.state_dim)
        self._build()
        return True

    # -- one step ---------------------------------------------------------------------
    def _rollout_guess(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Decision vector for controls ``U`` (N, m) with states rolled out from ``x0``."""
        if self._dims[4] == 0:
            return U.ravel()
        X = np.asarray(self._rollout_fn(x0, U.T, self.offset))
        return np.concatenate([U.ravel(), X.T.ravel()])

    def _guesses(self, x0: np.ndarray, slot_names: tuple[str, ...]):
        """Initial guesses in the order they are tried: (z0, duals or None)."""
        n, m, N, nb, n_dyn = self._dims
        brake = np.tile(self._brake, (N, 1))
        if self._plan is not None:
            U = self._plan[0]
            a = self._plan_age + 1
            U = np.concatenate([U[a:], np.repeat(U[-1:], min(a, N), axis=0)])[:N]
            duals = self._dual_guess(slot_names) if self.config.warm_start_dual else None
            yield self._rollout_guess(x0, U), duals
        elif self.guess_policy is not None:
            U = np.empty((N, m))
            x = x0
            for k in range(N):
                U[k] = self.model.clip_control(self.guess_policy(x))
                x = self._step_np(x, U[k]) + self.offset
            yield self._rollout_guess(x0, U), None
        if self.config.retry_from_brake or (self._plan is None and self.guess_policy is None):
            yield self._rollout_guess(x0, brake), None

    def _dual_guess(self, slot_names):
        if self._lam is None or slot_names != self._slot_names or self._plan_age:
            return None
        n, m, N, nb, n_dyn = self._dims
        lam_x, lam_g = self._lam
        G = lam_g.reshape(self._T, n_dyn + nb)
        G = np.concatenate([G[1:], G[-1:]]).ravel()
        lu = lam_x[: N * m].reshape(N, m)
        lu = np.concatenate([lu[1:], lu[-1:]])
        return np.concatenate([lu.ravel(), lam_x[N * m:]]), G

    def solve(self, x0, target, *, u_prev=None) -> MPCResult:
        """One MPC step at measured state ``x0`` towards ``target`` (values on target_index).

        The NLP is solved from the shifted previous plan (or, with no plan, the rollout of
        ``guess_policy``); if that fails and ``retry_from_brake`` is set, once more from the
        braking rollout. The first control of a solution is accepted only if its one-step
        successor satisfies the DCBF condition for every barrier row (to ``check_tol``).
        """
        t0 = time.perf_counter()
        cfg = self.config
        n, m, N, nb, n_dyn = self._dims
        x0 = np.asarray(x0, dtype=float).reshape(n)
        target = np.asarray(target, dtype=float).reshape(len(self.target_index))
        if u_prev is None:
            u_prev = self._u_prev if self._u_prev is not None else self._brake
        bar_values, slot_names = self._rows.values(self.barrier, x0)
        p = np.concatenate([x0, target, self.offset, np.asarray(u_prev, dtype=float), bar_values])
        h0_all = np.asarray(self.barrier.h_all(x0), dtype=float)
        iterations, solver_status, ok = 0, "not_solved", False
        for z0, duals in self._guesses(x0, slot_names):
            args = {"x0": z0, "p": p, "lbx": self._lbx, "ubx": self._ubx, "lbg": self._lbg,
                    "ubg": self._ubg}
            if duals is not None:
                args["lam_x0"], args["lam_g0"] = duals
            # A solver that raises (an evaluation error, a plugin's stats() failing) is a
            # failed solve like any other: it falls back, it does not propagate.
            try:
                sol = self._solver(**args)
                stats = self._solver.stats()
            except RuntimeError as err:
                solver_status = f"solver_error: {str(err).splitlines()[-1][:120]}"
                continue
            solver_status = str(stats.get("return_status", "unknown"))
            iterations += int(stats.get("iter_count", 0))
            z = np.asarray(sol["x"]).ravel()
            self._last = (z, p, slot_names)
            ok = bool(stats.get("success", False)) and bool(np.all(np.isfinite(z)))
            if ok:
                # IPOPT may leave a bound by its relaxation (~1e-8): clip the plan to it.
                U = self.model.clip_control(z[: N * m].reshape(N, m))
                u0 = U[0]
                x1 = np.asarray(self._step_fn(x0, u0)).ravel() + self.offset
                dcbf = np.asarray(self.barrier.h_all(x1)) - (1.0 - cfg.gamma) * h0_all
                ok = bool(np.all(dcbf >= -cfg.check_tol))
                if not ok:
                    solver_status += "+dcbf_check_failed"
            if ok:
                break
        if ok:
            X = np.asarray(self._states_fn(z, p)).T
            gval = self._split_g(np.asarray(sol["g"]).ravel())[1]
            active_rows = np.any(gval - cfg.cbf_margin <= cfg.active_tol, axis=0)
            active = tuple(sorted({slot_names[j] for j in np.flatnonzero(active_rows)}
                                  - {"dummy"}))
            self._plan, self._plan_age = (U.copy(), X), 0
            self._lam = (np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
            self._slot_names = slot_names
            control, status, plan_U, plan_X = u0, "solved", U, X
        else:
            active = ()
            if self._plan is not None and self._plan_age + 1 < N:
                self._plan_age += 1
                a = self._plan_age
                plan_U, plan_X = self._plan[0][a:], self._plan[1][a:]
                control, status = self.model.clip_control(plan_U[0]), "fallback_plan"
            else:
                self._plan = None
                plan_U, plan_X = self._brake[None].copy(), x0[None].copy()
                control, status = self._brake.copy(), "fallback_brake"
        self._u_prev = control
        return MPCResult(
            action=control, control=control, status=status, slack=0.0,
            min_h=float(np.min(h0_all)) if h0_all.size else np.inf,
            solve_time=time.perf_counter() - t0, intervened=bool(active),
            iterations=iterations, active=active, solver_status=solver_status,
            plan_states=plan_X, plan_controls=plan_U,
        )

    def last_constraints(self) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
        """The NLP's own constraint values at the last solver output (for tests).

        Returns ``(dynamics residuals (T, n) or None, DCBF rows (T, n_rows), row names)``
        with ``T = N + tail_steps``;
        the DCBF rows are imposed as ``>= cbf_margin``, the residuals as ``= 0``.
        """
        if self._last is None:
            raise RuntimeError("call solve() first")
        n, m, N, nb, n_dyn = self._dims
        z, p, names = self._last
        dyn, dcbf = self._split_g(np.asarray(self._g_fn(z, p)).ravel())
        return dyn, dcbf, names

    def _split_g(self, g: np.ndarray) -> tuple[np.ndarray | None, np.ndarray]:
        """``g`` as (dynamics (T, n) or None, DCBF rows (T, n_rows)), T = N + tail_steps."""
        n, m, N, nb, n_dyn = self._dims
        stages = g.reshape(self._T, n_dyn + nb)
        return (stages[:, :n_dyn] if n_dyn else None), stages[:, n_dyn:]


class MPCCBFController:
    """The MPC-CBF behind the controller protocol, reading the episode's model and barrier.

    Every ``act`` takes ``env.unwrapped.model``, ``.barrier`` and ``.clf`` of the current
    episode; a new barrier or model re-parametrises the NLP (rebuilding it only when the
    dimensions or the kind of dynamics change). ``model=`` fixes the prediction model
    instead (a mismatched model for robustness studies). The NLP is built at the first
    ``act`` (the environment publishes its barrier only after a reset).
    """

    def __init__(self, env, *, model: ControlAffineModel | None = None,
                 config: MPCConfig | None = None, **overrides: Any) -> None:
        self.env = env
        base = env.unwrapped
        if config is None:
            config = MPCConfig(gamma=float(getattr(base, "alpha0", MPCConfig.gamma)))
        if overrides:
            config = dataclasses.replace(config, **overrides)
        self.config = config
        self._fixed_model = model
        self.mpc: MPCCBF | None = None
        self.last_result: MPCResult | None = None

    def _nominal_policy(self) -> Callable[[np.ndarray], np.ndarray] | None:
        """The environment's nominal controller as the cold-start guess, when there is one."""
        from controllers.nominal import make_nominal

        try:
            return make_nominal(self.env).control
        except TypeError:
            return None

    def reset(self, seed: int | None = None) -> None:
        """Forget the previous plan; the NLP itself is kept."""
        if self.mpc is not None:
            self.mpc.reset()
        self.last_result = None

    def act(self, obs, info) -> np.ndarray:
        base = self.env.unwrapped
        model = self._fixed_model if self._fixed_model is not None else base.model
        if self.mpc is None:
            self.mpc = MPCCBF(model, base.barrier, self.config,
                              target_index=tuple(base.clf.index),
                              guess_policy=self._nominal_policy())
        else:
            self.mpc.set_barrier(base.barrier)
            self.mpc.set_model(model)
        res = self.mpc.solve(np.asarray(info["state"], dtype=float), base.clf.target)
        # float32 like every controller of the protocol (Box.contains needs it); the
        # rounding moves the state by ~1e-8 m, far inside cbf_margin.
        action = np.asarray(base.control_to_action(res.control), dtype=np.float32)
        self.last_result = res._replace(action=action)
        return action


def make_mpc_cbf(env, **config: Any) -> MPCCBFController:
    """Registry entry: ``controllers.make("mpc_cbf", env, horizon=20, model=..., ...)``.

    Keywords are :class:`MPCConfig` fields (or ``config=MPCConfig(...)`` plus overrides),
    and ``model=`` for a prediction model other than the episode's. ``gamma`` defaults to
    the environment's ``alpha0``, so that a solved step satisfies the very CBF condition
    the environment counts violations of.
    """
    model = config.pop("model", None)
    base = config.pop("config", None)
    known = {f.name for f in dataclasses.fields(MPCConfig)}
    unknown = sorted(set(config) - known)
    if unknown:
        raise ValueError(f"unknown mpc_cbf option(s) {unknown}; known: {sorted(known)} "
                         f"and model=, config=")
    if base is not None:
        return MPCCBFController(env, model=model, config=dataclasses.replace(base, **config))
    config.setdefault("gamma", float(getattr(env.unwrapped, "alpha0", MPCConfig.gamma)))
    return MPCCBFController(env, model=model, config=MPCConfig(**config))
