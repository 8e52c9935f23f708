"""The restricted ("do-no-harm") policy-gradient direction, Eq. (3) of DESIGN.md §1.

Given the safety gradient ``g1 = grad J1`` and the task gradient ``g2 = grad J2`` over the
actor's parameters, the restricted direction solves

    max_e   e . g2
    s.t.    e . g1 >= delta * ||e|| * ||g1||        (delta = 0: Eq. (3); delta > 0: the
            ||e|| <= ||g2||                          "gradient enhancement" cos(e, g1) >= delta)

for ``0 <= delta < 1`` (``delta = 1`` would leave a single ray, a feasible set with no
interior, on which an interior-point method fails). Both constraints are second-order
cones, so the problem is convex and solved exactly. Its optimum lies in ``span{g1, g2}``:
a component orthogonal to the span changes neither ``e . g2`` nor ``e . g1`` and only uses
up the norm budget (and, for delta > 0, tightens the cone). With an orthonormal basis
``Q = [u1, u_perp]`` of the span (Gram-Schmidt, ``u1`` along ``g1``) and ``e = ||g2|| Q z``
the problem becomes two-dimensional:

    max_z   b . z       s.t.   a . z >= c ||z||,   ||z|| <= 1,

with ``a = Q^T g1 / ||g1||``, ``b = Q^T g2 / ||g2||`` (unit vectors) and ``c = delta * ||a||``
(``= delta``). That problem is built once with cvxpy DPP parameters and re-solved with
Clarabel (``warm_start=False``: warm-started solves failed in development tests); each
solve writes ``b`` into cvxpy's compiled problem (:class:`_Reduced`). cvxpy never sees the
full parameter vector.

Degenerate inputs have fixed, documented results (no solver call):

- ``g2 = 0``: ``e = 0`` (nothing to improve);
- ``g1 = 0``: ``e = g2`` (no safety information, hence no restriction);
- ``g2 = c g1`` with ``c > 0`` (parallel): ``e = g2``;
- ``g2 = c g1`` with ``c < 0`` (antiparallel): ``e = 0``. (For ``delta = 0`` every ``e``
  orthogonal to ``g1`` with ``||e|| <= ||g2||`` is optimal, with value 0; ``e = 0`` is the
  one that commits to no arbitrary direction.)
- NaN or inf anywhere, a shape mismatch, or ``delta`` outside ``[0, 1)``: ``ValueError``.

"Parallel" means ``sin(g1, g2) <= 1e-7`` (``PARALLEL_SIN_TOL``). Treating such a pair as
exactly parallel moves ``e`` by at most ``1e-7 ||g2||``. Treating a nearly antiparallel
pair as antiparallel is a choice, not an approximation: there (delta = 0) the exact
optimum is a full-length step orthogonal to ``g1``, its direction set by the residual of
``g2`` off the ``g1`` axis, with objective value at most ``1e-7 ||g2||^2``; ``e = 0`` is
returned instead. (Closer to antiparallel than that the interior-point method cannot
resolve so small an objective either; the exact solution jumps from full length to 0 at
exact antiparallelism.)

The closed form (:func:`restricted_direction_closed_form`) is the reference the solver is
tested against: if ``cos(g1, g2) >= delta``, ``e = g2``; otherwise
``e = ||g2|| (delta u1 + sqrt(1 - delta^2) u_perp)`` with ``u_perp`` the unit component of
``g2`` orthogonal to ``g1``, unless that gives ``e . g2 < 0``, in which case ``e = 0``.

:func:`preconditioned_restricted_step` solves Eq. (3) in the metric of a diagonal
preconditioner ``P`` (e.g. RMSprop's ``1 / (sqrt(v) + eps)``): with ``S = P^{1/2}``,
``z = restricted_direction(S g1, S g2)`` and ``step = S z``, so that
``step . g1 = z . (S g1) >= 0`` holds for the step actually applied. An optimiser with
momentum (Adam) would change the direction again and break that; do not hand ``e`` to one.

The solver cache is module-level state; these functions are not thread-safe.
"""

from __future__ import annotations

import math
import warnings
from typing import NamedTuple

import cvxpy as cp
import numpy as np

__all__ = [
    "CLARABEL_SETTINGS",
    "DEFAULT_TOLERANCES",
    "PARALLEL_SIN_TOL",
    "REDUCED_ACCURACY",
    "PreconditionedStep",
    "RestrictedResult",
    "RestrictedSolveError",
    "dot",
    "norm",
    "preconditioned_restricted_step",
    "restricted_direction",
    "restricted_direction_closed_form",
]

PARALLEL_SIN_TOL = 1e-7
"""Below this sine of the angle between g1 and g2 the pair is treated as (anti)parallel."""

_ON_FAILURE = ("raise", "closed_form")


# Inner products and norms of long vectors go through einsum, not BLAS: on a busy 2-core
# machine multithreaded OpenBLAS ddot took ~8 ms (CPU) for 7e4 elements against ~25 us
# for einsum's single-threaded loop (measured), which alone would break the 2 ms budget.
def dot(x: np.ndarray, y: np.ndarray) -> float:
    """``x . y`` of 1-D float arrays without BLAS (see above)."""
    return float(np.einsum("i,i->", x, y))


def norm(x: np.ndarray) -> float:
    """``||x||_2`` of a 1-D float array without BLAS."""
    return math.sqrt(dot(x, x))


class RestrictedResult(NamedTuple):
    """The solution of Eq. (3) and its diagnostics."""

    e: np.ndarray
    """The restricted direction, same shape and float64."""
    active: bool
    """True when the safety constraint binds, i.e. ``cos(g1, g2) < delta`` (then ``e != g2``)."""
    cos_e_g1: float
    """cos(e, g1); NaN when e = 0 or g1 = 0."""
    cos_g1_g2: float
    """cos(g1, g2); NaN when either is 0."""
    norm_ratio: float
    """||e|| / ||g2||; NaN when g2 = 0."""
    status: str
    """cvxpy's status ("optimal", "optimal_inaccurate", either with ":default_tolerances"
    when Clarabel's defaults were needed), "degenerate:<case>", or
    "fallback_closed_form:<status>"."""


class PreconditionedStep(NamedTuple):
    """A restricted step in the metric of a diagonal preconditioner."""

    step: np.ndarray
    """The parameter step ``P^{1/2} z`` (to be scaled by the learning rate and added)."""
    restricted: RestrictedResult
    """Eq. (3) solved on ``(P^{1/2} g1, P^{1/2} g2)``; its ``e`` is ``z``."""


class RestrictedSolveError(RuntimeError):
    """Clarabel did not return an optimal solution of the (always feasible) reduced problem."""


def _check_inputs(g1, g2, delta: float) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    """Validate; return float64 ``g1, g2``, ``delta`` and the norms ``||g1||, ||g2||``."""
    g1 = np.asarray(g1, dtype=np.float64)
    g2 = np.asarray(g2, dtype=np.float64)
    if g1.ndim != 1 or g2.ndim != 1:
        raise ValueError(
            f"g1 and g2 must be 1-D (flattened gradients); got shapes {g1.shape} and {g2.shape}"
        )
    if g1.shape != g2.shape:
        raise ValueError(f"g1 and g2 must have the same shape; got {g1.shape} and {g2.shape}")
    if g1.size == 0:
        raise ValueError("g1 and g2 must be non-empty")
    delta = float(delta)
    if not (0.0 <= delta < 1.0):
        raise ValueError(f"delta must lie in [0, 1) (cos(e, g1) >= delta); got {delta}")
    # A NaN or inf element makes the norm NaN or inf, so the elementwise check is only paid
    # for when something is wrong.
    n1, n2 = norm(g1), norm(g2)
    for name, g, n in (("g1", g1, n1), ("g2", g2, n2)):
        if not math.isfinite(n):
            if not np.all(np.isfinite(g)):
                raise ValueError(f"{name} contains NaN or inf")
            raise ValueError(f"the norm of {name} overflows float64; rescale the gradients")
    return g1, g2, delta, n1, n2


def _cos(x: np.ndarray, y: np.ndarray, nx: float, ny: float) -> float:
    if nx == 0.0 or ny == 0.0:
        return math.nan
    return float(np.clip(dot(x, y) / (nx * ny), -1.0, 1.0))


def _result(e, g1, g2, n1, n2, active, status) -> RestrictedResult:
    ne = norm(e)
    return RestrictedResult(
        e=e,
        active=bool(active),
        cos_e_g1=_cos(e, g1, ne, n1),
        cos_g1_g2=_cos(g1, g2, n1, n2),
        norm_ratio=ne / n2 if n2 > 0.0 else math.nan,
        status=status,
    )


class _Span(NamedTuple):
    """g1 and g2 in the orthonormal basis ``Q = [u1, u_perp]`` of their span, with ``u1 =
    g1 / ||g1||`` and ``u_perp = (g2 - (u1 . g2) u1) / ||.||``. Unless g1 and g2 are close to
    (anti)parallel, only scalars are kept and ``Q z`` is formed as a combination of g1 and
    g2 (at ~1e5 parameters each temporary array costs about as much as the whole
    2-variable solve). Close to (anti)parallel that combination would cancel
    catastrophically (its coefficients grow like 1 / sin(g1, g2)), so ``u_perp`` is formed
    explicitly, by Gram-Schmidt with re-orthogonalisation."""

    n1: float
    n2: float
    d12: float  # g1 . g2
    nw: float  # ||g2 - (u1 . g2) u1|| = ||g2|| sin(g1, g2); 0.0 when (anti)parallel
    b: np.ndarray  # Q^T g2 / ||g2|| = (cos(g1, g2), sin(g1, g2)), a unit 2-vector
    u_perp: np.ndarray | None  # formed only near (anti)parallel

    @property
    def parallel(self) -> bool:
        return self.nw == 0.0

    def embed(self, g1: np.ndarray, g2: np.ndarray, z: np.ndarray) -> np.ndarray:
        """``Q z`` (scaled by the caller) as a full vector."""
        if self.u_perp is not None:
            out = np.multiply(g1, z[0] / self.n1)
            out += z[1] * self.u_perp
            return out
        beta = z[1] / self.nw
        out = np.multiply(g1, z[0] / self.n1 - beta * self.d12 / (self.n1 * self.n1))
        out += beta * g2
        return out


# At or below this 1 - |cos(g1, g2)| (sin <~ 0.014) u_perp is formed explicitly: the scalar
# identity sin^2 = 1 - cos^2 and the scalar combination above both lose digits as 1 / sin.
_NEAR_PARALLEL = 1e-4


def _span(g1: np.ndarray, g2: np.ndarray, n1: float, n2: float) -> _Span:
    d12 = dot(g1, g2)
    cos12 = float(np.clip(d12 / (n1 * n2), -1.0, 1.0))
    u_perp = None
    if 1.0 - abs(cos12) > _NEAR_PARALLEL:
        sin12 = math.sqrt((1.0 - cos12) * (1.0 + cos12))
    else:
        u1 = g1 / n1
        w = g2 - dot(u1, g2) * u1
        w -= dot(u1, w) * u1  # second Gram-Schmidt pass: orthogonal to working precision
        nw = norm(w)
        sin12 = min(nw / n2, 1.0)
        cos12 = math.copysign(math.sqrt((1.0 - sin12) * (1.0 + sin12)), cos12)
        if sin12 > PARALLEL_SIN_TOL:
            u_perp = w / nw
    if sin12 <= PARALLEL_SIN_TOL:
        return _Span(n1, n2, d12, 0.0, np.array([math.copysign(1.0, cos12), 0.0]), None)
    return _Span(n1, n2, d12, n2 * sin12, np.array([cos12, sin12]), u_perp)


def _degenerate(g1, g2, n1, n2) -> RestrictedResult | None:
    if n2 == 0.0:
        return _result(np.zeros_like(g2), g1, g2, n1, n2, False, "degenerate:g2_zero")
    if n1 == 0.0:
        return _result(g2.copy(), g1, g2, n1, n2, False, "degenerate:g1_zero")
    return None


def _parallel(g1, g2, n1, n2, cos12: float) -> RestrictedResult:
    if cos12 > 0.0:
        return _result(g2.copy(), g1, g2, n1, n2, False, "degenerate:parallel")
    return _result(np.zeros_like(g2), g1, g2, n1, n2, True, "degenerate:antiparallel")


def restricted_direction_closed_form(g1, g2, delta: float = 0.0) -> np.ndarray:
    """Reference solution of Eq. (3) (see the module docstring for the formula and the
    degenerate cases), written independently of the solver path: explicit Gram-Schmidt
    vectors, nothing shared but input validation and dot/norm. Returns ``e`` as float64."""
    g1, g2, delta, n1, n2 = _check_inputs(g1, g2, delta)
    if n2 == 0.0:
        return np.zeros_like(g2)
    if n1 == 0.0:
        return g2.copy()
    u1 = g1 / n1
    w = g2 - dot(u1, g2) * u1
    w -= dot(u1, w) * u1
    nw = norm(w)
    if nw <= PARALLEL_SIN_TOL * n2:
        return g2.copy() if dot(u1, g2) > 0.0 else np.zeros_like(g2)
    if dot(u1, g2) >= delta * n2:
        return g2.copy()
    e = n2 * (delta * u1 + math.sqrt(1.0 - delta * delta) * (w / nw))
    if dot(e, g2) < 0.0:
        return np.zeros_like(g2)
    return e


# Why tight tolerances: the objective is linear on a ball, so it is flat to second order
# along the ball's boundary and an interior-point gap of eps leaves z off by ~sqrt(eps).
# Clarabel's default 1e-8 therefore gives only ~1e-5 agreement with the closed form; a gap
# of 1e-13 gives ~1e-8 (measured max 1e-7 over 1200 random cases, delta from 0 to 0.999).
# That close to machine precision Clarabel sometimes stalls (InsufficientProgress) and falls
# back to its "reduced" tolerances, set here to its default full-accuracy 1e-8; cvxpy then
# reports "optimal_inaccurate", which is accepted and passed on in the status. Where that
# happens most is near degenerate complementarity: cos(g1, g2) within ~1e-5 of delta, so
# that the cone constraint is just binding with a multiplier near 0; there the direction
# agrees with the closed form only to REDUCED_ACCURACY of ||g2||, against 1e-6 for
# "optimal" (`test_near_degenerate_accuracy` checks both bounds). Feasibility, and so
# e . g1 >= 0, is restored to rounding whatever the status (`_make_feasible`). Such solves
# are rare in training (count the `restricted_status` column of a run's log.csv).
# A stricter reduced tolerance (1e-10) made ~1% of solves fail outright. If the tight
# settings fail, Clarabel's defaults are tried and the status says so
# (":default_tolerances"; the tests hold such solves to 1e-3 of ||g2||).
CLARABEL_SETTINGS = {
    "tol_gap_abs": 1e-13,
    "tol_gap_rel": 1e-13,
    "tol_feas": 1e-12,
    "tol_ktratio": 1e-11,
    "reduced_tol_gap_abs": 1e-8,
    "reduced_tol_gap_rel": 1e-8,
    "reduced_tol_feas": 1e-8,
    "reduced_tol_ktratio": 1e-8,
    "max_iter": 100,
}
_ACCEPTED = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
REDUCED_ACCURACY = 2e-5
"""Bound on ``||e - e*|| / ||g2||`` for an "optimal_inaccurate" solve (see the comment above)."""
DEFAULT_TOLERANCES = ":default_tolerances"
"""Status suffix of a solve that needed Clarabel's default tolerances."""
_POSITIVE_VALUE = 1e-10


class _Reduced:
    """The two-variable problem, built once (DPP) and re-solved.

    cvxpy's per-solve cost here is almost all in applying the parameters to its compiled
    program (sparse-tensor products), not in Clarabel. Within one training only ``b``
    changes (``a = (1, 0)`` always and ``c = delta``), the constraint data do not depend
    on ``b``, and the compiled objective vector is a signed selection of it. So for each
    ``(a, c)`` and solver settings cvxpy compiles the problem once; the selection is read
    off its compilations at ``b = 0, e1, e2`` and checked; and each solve writes
    ``q[rows] = sign * b[index]`` (exact negations or copies) into the compiled data,
    hands it to cvxpy's own Clarabel interface and unpacks the result through cvxpy's
    inverse chain. Clarabel gets the input ``problem.solve`` would build, bit for bit
    (tested). If the compiled objective is not such a selection (another cvxpy version),
    every solve goes through ``problem.solve``; ``compiled=False`` makes every solve do so
    (the reference in the tests and in ``studies.bench_restricted``).
    """

    def __init__(self, compiled: bool = True) -> None:
        self.compiled = bool(compiled)
        self.z = cp.Variable(2, name="z")
        self.a = cp.Parameter(2, name="a")
        self.b = cp.Parameter(2, name="b")
        self.c = cp.Parameter(nonneg=True, name="c")
        self.problem = cp.Problem(
            cp.Maximize(self.b @ self.z),
            [self.c * cp.norm(self.z, 2) <= self.a @ self.z, cp.norm(self.z, 2) <= 1.0],
        )
        if not self.problem.is_dpp():
            raise RuntimeError("the reduced Eq. (3) problem is not DPP")
        # (a, c, settings) -> (data, chain, inverse data, objective map), or None
        self._compiled: dict[tuple, tuple | None] = {}

    def _compile(self, a: np.ndarray, c: float, settings: dict) -> tuple | None:
        """cvxpy's compiled problem for ``(a, c)`` and the map from ``b`` to its objective
        vector ``q`` (``q0`` at ``b = 0``, then ``q[rows] = sign * b[index]`` with signs of
        +-1), or None if the objective is not such a signed selection of ``b``."""
        self.a.value, self.c.value = a, c
        compiled = []
        for b in (np.zeros(2), np.array([1.0, 0.0]), np.array([0.0, 1.0])):
            self.b.value = b
            compiled.append(self.problem.get_problem_data(cp.CLARABEL,
                                                          solver_opts=dict(settings)))
        (d0, chain, inverse), (d1, _, _), (d2, _, _) = compiled
        q0, q1, q2 = (np.asarray(d[cp.settings.C], dtype=np.float64) for d in (d0, d1, d2))
        a_same = all((d[cp.settings.A] != d0[cp.settings.A]).nnz == 0
                     and np.array_equal(d[cp.settings.B], d0[cp.settings.B]) for d in (d1, d2))
        if not a_same or np.any(q0 != 0.0):
            return None
        rows, index, sign = [], [], []
        for i, (u, v) in enumerate(zip(q1, q2, strict=True)):
            if (u != 0.0 and v != 0.0) or abs(u) not in (0.0, 1.0) or abs(v) not in (0.0, 1.0):
                return None
            if u != 0.0 or v != 0.0:
                rows.append(i)
                index.append(0 if u != 0.0 else 1)
                sign.append(u if u != 0.0 else v)
        return d0, chain, inverse, (q0, np.array(rows), np.array(index), np.array(sign))

    def _solve_once(self, a, b, c, settings: dict) -> None:
        compiled = None
        if self.compiled:
            key = (np.asarray(a, dtype=np.float64).tobytes(), float(c),
                   tuple(sorted(settings.items())))
            if key not in self._compiled:
                if len(self._compiled) >= 8:  # a new delta: keep the cache small
                    self._compiled.clear()
                self._compiled[key] = self._compile(a, c, settings)
            compiled = self._compiled[key]
        self.a.value, self.b.value, self.c.value = a, b, c
        if compiled is None:
            self.problem.solve(solver=cp.CLARABEL, warm_start=False, **settings)
            return
        data, chain, inverse, (q0, rows, index, sign) = compiled
        q = q0.copy()
        q[rows] = sign * np.asarray(b, dtype=np.float64)[index]
        data = {**data, cp.settings.C: q}
        solution = chain.solve_via_data(self.problem, data, False, False, dict(settings))
        self.problem.unpack_results(solution, chain, inverse)

    def solve(self, a: np.ndarray, b: np.ndarray, c: float) -> tuple[np.ndarray | None, str]:
        status = "not_run"
        # The tight tolerances can make Clarabel stop with a numerical error on a nearly
        # degenerate cone (delta close to 1); its default tolerances are the second try.
        for settings, suffix in ((CLARABEL_SETTINGS, ""), ({}, DEFAULT_TOLERANCES)):
            try:
                with warnings.catch_warnings():
                    # cvxpy warns on "optimal_inaccurate"; the status is returned instead.
                    warnings.simplefilter("ignore", UserWarning)
                    self._solve_once(a, b, c, settings)
            except cp.error.SolverError as exc:
                status = f"solver_error:{exc}"
                continue
            status = str(self.problem.status)
            if status in _ACCEPTED and self.z.value is not None:
                return np.asarray(self.z.value, dtype=np.float64), status + suffix
        return None, status


_REDUCED: _Reduced | None = None


def _reduced() -> _Reduced:
    global _REDUCED
    if _REDUCED is None:
        _REDUCED = _Reduced()
    return _REDUCED


def _make_feasible(z: np.ndarray, c: float) -> np.ndarray:
    """Remove the interior-point method's tolerance-level violations (~1e-9) of
    ``z[0] >= c ||z||`` and ``||z|| <= 1`` (here ``a = (1, 0)``), keeping the norm and the side
    of the axis, so that ``e . g1 >= 0`` holds to rounding, not to solver tolerance."""
    nz = float(np.linalg.norm(z))
    if nz > 1.0:
        z = z / nz
        nz = 1.0
    if nz > 0.0 and z[0] < c * nz:
        z = nz * np.array([c, math.copysign(math.sqrt(1.0 - c * c), z[1])])
    return z


def restricted_direction(
    g1, g2, delta: float = 0.0, *, on_failure: str = "raise"
) -> RestrictedResult:
    """Solve Eq. (3) exactly with cvxpy + Clarabel on the two-variable reduction.

    Args:
        g1: safety gradient, 1-D.
        g2: task gradient, 1-D, same shape.
        delta: enhancement threshold, ``cos(e, g1) >= delta``; 0 is the paper's Eq. (3).
        on_failure: ``"raise"`` raises :class:`RestrictedSolveError` if Clarabel does not
            reach its tolerances; ``"closed_form"`` returns the closed-form solution instead,
            with ``status = "fallback_closed_form:<solver status>"`` so that it is logged.

    Returns:
        :class:`RestrictedResult`. Degenerate inputs are handled without a solve (module
        docstring); ``status`` names the case.
    """
    if on_failure not in _ON_FAILURE:
        raise ValueError(f"on_failure must be one of {_ON_FAILURE}; got {on_failure!r}")
    g1, g2, delta, n1, n2 = _check_inputs(g1, g2, delta)
    deg = _degenerate(g1, g2, n1, n2)
    if deg is not None:
        return deg
    sp = _span(g1, g2, n1, n2)
    if sp.parallel:
        return _parallel(g1, g2, n1, n2, float(sp.b[0]))
    active = bool(sp.b[0] < delta)
    a = np.array([1.0, 0.0])  # Q^T g1 / ||g1||: u1 is the first basis vector
    z, status = _reduced().solve(a, sp.b, delta * float(np.linalg.norm(a)))
    if z is None:
        if on_failure == "raise":
            raise RestrictedSolveError(f"Clarabel status {status!r} on the reduced Eq. (3)")
        e = restricted_direction_closed_form(g1, g2, delta)
        return _result(e, g1, g2, n1, n2, active, f"fallback_closed_form:{status}")
    # A linear objective that is positive somewhere on (cone ∩ unit ball) attains its
    # maximum on the unit sphere (z / ||z|| stays in the cone and scores higher). When the
    # optimal value is small, the ball's multiplier is small too (e.g. ~ sin(g1, g2) for a
    # nearly antiparallel pair) and the interior-point iterate is only resolved radially to
    # ~tolerance / value; restoring ||z|| = 1 removes that error. Below a value of 1e-10
    # (well above the 1e-13 gap) z is left as solved: the optimum is then at or near z = 0.
    if float(sp.b @ z) > _POSITIVE_VALUE and np.linalg.norm(z) > 0.0:
        z = z / np.linalg.norm(z)
    z = _make_feasible(z, delta)
    e = sp.embed(g1, g2, n2 * z)
    return _result(e, g1, g2, n1, n2, active, status)


def preconditioned_restricted_step(
    g1, g2, precond_diag, delta: float = 0.0, *, on_failure: str = "raise"
) -> PreconditionedStep:
    """Eq. (3) in the metric of the diagonal preconditioner ``P = diag(precond_diag)``.

    With ``S = P^{1/2}``: ``z`` solves Eq. (3) for ``(S g1, S g2)`` and ``step = S z``. Then
    ``step . g1 = z . (S g1) >= 0`` (and ``>= delta ||z|| ||S g1||``), so the step actually
    applied does no first-order harm to J1. Without the restriction (``z = S g2``) the step is
    the preconditioned gradient ``P g2``, e.g. RMSprop's.

    Raises:
        ValueError: if ``precond_diag`` has the wrong shape or is not finite and positive,
            or for any of :func:`restricted_direction`'s input errors.
    """
    g1, g2, delta, _, _ = _check_inputs(g1, g2, delta)
    p = np.asarray(precond_diag, dtype=np.float64)
    if p.shape != g1.shape:
        raise ValueError(f"precond_diag must have shape {g1.shape}; got {p.shape}")
    if not (np.all(np.isfinite(p)) and np.all(p > 0.0)):
        raise ValueError("precond_diag must be finite and strictly positive")
    s = np.sqrt(p)
    res = restricted_direction(s * g1, s * g2, delta, on_failure=on_failure)
    return PreconditionedStep(step=s * res.e, restricted=res)
