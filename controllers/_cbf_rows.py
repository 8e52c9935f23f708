"""CBF-condition rows ``a_i(x) . u + b_i(x) >= 0`` from a model and a barrier (CasADi).

Everything here is derived generically from ``barrier.h_all_sym`` and
``model.f_sym`` / ``model.g_sym``; nothing depends on which environment published them.
:func:`build_rows` differentiates once (per model and barrier object) and compiles the
result into one CasADi function evaluated through its zero-copy buffer interface
(~1 µs per call, against ~20 µs for an ordinary CasADi call from Python).

Per barrier row ``i`` (after an optional look-ahead, see below), with ``h_i`` the barrier
the filter enforces:

- relative degree 1 (``L_g h_i`` not identically zero)::

      a_i = L_g h_i,       b_i = L_f h_i + gamma h_i

  i.e. ``hdot_i + gamma h_i >= 0``;
- relative degree 2 (``L_g h_i == 0``, ``L_g L_f h_i`` not identically zero): the
  higher-order (exponential) CBF of Xiao & Belta (2019) / Nguyen & Sreenath (2016),
  ``psi_1 = hdot_i + k1 h_i`` and ``psi_1dot + k2 psi_1 >= 0``, i.e.::

      a_i = L_g L_f h_i,   b_i = L_f^2 h_i + (k1 + k2) L_f h_i + k1 k2 h_i

Relative degree is detected per row numerically: the Lie derivative ``L_g h_i`` is
evaluated at a fixed set of sample states; a row whose coefficients are exactly zero at
all of them (the models write structural zeros as ``0 * x``, which evaluates to 0.0) has
relative degree >= 2. Degree 3 and above raise ``ValueError``.

Look-ahead point. A unicycle's position barrier has relative degree 1 in speed only
(``L_g h = [grad h . (cos th, sin th), 0]``): the filter could brake but never steer.
The AUV's has relative degree 2 in surge force only. With a look-ahead distance ``L > 0``
the filter enforces instead

    h_L(x) = h(x with p replaced by p + L (cos th, sin th)) - L,

where ``th`` is the model's heading. Because every NavBarrier row is 1-Lipschitz in the
position (a distance or a unit-normal half-space), ``h(p) >= h(p_L) - |p - p_L| = h_L``:
keeping ``h_L >= 0`` keeps ``h >= 0`` (the obstacle radii are grown by ``L`` around a point
``L`` ahead). The yaw input now enters at the same relative degree (``L omega`` moves the
point sideways, resp. ``L rdot`` accelerates it sideways). The price is conservatism of
at most ``2 L`` (heading straight at an obstacle; none when heading away). For a barrier
that is not 1-Lipschitz in the position the implication does not hold; set
``lookahead=0`` for such barriers.

The heading is auto-detected as the unique state on which the position's velocity
``(f + g u)[p]`` depends non-linearly with a non-zero second derivative (``v cos th`` of a
unicycle, ``u cos psi - v sin psi`` of the AUV); pass ``heading_index`` to set it.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

__all__ = ["CBFRows", "RowFunction", "build_rows", "detect_heading", "structure"]

_N_SAMPLES = 8


def _samples(n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Fixed sample states and inputs for the numerical structure tests."""
    rng = np.random.default_rng(20250117)
    return rng.normal(0.0, 2.0, (_N_SAMPLES, n)), rng.normal(0.0, 1.0, (_N_SAMPLES, m))


def _eval_samples(fn: ca.Function, xs: np.ndarray, us: np.ndarray | None = None) -> np.ndarray:
    """Stack ``fn`` evaluated at each sample; NaNs (e.g. at a singular point) read as 0."""
    out = []
    for k in range(len(xs)):
        args = [xs[k]] if us is None else [xs[k], us[k]]
        out.append(np.asarray(fn(*args), dtype=float))
    return np.nan_to_num(np.stack(out), nan=0.0)


def position_index(model, barrier) -> tuple[int, ...]:
    """The state components a barrier treats as the position (barrier first, then model)."""
    return tuple(getattr(barrier, "position_index", getattr(model, "position_index", ())))


def detect_heading(model, pos: tuple[int, ...]) -> int | None:
    """The unique state on which the position velocity depends with non-zero curvature."""
    if len(pos) != 2:
        return None
    n, m = model.state_dim, model.control_dim
    x = ca.SX.sym("x", n)
    u = ca.SX.sym("u", m)
    pdot = (model.f_sym(x) + ca.mtimes(model.g_sym(x), u))[list(pos)]
    xs, us = _samples(n, m)
    found = []
    for i in range(n):
        if i in pos:
            continue
        d2 = ca.jacobian(ca.jacobian(pdot, x[i]), x[i])
        if np.any(_eval_samples(ca.Function("d2", [x, u], [d2]), xs, us) != 0.0):
            found.append(i)
    return found[0] if len(found) == 1 else None


def _lie(h, x, f, g):
    J = ca.jacobian(h, x)
    return ca.mtimes(J, f), ca.mtimes(J, g)


def _cbf_expression(model, barrier, lookahead: float, heading: int | None, margin: float):
    """Symbolic state, true barrier and the barrier the filter enforces (look-ahead, margin)."""
    n = model.state_dim
    x = ca.SX.sym("x", n)
    h_true = barrier.h_all_sym(x)
    if lookahead > 0:
        pos = position_index(model, barrier)
        if heading is None or len(pos) != 2:
            raise ValueError(
                "a look-ahead point needs a 2-D position and a heading state; this model "
                f"has position_index={pos} and no detectable heading: pass heading_index= "
                "or set lookahead=0"
            )
        comps = [x[i] for i in range(n)]
        comps[pos[0]] = x[pos[0]] + lookahead * ca.cos(x[heading])
        comps[pos[1]] = x[pos[1]] + lookahead * ca.sin(x[heading])
        h_cbf = barrier.h_all_sym(ca.vertcat(*comps)) - lookahead
    else:
        h_cbf = h_true
    return x, h_true, h_cbf - margin


@dataclass(frozen=True)
class Structure:
    """Result of the numerical structure analysis of a (model, barrier, look-ahead)."""

    degree: np.ndarray
    """Relative degree of every barrier row, ``(k,)`` ints in {1, 2}."""
    dead_inputs: tuple[int, ...]
    """Inputs that appear in no row at that row's relative degree (under-actuation)."""
    position_only: bool
    """The barrier depends on the state only through its position components."""


def structure(model, barrier, lookahead: float = 0.0, heading: int | None = None,
              forced_degree: int | None = None) -> Structure:
    """Relative degree per row and the inputs that no row can use (numerical test)."""
    x, h_true, h = _cbf_expression(model, barrier, lookahead, heading, 0.0)
    f, g = model.f_sym(x), model.g_sym(x)
    Lf, Lg = _lie(h, x, f, g)
    _, LgLf = _lie(Lf, x, f, g)
    xs, _ = _samples(model.state_dim, model.control_dim)
    lg = np.abs(_eval_samples(ca.Function("Lg", [x], [Lg]), xs))          # (S, k, m)
    lglf = np.abs(_eval_samples(ca.Function("LgLf", [x], [LgLf]), xs))
    k = lg.shape[1]
    if forced_degree is None:
        degree = np.where(lg.max(axis=(0, 2)) > 0.0, 1, 2)
        bad = [barrier.names[i] for i in range(k)
               if degree[i] == 2 and not lglf[:, i].max() > 0.0]
        if bad:
            raise ValueError(
                f"barrier rows {bad} have relative degree > 2 for {type(model).__name__} "
                "(L_g h = L_g L_f h = 0 at every sample state); the CBF-QP handles degrees "
                "1 and 2: rewrite the barrier or extend it with a higher-order term"
            )
    else:
        degree = np.full(k, int(forced_degree))
    coeff = np.where(degree[None, :, None] == 1, lg, lglf).max(axis=0)    # (k, m)
    dead = tuple(int(j) for j in np.flatnonzero(~np.any(coeff > 0.0, axis=0))) if k else ()
    pos = position_index(model, barrier)
    others = [i for i in range(model.state_dim) if i not in pos]
    jac = np.abs(_eval_samples(ca.Function("J", [x], [ca.jacobian(h_true, x)]), xs))
    position_only = bool(len(pos) > 0 and not np.any(jac[:, :, others] > 0.0))
    return Structure(degree, dead, position_only)


@dataclass(frozen=True)
class CBFRows:
    """The CBF condition at one state: ``A u + b >= 0`` row-wise (physical units)."""

    A: np.ndarray
    """``(k, m)`` input coefficients."""
    b: np.ndarray
    """``(k,)`` offsets."""
    h: np.ndarray
    """``(k,)`` true barrier values ``h_i(x)`` (before look-ahead and margin)."""
    h_cbf: np.ndarray
    """``(k,)`` values of the barrier the filter enforces (look-ahead, margin)."""


class RowFunction:
    """Compiled ``x -> (h, h_cbf, A, b)`` for one model and barrier, evaluated via buffers."""

    def __init__(self, fn: ca.Function, k: int, m: int, n: int, degree: np.ndarray) -> None:
        self.k, self.m, self.n = k, m, n
        self.degree = degree
        self._fn = fn
        self._x = np.zeros(n)
        self._out = np.zeros(k * (3 + m))
        self._buf, self._trigger = fn.buffer()
        self._buf.set_arg(0, memoryview(self._x))
        self._buf.set_res(0, memoryview(self._out))
        self.h = self._out[:k]
        self.h_cbf = self._out[k:2 * k]
        self.A = self._out[2 * k:2 * k + k * m].reshape((k, m), order="F")
        self.b = self._out[2 * k + k * m:]

    def evaluate(self, x: np.ndarray) -> None:
        """Refresh the views ``h, h_cbf, A, b`` for state ``x`` (no allocation)."""
        self._x[:] = x
        self._trigger()

    def rows(self, x) -> CBFRows:
        """A copy of the rows at ``x``."""
        self.evaluate(np.asarray(x, dtype=float))
        return CBFRows(self.A.copy(), self.b.copy(), self.h.copy(), self.h_cbf.copy())


def build_rows(model, barrier, *, gain: float, hocbf_gains: tuple[float, float],
               lookahead: float, heading: int | None, margin: float,
               degree: np.ndarray) -> RowFunction:
    """Differentiate and compile the CBF rows (see the module docstring)."""
    x, h_true, h = _cbf_expression(model, barrier, lookahead, heading, margin)
    f, g = model.f_sym(x), model.g_sym(x)
    Lf, Lg = _lie(h, x, f, g)
    k1, k2 = hocbf_gains
    k = int(h.shape[0])
    m = model.control_dim
    need2 = bool(np.any(degree == 2))
    if need2:
        Lf2, LgLf = _lie(Lf, x, f, g)
    a_rows, b_rows = [], []
    for i in range(k):
        if degree[i] == 1:
            a_rows.append(Lg[i, :])
            b_rows.append(Lf[i] + gain * h[i])
        else:
            a_rows.append(LgLf[i, :])
            b_rows.append(Lf2[i] + (k1 + k2) * Lf[i] + k1 * k2 * h[i])
    A = ca.vertcat(*a_rows) if k else ca.SX(0, m)
    b = ca.vertcat(*b_rows) if k else ca.SX(0, 1)
    out = ca.vertcat(h_true, h, ca.vec(A), b)
    fn = ca.Function("cbf_rows", [x], [ca.densify(out)])
    return RowFunction(fn, k, m, model.state_dim, np.asarray(degree))
