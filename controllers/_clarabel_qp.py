"""A small dense-pattern QP on one persistent Clarabel solver, updated in place.

Problem, in Clarabel's form ``min 1/2 z'Pz + q'z  s.t.  Az + s = b, s >= 0`` with
``z = (y, t)``, ``y`` the normalised input in ``[-1, 1]^m`` and ``t >= 0`` a slack::

    rows 0..K-1     -G_i . y - sigma t <= r_i        (CBF rows; padded rows are 0 <= 1)
    rows K..K+m-1    y <= 1
    rows ..K+2m-1   -y <= 1
    row  K+2m       -t <= 0

``P`` (upper triangle of ``2 W``, and 0 on ``t``) is fixed. Every CBF coefficient, including
the slack column, is stored explicitly (zeros too), so one sparsity pattern serves every
step and ``update(q, A, b)`` replaces values only. Equilibration and presolve are off: a
reused solver with equilibration on failed ~3% of solves in development tests, and presolve
forbids data updates. The CBF rows arrive row-normalised (``|G_i| = 1``), which is the
scaling equilibration would otherwise provide.
"""

from __future__ import annotations

import clarabel
import numpy as np
import scipy.sparse as sp

__all__ = ["ClarabelQP", "QPSolution"]

_SOLVED = (clarabel.SolverStatus.Solved, clarabel.SolverStatus.AlmostSolved)
_INFEASIBLE = (clarabel.SolverStatus.PrimalInfeasible,
               clarabel.SolverStatus.AlmostPrimalInfeasible)


class QPSolution:
    __slots__ = ("infeasible", "ok", "status", "t", "y")

    def __init__(self, y: np.ndarray, t: float, status, ok: bool, infeasible: bool) -> None:
        self.y, self.t, self.status, self.ok, self.infeasible = y, t, status, ok, infeasible


class ClarabelQP:
    """The QP above for ``capacity`` CBF rows and ``m`` inputs with a fixed weight ``W``."""

    def __init__(self, capacity: int, W: np.ndarray, max_iter: int = 100) -> None:
        m = W.shape[0]
        K = int(capacity)
        self.K, self.m = K, m
        n = m + 1
        rows, cols, vals = [], [], []
        for j in range(n):                       # CSC, column by column
            rows += list(range(K))
            cols += [j] * K
            vals += [0.0] * K
            if j < m:
                rows += [K + j, K + m + j]
                cols += [j, j]
                vals += [1.0, -1.0]
            else:
                rows.append(K + 2 * m)
                cols.append(j)
                vals.append(-1.0)
        nrows = K + 2 * m + 1
        # Build CSC by hand so that explicit zeros are kept in the pattern.
        order = np.lexsort((np.asarray(rows), np.asarray(cols)))
        indices = np.asarray(rows)[order]
        data = np.asarray(vals, dtype=float)[order]
        indptr = np.searchsorted(np.asarray(cols)[order], np.arange(n + 1))
        self._A = sp.csc_matrix((data, indices, indptr), shape=(nrows, n))
        self._A_data = self._A.data.copy()
        # the K CBF entries of column j are data[indptr[j] : indptr[j] + K]
        self._starts = [int(p) for p in indptr[:n]]
        Pu = np.zeros((n, n))
        Pu[:m, :m] = np.triu(2.0 * W)
        ri, ci = np.nonzero(np.triu(np.ones((n, n))))
        self._P = sp.csc_matrix((Pu[ri, ci], (ri, ci)), shape=(n, n))
        self._P.sort_indices()
        self._b = np.concatenate([np.ones(K), np.ones(2 * m), [0.0]])
        self._q = np.zeros(n)
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False
        settings.equilibrate_enable = False
        settings.max_iter = int(max_iter)
        # Tighter than the defaults (1e-8): with a strongly convex cost the input error is
        # of the order of the square root of the gap; this keeps it below 1e-6.
        settings.tol_gap_abs = settings.tol_gap_rel = 1e-10
        settings.tol_feas = 1e-10
        self.W = W.copy()
        self._W2 = 2.0 * W
        self._solver = clarabel.DefaultSolver(self._P, self._q, self._A, self._b,
                                              [clarabel.NonnegativeConeT(nrows)], settings)
        if not self._solver.is_data_update_allowed():
            raise RuntimeError("Clarabel refused data updates; presolve must be off")

    def solve(self, G: np.ndarray, r: np.ndarray, sigma: float, y_nom: np.ndarray,
              penalty: float) -> QPSolution:
        """Solve with CBF rows ``G y + sigma t + r >= 0`` (``len(r) <= K``; rest padded)."""
        k, m, K = len(r), self.m, self.K
        data, starts = self._A_data, self._starts
        for j in range(m):
            data[starts[j]:starts[j] + k] = -G[:, j]
        data[starts[m]:starts[m] + k] = -sigma
        b = self._b
        b[:k] = r
        if k < K:
            for j in range(m + 1):
                data[starts[j] + k:starts[j] + K] = 0.0
            b[k:K] = 1.0
        q = self._q
        q[:m] = -self._W2 @ y_nom
        q[m] = penalty
        self._solver.update(q=q, A=data, b=b)
        sol = self._solver.solve()
        z = np.array(sol.x)
        ok = sol.status in _SOLVED and bool(np.isfinite(z).all())
        return QPSolution(z[:m], float(z[m]) if ok else np.inf, sol.status, ok,
                          sol.status in _INFEASIBLE)
