r"""CBF-QP safety filter: Clarabel called directly, one solver updated every step.

The QP
------
At state ``x``, for a nominal control ``u_nom``, :class:`CBFQPFilter` solves

.. code-block:: text

    min_{u, t}  (u - u_nom)' W (u - u_nom) + rho t
    s.t.        a_i(x) . u + b_i(x) + sigma t |a_i D| >= 0    every barrier row i in range
                u_low <= u <= u_high,      t >= 0

where ``a_i . u + b_i >= 0`` is the CBF condition of barrier row ``i``
(:mod:`controllers._cbf_rows` derives it from the model and barrier with CasADi):

- relative degree 1:  ``L_f h_i + L_g h_i u + gamma h_i >= 0``;
- relative degree 2:  the higher-order CBF ``psi_1 = hdot_i + k1 h_i``,
  ``psi_1dot + k2 psi_1 >= 0``, i.e.
  ``L_f^2 h_i + L_g L_f h_i u + (k1 + k2) L_f h_i + k1 k2 h_i >= 0``;

``h_i`` being the barrier after the optional look-ahead point and tightening ``margin``.
``D = diag((u_high - u_low) / 2)``: internally the QP is solved in the normalised input
``y = D^-1 (u - u_mid)`` with every CBF row scaled to unit norm, so the slack ``t`` is a
violation measured in normalised-input units. ``W`` defaults to ``D^-2`` (the identity on
the normalised action).

- ``slack=False`` (default): ``sigma = 0``, the hard QP. If it is infeasible the filter
  returns the **fallback**: the same QP with the slack switched on and ``rho =
  fallback_penalty`` (1e4), i.e. (up to the tiny weight of the distance term) the input in
  the box that minimises the worst row-normalised violation of the CBF condition — it
  brakes/steers as hard as the input bounds allow — with ``status="infeasible"``.
- ``slack=True``: ``sigma = 1`` and ``rho = slack_penalty``; a solution with ``t > 0`` is
  returned with ``status="relaxed"``. The linear penalty is exact: when the hard QP is
  feasible and ``rho`` exceeds its multipliers the slack is exactly zero.

In both cases ``FilterResult.slack`` is the violation of the CBF condition by the returned
action, ``max(0, -min_i (a_i . u + b_i))``, in the units of the condition (``h``/s or
``h``/s^2), computed from the action itself, and a step with non-zero slack always counts
as an intervention. A relaxed or infeasible step certifies nothing. If Clarabel itself
fails, the best of the box vertices and centre by the same worst-violation criterion is
returned with ``status="solver_error"``. The filter never raises on a valid state and
never prints.

Statuses: ``"passthrough"`` (``u_nom`` already satisfies every row and the bounds; it is
returned bit-for-bit and no QP is solved), ``"solved"``, ``"relaxed"``, ``"infeasible"``,
``"solver_error"``.

Solver. One ``clarabel.DefaultSolver`` is built for ``capacity`` rows (at least the
barrier's row count) with every coefficient stored explicitly, and ``update(q, A, b)``
refreshes it each step; rows beyond the barrier's, out of ``max_range``, or implied by
the input box (``min`` over the box of ``a_i . u + b_i`` is ``>= 0``: they cannot bind, and
dropping them saves ~4 of ~15 interior-point iterations) are padded to ``0 <= 1``.
Equilibration is off (a reused, equilibrated solver failed ~3% of solves in development tests; no
project command reruns that count)
and presolve is off (it forbids updates). A barrier with more rows than the
capacity rebuilds the solver once.

Relative degree (see :mod:`controllers._cbf_rows` for the derivation):

- detected per row: degree 1 where ``L_g h_i`` is non-zero, else degree 2 (HOCBF);
- ``lookahead="auto"``: when the barrier acts on the position only, the model has a
  heading, and some input is absent from every row at its relative degree (unicycle: yaw
  rate; AUV: yaw moment), the filter enforces the barrier at the look-ahead point
  ``p + L (cos th, sin th)`` with radii grown by ``L`` (``L = auto_lookahead``), which
  implies the barrier at the centre and brings the yaw input into the constraint.

Gains, look-ahead, and why the AUV is safe with input bounds.

- Degree 1: the controller sets ``gamma = -ln(1 - alpha0) / dt`` so that the continuous
  condition matches the environment's discrete decay ``h' >= (1 - alpha0) h``. The
  look-ahead is 0.15 m: forward invariance needs ``h_L(x0) >= 0`` and
  ``h_L >= h - 2 L``, and Nav2D starts at least 0.3 m from every inflated obstacle.
- Degree 2: ``psi_1 >= 0`` is an approach-speed limit ``-hdot <= k1 h``. Holding it needs
  a deceleration of ``k1`` times the approach speed; the AUV brakes at ~0.3 m/s^2
  (``|tau_u| <= 10`` N on ``m11 = 31.4`` kg) plus drag, so ``k1 = 0.25`` 1/s keeps the
  condition feasible from the top speed (~1.5 m/s); ``k2 = 1`` 1/s sets how fast
  ``psi_1`` may approach zero. The look-ahead (0.5 m) brings the yaw moment into the
  constraint, so the filter can turn the bow away instead of relying on braking alone, and
  turn it into a current that pushes the vehicle sideways — without it a broadside current
  at a standstill cannot be countered at all (sway is unactuated). Measured on AUV2D scenes
  0-49: without the look-ahead 124 steps were infeasible and ``min h = -0.12``; with it, none
  and ``min h = +0.05``. These gains are for slow vehicles: a fast unstable system needs
  faster ones (CartPole: ``hocbf_gains=(2, 4)``).
- What is certified: with the exact model, a solved step keeps ``h_L`` and (degree 2)
  ``psi_1`` from decreasing faster than the class-K bound, so ``h >= h_L >= 0`` for all time
  *if* ``h_L(x0) >= 0`` and ``psi_1(x0) >= 0`` and every step is solved. An AUV2D start
  0.5 m from an obstacle can violate either (the 0.5 m look-ahead, or a current of up to
  0.2 m/s towards it); the HOCBF then drives ``psi_1`` back up exponentially; over AUV2D scenes
  0-149 the smallest ``h`` seen was +3e-4 m (no collision, no infeasible step), but that
  part is empirical, not certified. The condition
  is continuous-time and the input is held over ``dt``; the inter-sample error is
  ``O(dt^2)`` and covered by ``margin`` if needed (0 by default: no ``h < 0`` was observed).

Example (a user-defined double integrator and one circular obstacle)::

    >>> import numpy as np
    >>> import casadi as ca
    >>> from safenav.barriers import Barrier
    >>> from safenav.models import ControlAffineModel
    >>> from controllers.cbf_qp import CBFQPFilter
    >>> class DoubleIntegrator(ControlAffineModel):
    ...     state_names = ("x", "y", "vx", "vy")
    ...     control_names = ("ax", "ay")
    ...     def _f(self, xs, m):
    ...         return [xs[2], xs[3], 0.0 * xs[0], 0.0 * xs[0]]
    ...     def _g(self, xs, m):
    ...         z = 0.0 * xs[0]
    ...         return [[z, z], [z, z], [1.0 + z, z], [z, 1.0 + z]]
    >>> class Disc(Barrier):
    ...     names = ("disc",)
    ...     def __init__(self, center, radius):
    ...         self.c, self.r = np.asarray(center, dtype=float), float(radius)
    ...     def h_all(self, x):
    ...         d = np.asarray(x)[..., :2] - self.c
    ...         return (np.sqrt(np.sum(d * d, axis=-1)) - self.r)[..., None]
    ...     def grad_all(self, x):
    ...         raise NotImplementedError
    ...     def h_all_sym(self, x):
    ...         return ca.sqrt((x[0] - self.c[0]) ** 2 + (x[1] - self.c[1]) ** 2) - self.r
    >>> model = DoubleIntegrator(u_low=(-1.0, -1.0), u_high=(1.0, 1.0), dt=0.05)
    >>> barrier = Disc((2.0, 0.0), 0.5)
    >>> cbf = CBFQPFilter(model, barrier, hocbf_gains=(1.0, 2.0))
    >>> x = np.array([0.0, 0.05, 0.0, 0.0])
    >>> for _ in range(200):
    ...     u_nom = np.clip(2.0 * (np.array([4.0, 0.0]) - x[:2]) - 2.0 * x[2:], -1, 1)
    ...     res = cbf.filter(x, u_nom)
    ...     x = model.step(x, res.action)
    ...     assert barrier.h(x) >= 0.0
    >>> cbf.degree.tolist()                     # position barrier of a double integrator
    [2]
    >>> res.status in ("passthrough", "solved")
    True
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from controllers._cbf_rows import (
    CBFRows,
    build_rows,
    detect_heading,
    position_index,
    structure,
)
from controllers._clarabel_qp import ClarabelQP

__all__ = ["CBFQPConfig", "CBFQPController", "CBFQPFilter", "FilterResult",
           "ShieldedController", "make_cbf_qp", "make_shielded"]

STATUSES = ("passthrough", "solved", "relaxed", "infeasible", "solver_error")

_FEAS_TOL = 1e-7        # scaled-row violation still read as satisfied after a solve
_ACTIVE_TOL = 1e-6      # scaled margin below which a row is reported as active
_MOVE_TOL = 1e-6        # normalised-input change that counts as an intervention


class FilterResult(NamedTuple):
    """What :meth:`CBFQPFilter.filter` returns."""

    action: np.ndarray
    """The filtered physical control ``u``."""
    status: str
    """One of :data:`STATUSES`."""
    slack: float
    """Violation of the CBF condition by ``action``, ``max(0, -min_i(a_i u + b_i))``."""
    active: tuple[str, ...]
    """Names of the barrier rows and input bounds that bind at ``action``."""
    min_h: float
    """Smallest true barrier value ``min_i h_i(x)`` at the state that was filtered."""
    solve_time: float
    """Wall time of the whole ``filter`` call (rows + QP), seconds."""
    intervened: bool
    """``action`` differs from ``u_nom``, or the CBF condition was relaxed/infeasible."""


@dataclass(frozen=True)
class CBFQPConfig:
    """Settings of the CBF-QP filter (see the module docstring for the QP)."""

    gain: float = 1.0
    """Class-K gain gamma of degree-1 rows, alpha(h) = gamma h, 1/s."""
    hocbf_gains: tuple[float, float] = (0.25, 1.0)
    """(k1, k2) of degree-2 rows: psi1 = hdot + k1 h, psi1dot + k2 psi1 >= 0, 1/s."""
    weight: tuple | None = None
    """W of the cost: a diagonal (m,) or a matrix (m, m), physical units; None = D^-2."""
    slack: bool = False
    """Relax the CBF rows with a penalised slack (status 'relaxed') instead of failing."""
    slack_penalty: float = 1e4
    """rho of the slack, per unit of normalised-input violation (slack=True)."""
    fallback_penalty: float = 1e4
    """rho of the least-violation fallback when the hard QP is infeasible (slack=False)."""
    lookahead: float | str = "auto"
    """Look-ahead distance L >= 0 in metres, 0 = none, 'auto' = see the module docstring."""
    auto_lookahead: tuple[float, float] = (0.15, 0.5)
    """L chosen by 'auto' when the rows have relative degree 1 resp. 2, metres."""
    heading_index: int | None = None
    """State index of the heading for the look-ahead point; None = auto-detect."""
    relative_degree: int | None = None
    """Force every row to degree 1 or 2; None = detect per row."""
    margin: float = 0.0
    """Tightening: the filter enforces h - margin >= 0 (units of h)."""
    max_range: float = math.inf
    """Rows whose true h exceeds this are left out of the QP (units of h)."""
    passthrough: bool = True
    """Return u_nom untouched (no solve) when it already satisfies every row and bound."""
    capacity: int = 0
    """Rows of the fixed sparsity pattern (at least the barrier's row count)."""
    max_iter: int = 100
    """Clarabel iteration limit."""

    def __post_init__(self) -> None:
        if not (np.isfinite(self.gain) and self.gain > 0):
            raise ValueError(f"gain (class-K gamma) must be a finite number > 0, got {self.gain}")
        if len(self.hocbf_gains) != 2 or not all(
                np.isfinite(k) and k > 0 for k in self.hocbf_gains):
            raise ValueError(f"hocbf_gains must be two finite numbers > 0 (k1, k2), got "
                             f"{self.hocbf_gains}")
        for name in ("slack_penalty", "fallback_penalty"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v}")
        if isinstance(self.lookahead, str):
            if self.lookahead != "auto":
                raise ValueError(f"lookahead must be a distance >= 0 or 'auto', got "
                                 f"{self.lookahead!r}")
        elif not (np.isfinite(self.lookahead) and self.lookahead >= 0):
            raise ValueError(f"lookahead must be a distance >= 0 or 'auto', got {self.lookahead}")
        if len(self.auto_lookahead) != 2 or not all(v >= 0 for v in self.auto_lookahead):
            raise ValueError(f"auto_lookahead must be two distances >= 0, got "
                             f"{self.auto_lookahead}")
        if self.relative_degree not in (None, 1, 2):
            raise ValueError(f"relative_degree must be None (detect), 1 or 2, got "
                             f"{self.relative_degree}")
        if not (np.isfinite(self.margin) and self.margin >= 0):
            raise ValueError(f"margin must be a finite number >= 0, got {self.margin}")
        if not self.max_range > 0:
            raise ValueError(f"max_range must be > 0 (math.inf = every row), got "
                             f"{self.max_range}")
        if int(self.capacity) != self.capacity or self.capacity < 0:
            raise ValueError(f"capacity must be an integer >= 0, got {self.capacity}")
        if int(self.max_iter) != self.max_iter or self.max_iter < 1:
            raise ValueError(f"max_iter must be a positive integer, got {self.max_iter}")


def _configure(config: CBFQPConfig | None, overrides: dict[str, Any]) -> CBFQPConfig:
    base = CBFQPConfig() if config is None else config
    if not isinstance(base, CBFQPConfig):
        raise TypeError(f"config must be a CBFQPConfig, got {type(base).__name__}")
    known = {f.name for f in dataclasses.fields(CBFQPConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown CBF-QP option(s) {unknown}; known: {sorted(known)}")
    return dataclasses.replace(base, **overrides) if overrides else base


def _weight_matrix(weight, half: np.ndarray) -> np.ndarray:
    """W in physical units, validated symmetric positive definite."""
    m = len(half)
    if weight is None:
        return np.diag(1.0 / half**2)
    W = np.asarray(weight, dtype=float)
    if W.shape == (m,):
        W = np.diag(W)
    if W.shape != (m, m) or not np.all(np.isfinite(W)):
        raise ValueError(f"weight must be a finite diagonal of shape ({m},) or a matrix "
                         f"({m}, {m}), got shape {np.shape(weight)}")
    if not np.allclose(W, W.T, rtol=1e-12, atol=1e-12):
        raise ValueError("weight W must be symmetric; pass (W + W.T) / 2")
    eig = np.linalg.eigvalsh(W)
    if not eig.min() > 1e-12 * max(1.0, eig.max()):
        raise ValueError(f"weight W must be positive definite (smallest eigenvalue "
                         f"{eig.min():.3g}); use strictly positive weights")
    return W


class CBFQPFilter:
    """Minimally invasive CBF safety filter (see the module docstring).

    Args:
        model: a :class:`~safenav.models.ControlAffineModel` (``f_sym``, ``g_sym``,
            ``u_low``, ``u_high``, ``state_dim``, ``control_dim``).
        barrier: a :class:`~safenav.barriers.Barrier` (``h_all_sym``, ``names``).
        config: a :class:`CBFQPConfig`; keyword ``overrides`` replace its fields.
    """

    def __init__(self, model, barrier, config: CBFQPConfig | None = None,
                 **overrides: Any) -> None:
        self.config = _configure(config, overrides)
        self._qp: ClarabelQP | None = None
        self.rebind(model, barrier)

    # -- set-up -------------------------------------------------------------------------
    def rebind(self, model, barrier) -> None:
        """Use a new model and/or barrier; the solver is kept if its pattern still fits."""
        cfg = self.config
        for attr in ("f_sym", "g_sym", "u_low", "u_high", "state_dim", "control_dim"):
            if not hasattr(model, attr):
                raise ValueError(f"model must be a ControlAffineModel (missing {attr!r}); "
                                 f"got {type(model).__name__}")
        for attr in ("h_all_sym", "names"):
            if not hasattr(barrier, attr):
                raise ValueError(f"barrier must be a safenav Barrier (missing {attr!r}); "
                                 f"got {type(barrier).__name__}")
        n, m = model.state_dim, model.control_dim
        u_low = np.asarray(model.u_low, dtype=float)
        u_high = np.asarray(model.u_high, dtype=float)
        if u_low.shape != (m,) or u_high.shape != (m,) or not np.all(u_low < u_high):
            raise ValueError(f"model input bounds must be finite with u_low < u_high, shape "
                             f"({m},); got {u_low} and {u_high}")
        if not np.all(np.isfinite(u_low)) or not np.all(np.isfinite(u_high)):
            raise ValueError("the CBF-QP needs finite input bounds; clip the model's u_low/u_high")
        k = len(barrier.names)
        if k == 0:
            raise ValueError("barrier has no rows (names is empty)")
        if cfg.heading_index is not None and not 0 <= cfg.heading_index < n:
            raise ValueError(f"heading_index must be a state index in [0, {n}), got "
                             f"{cfg.heading_index}")
        self.model, self.barrier = model, barrier
        self.names = tuple(barrier.names)
        self._mid = 0.5 * (u_high + u_low)
        self._half = 0.5 * (u_high - u_low)
        self.W = _weight_matrix(cfg.weight, self._half)
        self._Wn = self._half[:, None] * self.W * self._half[None, :]
        self._Wn = self._Wn / np.max(np.abs(np.diag(self._Wn)))
        self._u_low, self._u_high = u_low, u_high
        self.heading = cfg.heading_index if cfg.heading_index is not None else detect_heading(
            model, position_index(model, barrier))
        plain = structure(model, barrier, 0.0, None, cfg.relative_degree)
        if cfg.lookahead == "auto":
            use = (plain.position_only and self.heading is not None and plain.dead_inputs
                   and len(position_index(model, barrier)) == 2)
            deg = int(plain.degree.max())
            self.lookahead = float(cfg.auto_lookahead[deg - 1]) if use else 0.0
        else:
            self.lookahead = float(cfg.lookahead)
        st = plain if self.lookahead == 0 else structure(
            model, barrier, self.lookahead, self.heading, cfg.relative_degree)
        self.degree = st.degree
        self.dead_inputs = st.dead_inputs
        self._rows = build_rows(model, barrier, gain=cfg.gain, hocbf_gains=cfg.hocbf_gains,
                                lookahead=self.lookahead, heading=self.heading,
                                margin=cfg.margin, degree=st.degree)
        need = max(k, cfg.capacity)
        qp = self._qp
        if qp is None or qp.K < need or qp.m != m or not np.array_equal(qp.W, self._Wn):
            self._qp = ClarabelQP(need, self._Wn, cfg.max_iter)
        controls = tuple(getattr(model, "control_names", [f"u{j}" for j in range(m)]))
        self._bound_names = tuple(f"{c}_max" for c in controls) + tuple(
            f"{c}_min" for c in controls)
        self._n, self._m = n, m
        self._all_rows = not np.isfinite(cfg.max_range)

    @property
    def normalised_weight(self) -> np.ndarray:
        """The cost matrix of the QP in the normalised input (``D W D``, scaled to 1)."""
        return self._Wn.copy()

    @property
    def capacity(self) -> int:
        """Rows of the solver's fixed sparsity pattern."""
        return self._qp.K

    def cbf_rows(self, x) -> CBFRows:
        """The CBF condition ``A u + b >= 0`` at ``x`` in physical units (all rows)."""
        return self._rows.rows(self._check_state(x))

    def _check_state(self, x) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self._n,) or not np.all(np.isfinite(x)):
            raise ValueError(f"state must be a finite array of shape ({self._n},), got "
                             f"{x.shape} {x if x.size < 10 else ''}")
        return x

    # -- the filter ---------------------------------------------------------------------
    def filter(self, x, u_nom) -> FilterResult:
        """Filter ``u_nom`` (physical units) at state ``x``."""
        t0 = time.perf_counter()
        x = np.asarray(x, dtype=float)
        u_nom = np.asarray(u_nom, dtype=float)
        if x.shape != (self._n,) or not np.isfinite(x).all():
            raise ValueError(f"state must be a finite array of shape ({self._n},), got "
                             f"shape {x.shape}")
        if u_nom.shape != (self._m,) or not np.isfinite(u_nom).all():
            raise ValueError(f"u_nom must be a finite array of shape ({self._m},), got "
                             f"shape {u_nom.shape}")
        cfg = self.config
        rows = self._rows
        rows.evaluate(x)
        h, A, b = rows.h, rows.A, rows.b
        min_h = float(h.min())
        out = None if self._all_rows else h > cfg.max_range     # rows left out of the QP
        if cfg.passthrough and (u_nom >= self._u_low).all() and (u_nom <= self._u_high).all():
            margins = A @ u_nom + b
            if (margins >= 0.0).all() if out is None else (margins[~out] >= 0.0).all():
                return FilterResult(u_nom.copy(), "passthrough", 0.0, (), min_h,
                                    time.perf_counter() - t0, False)
        # Normalised input y = (u - mid) / half; row i: G_i y + r_i >= 0 with |G_i| = 1.
        G = A * self._half
        r = A @ self._mid + b
        norm = np.sqrt(np.einsum("ij,ij->i", G, G))
        # Rows that hold for every input in the box (min over the box = r - |G|_1 >= 0)
        # cannot bind; they are padded out, which leaves the solution unchanged.
        implied = r - np.abs(G).sum(axis=1) >= 0.0
        if implied.any():
            out = implied if out is None else out | implied
        inv = 1.0 / np.maximum(norm, 1e-9)
        G *= inv[:, None]
        r *= inv
        if out is not None:
            G[out] = 0.0
            r[out] = 1.0
        y_nom = np.clip((u_nom - self._mid) / self._half, -1e3, 1e3)
        qp = self._qp
        sol = qp.solve(G, r, 1.0 if cfg.slack else 0.0, y_nom, cfg.slack_penalty)
        y = None
        if sol.ok:
            y = np.clip(sol.y, -1.0, 1.0)
            status = "solved"
            if -(G @ y + r).min() > _FEAS_TOL:
                status = "relaxed" if cfg.slack else "infeasible"
                if not cfg.slack:
                    y = None
        else:
            status = "infeasible" if (sol.infeasible and not cfg.slack) else "solver_error"
        if y is None:
            fb = qp.solve(G, r, 1.0, y_nom, cfg.fallback_penalty)
            if fb.ok:
                y = np.clip(fb.y, -1.0, 1.0)
                if status == "solver_error" and -(G @ y + r).min() <= _FEAS_TOL:
                    status = "solved"        # exact penalty: the QP's own solution
            else:
                status = "solver_error"
                y = self._vertex_fallback(G, r)
        u = np.clip(self._mid + self._half * y, self._u_low, self._u_high)
        scaled = G @ y + r
        slack = 0.0
        if status != "solved":
            margins = A @ u + b
            slack = float(max(0.0, -(margins.min() if out is None else margins[~out].min())))
        names = self.names
        act = [names[i] for i in np.flatnonzero(scaled <= _ACTIVE_TOL)]
        if (np.abs(y) >= 1.0 - _ACTIVE_TOL).any():
            bn = self._bound_names
            act += [bn[j] for j in np.flatnonzero(y >= 1.0 - _ACTIVE_TOL)]
            act += [bn[self._m + j] for j in np.flatnonzero(y <= -1.0 + _ACTIVE_TOL)]
        intervened = status != "solved" or slack > 0.0 or \
            bool(np.abs(y - y_nom).max() > _MOVE_TOL)
        return FilterResult(u, status, slack, tuple(act), min_h, time.perf_counter() - t0,
                            intervened)

    def _vertex_fallback(self, Gs: np.ndarray, rs: np.ndarray) -> np.ndarray:
        """Best box vertex (or the centre) by worst scaled margin; used if Clarabel fails."""
        m = self._m
        if m <= 8:
            grid = np.array(np.meshgrid(*[[-1.0, 1.0]] * m, indexing="ij")).reshape(m, -1).T
            cands = np.vstack([np.zeros((1, m)), grid])
        else:
            cands = np.zeros((1, m))
        if len(rs) == 0:
            return cands[0]
        worst = np.min(cands @ Gs.T + rs, axis=1)
        return cands[int(np.argmax(worst))]


# -- controllers --------------------------------------------------------------------------

def _default_gain(env) -> dict[str, float]:
    """gamma matching the environment's discrete decay alpha0 over one step dt."""
    base = env.unwrapped
    alpha0 = getattr(base, "alpha0", None)
    dt = getattr(base.model, "dt", None)
    if alpha0 is None or dt is None:
        return {}
    return {"gain": -math.log(1.0 - float(alpha0)) / float(dt)}


class _FilteredController:
    """Shared part: reads the episode's model and barrier, keeps one filter up to date."""

    def __init__(self, env, model=None, config: CBFQPConfig | None = None,
                 **overrides: Any) -> None:
        self.env = env
        if model is not None and not (callable(model) or hasattr(model, "f_sym")):
            raise ValueError("model must be a ControlAffineModel, a callable mapping the "
                             "environment's model to one, or None (the exact model)")
        self._model_override = model
        defaults = _default_gain(env) if config is None else {}
        defaults.update(overrides)
        self.config = _configure(config, defaults)
        self.filter: CBFQPFilter | None = None
        self._for: tuple[Any, Any] | None = None
        self.last_result: FilterResult | None = None

    def filter_model(self):
        """The model the filter uses this episode (the exact one unless overridden)."""
        exact = self.env.unwrapped.model
        mo = self._model_override
        if mo is None:
            return exact
        if hasattr(mo, "f_sym"):
            return mo
        return mo(exact)

    def _refresh(self) -> CBFQPFilter:
        base = self.env.unwrapped
        key = (base.model, base.barrier)
        if self._for is None or key[0] is not self._for[0] or key[1] is not self._for[1]:
            model = self.filter_model()
            if self.filter is None:
                self.filter = CBFQPFilter(model, base.barrier, self.config)
            else:
                self.filter.rebind(model, base.barrier)
            self._for = key
        return self.filter

    def reset(self, seed: int | None = None) -> None:
        self.last_result = None
        self._refresh()

    def _filtered_action(self, info: dict, u_nom: np.ndarray) -> np.ndarray:
        flt = self._refresh()
        res = flt.filter(np.asarray(info["state"], dtype=float), u_nom)
        self.last_result = res
        return np.asarray(self.env.unwrapped.control_to_action(res.action), dtype=np.float32)


class CBFQPController(_FilteredController):
    """``cbf_qp``: the environment's nominal controller filtered by :class:`CBFQPFilter`.

    Args:
        env: a safenav environment (reads ``env.unwrapped.model``, ``.barrier`` and
            ``.alpha0`` — re-read whenever the episode's objects change).
        model: the filter's model: None (the exact episode model), a model, or a callable
            ``exact_model -> model`` (e.g. ``lambda m: m.with_params(current=(0, 0))`` for
            a filter that does not know the current). The nominal controller is unchanged.
        nominal: a controller with ``control(x) -> u`` (default: ``make_nominal(env)``).
        config / overrides: :class:`CBFQPConfig`; ``gain`` defaults to
            ``-ln(1 - alpha0) / dt``.
    """

    def __init__(self, env, model=None, nominal=None, config: CBFQPConfig | None = None,
                 **overrides: Any) -> None:
        super().__init__(env, model, config, **overrides)
        if nominal is None:
            from controllers.nominal import make_nominal

            nominal = make_nominal(env)
        if not hasattr(nominal, "control"):
            raise ValueError("nominal must have control(x) -> physical u")
        self.nominal = nominal

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        if hasattr(self.nominal, "reset"):
            self.nominal.reset(seed=seed)

    def act(self, obs, info) -> np.ndarray:
        u_nom = np.asarray(self.nominal.control(np.asarray(info["state"], dtype=float)),
                           dtype=float)
        return self._filtered_action(info, u_nom)


class ShieldedController(_FilteredController):
    """``shielded``: the CBF-QP filter over any controller's action.

    ``inner.act(obs, info)`` (normalised) -> ``env.action_to_control`` -> filter ->
    ``control_to_action``. ``inner`` may also be a registered controller name.
    """

    def __init__(self, env, inner, model=None, config: CBFQPConfig | None = None,
                 **overrides: Any) -> None:
        if isinstance(inner, str):
            import controllers

            inner = controllers.make(inner, env)
        if not (hasattr(inner, "act") and hasattr(inner, "reset")):
            raise ValueError("inner must be a controller with reset(seed) and act(obs, info)")
        super().__init__(env, model, config, **overrides)
        self.inner = inner

    def reset(self, seed: int | None = None) -> None:
        super().reset(seed)
        self.inner.reset(seed=seed)

    def act(self, obs, info) -> np.ndarray:
        a = np.asarray(self.inner.act(obs, info), dtype=float)
        u_inner = np.asarray(self.env.unwrapped.action_to_control(a), dtype=float)
        return self._filtered_action(info, u_inner)


def make_cbf_qp(env, **config: Any) -> CBFQPController:
    """Registry entry ``cbf_qp`` (keywords as :class:`CBFQPController`)."""
    return CBFQPController(env, **config)


def make_shielded(env, inner=None, **config: Any) -> ShieldedController:
    """Registry entry ``shielded``: ``controllers.make("shielded", env, inner=controller)``."""
    if inner is None:
        raise ValueError("shielded needs inner=<controller or registered name>")
    return ShieldedController(env, inner, **config)

