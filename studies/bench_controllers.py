"""Per-step latency of the controllers, with ratios measured side by side in one run.

    python -m studies.bench_controllers [--steps 300] [--seed 0]

CBF-QP: the same QP (same rows, same normalised variables, same weight) solved three
ways, at 5, 20 and 50 obstacles (+4 walls), for the unicycle (relative degree 1,
look-ahead) and the AUV (relative degree 2, HOCBF):

- ``clarabel``  — :class:`controllers.cbf_qp.CBFQPFilter.filter`, the whole step (CBF rows
  from CasADi, one persistent Clarabel solver updated in place), ``passthrough=False`` so
  that every step solves the QP;
- ``cvxpy-dpp`` — the rows from the same function, then a cvxpy problem built once with
  Parameters (DPP), solved by CLARABEL with ``warm_start=False`` (the default warm start
  failed ~1% of solves in development tests);
- ``cvxpy-rebuilt`` — the rows, then a new cvxpy problem every step.

States are drawn near the obstacles with random nominal inputs, so that constraints are
active in a good share of the steps. ``max |dy|`` is the largest difference of the
normalised solutions over the steps where all three report optimal; ``cvxpy not opt.``
counts cvxpy solves (DPP + rebuilt) that did not: the infeasible states (``solved`` is
below ``--steps`` by as many) and CLARABEL's ``user_limit`` ("inaccurate"). The MPC-CBF
table comes from ``studies._bench_mpc.mpc_latency_table()`` when that module exists.
Timings are medians and 90th percentiles in microseconds; the machine is noisy, compare
ratios within one run.
"""

from __future__ import annotations

import argparse
import time
import warnings

import cvxpy as cp
import numpy as np

from controllers.cbf_qp import CBFQPFilter
from safenav.barriers import NavBarrier
from safenav.models import AUV3DOF, Unicycle

__all__ = ["cbf_latency_table", "main"]

BOUNDS = (0.0, 20.0, 0.0, 20.0)


def _scene(n_obstacles: int, rng: np.random.Generator) -> np.ndarray:
    centers = rng.uniform(2.0, 18.0, (n_obstacles, 2))
    radii = rng.uniform(0.3, 0.8, n_obstacles)
    return np.column_stack([centers, radii])


def _states(model, barrier: NavBarrier, obstacles, rng, n: int) -> list[np.ndarray]:
    out = []
    while len(out) < n:
        x = np.zeros(model.state_dim)
        c = obstacles[rng.integers(len(obstacles))]
        ang = rng.uniform(-np.pi, np.pi)
        x[:2] = c[:2] + (c[2] + barrier.inflation + rng.uniform(0.05, 1.5)) * np.array(
            [np.cos(ang), np.sin(ang)])
        x[2] = rng.uniform(-np.pi, np.pi)
        if model.state_dim == 6:
            x[3:] = rng.uniform([0.0, -0.1, -0.2], [1.0, 0.1, 0.2])
        if barrier.h(x) > 0.05:
            out.append(x)
    return out


class _CvxpyDPP:
    """The filter's normalised QP with Parameters, built once."""

    def __init__(self, k: int, Wn: np.ndarray) -> None:
        m = Wn.shape[0]
        self.G = cp.Parameter((k, m))
        self.r = cp.Parameter(k)
        self.y_nom = cp.Parameter(m)
        self.y = cp.Variable(m)
        L = np.linalg.cholesky(Wn)
        cost = cp.sum_squares(L.T @ (self.y - self.y_nom))
        self.prob = cp.Problem(cp.Minimize(cost), [self.G @ self.y + self.r >= 0,
                                                   self.y <= 1, self.y >= -1])
        assert self.prob.is_dpp()

    def solve(self, G, r, y_nom) -> np.ndarray:
        self.G.value, self.r.value, self.y_nom.value = G, r, y_nom
        self.prob.solve(solver=cp.CLARABEL, warm_start=False)
        return self.y.value if self.prob.status == cp.OPTIMAL else None


def _cvxpy_rebuilt(G, r, y_nom, Wn) -> np.ndarray:
    y = cp.Variable(len(y_nom))
    prob = cp.Problem(cp.Minimize(cp.quad_form(y - y_nom, Wn)),
                      [G @ y + r >= 0, y <= 1, y >= -1])
    prob.solve(solver=cp.CLARABEL)
    return y.value if prob.status == cp.OPTIMAL else None


def _normalised_rows(flt: CBFQPFilter, x: np.ndarray):
    """The rows exactly as the filter builds them (normalised input, unit-norm rows)."""
    rows = flt.cbf_rows(x)
    half = 0.5 * (flt.model.u_high - flt.model.u_low)
    mid = 0.5 * (flt.model.u_high + flt.model.u_low)
    G = rows.A * half
    r = rows.A @ mid + rows.b
    s = 1.0 / np.maximum(np.linalg.norm(G, axis=1), 1e-9)
    return G * s[:, None], r * s, half, mid


def _stats(seconds) -> tuple[float, float]:
    us = 1e6 * np.asarray(seconds)
    return float(np.median(us)), float(np.quantile(us, 0.9))


def cbf_latency_table(steps: int = 300, seed: int = 0,
                      obstacle_counts=(5, 20, 50)) -> list[dict]:
    """Rows of the CBF-QP latency comparison (see the module docstring)."""
    table = []
    for model in (Unicycle(), AUV3DOF()):
        for k in obstacle_counts:
            rng = np.random.default_rng([seed, k])
            obstacles = _scene(k, rng)
            barrier = NavBarrier(obstacles, BOUNDS, 0.15, 0.1, model.state_dim)
            flt = CBFQPFilter(model, barrier, passthrough=False)
            xs = _states(model, barrier, obstacles, rng, steps)
            us = [rng.uniform(model.u_low, model.u_high) for _ in range(steps)]
            dpp = _CvxpyDPP(len(barrier.names), flt.normalised_weight)
            t_cl, t_dpp, t_rb, sol_cl, sol_dpp, sol_rb, statuses = [], [], [], [], [], [], []
            for x, u_nom in zip(xs, us, strict=True):
                res = flt.filter(x, u_nom)
                t_cl.append(res.solve_time)
                statuses.append(res.status)
                half = 0.5 * (model.u_high - model.u_low)
                mid = 0.5 * (model.u_high + model.u_low)
                sol_cl.append((res.action - mid) / half)
                t0 = time.perf_counter()
                G, r, half, mid = _normalised_rows(flt, x)
                y_nom = (u_nom - mid) / half
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")     # counted below as not optimal
                    y = dpp.solve(G, r, y_nom)
                t_dpp.append(time.perf_counter() - t0)
                sol_dpp.append(y)
                t0 = time.perf_counter()
                G, r, half, mid = _normalised_rows(flt, x)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    y = _cvxpy_rebuilt(G, r, (u_nom - mid) / half, flt.normalised_weight)
                t_rb.append(time.perf_counter() - t0)
                sol_rb.append(y)
            solved = np.array([s == "solved" for s in statuses])
            ok = solved & np.array([v is not None for v in sol_dpp]) & np.array(
                [v is not None for v in sol_rb])
            diff_dpp = max((np.max(np.abs(a - b)) for a, b, o in
                            zip(sol_cl, sol_dpp, ok, strict=True) if o), default=np.nan)
            diff_rb = max((np.max(np.abs(a - b)) for a, b, o in
                           zip(sol_cl, sol_rb, ok, strict=True) if o), default=np.nan)
            med_cl, p90_cl = _stats(t_cl)
            med_dpp, p90_dpp = _stats(t_dpp)
            med_rb, p90_rb = _stats(t_rb)
            table.append({
                "model": type(model).__name__, "obstacles": k, "rows": len(barrier.names),
                "degree": int(flt.degree.max()), "solved": int(solved.sum()),
                "infeasible": int(sum(s == "infeasible" for s in statuses)),
                "cvxpy_not_optimal": int(sum(v is None for v in sol_dpp) +
                                         sum(v is None for v in sol_rb)),
                "clarabel_med": med_cl, "clarabel_p90": p90_cl,
                "dpp_med": med_dpp, "dpp_p90": p90_dpp,
                "rebuilt_med": med_rb, "rebuilt_p90": p90_rb,
                "dpp_ratio": med_dpp / med_cl, "rebuilt_ratio": med_rb / med_cl,
                "max_diff_dpp": diff_dpp, "max_diff_rebuilt": diff_rb,
            })
    return table


def closed_loop_latency(episodes: int = 3) -> list[tuple[str, float, float, float]]:
    """Median and p90 of ``act`` (nominal + filter, passthrough on) in closed loop."""
    import gymnasium as gym

    import controllers
    import safenav

    out = []
    for env_id in ("safenav/Nav2D-v0", "safenav/AUV2D-v0"):
        env = gym.make(env_id)
        df = safenav.rollout(controllers.make("cbf_qp", env), env, range(episodes))
        out.append((env_id, float(df["median_step_ms"].median() * 1e3),
                    float(df["p90_step_ms"].median() * 1e3),
                    float(df["interventions"].sum() / df["steps"].sum())))
    return out


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="states per configuration")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    print("CBF-QP per-step latency, microseconds (rows + QP; every step solves the QP)")
    head = (f"{'model':<9}{'obst':>5}{'deg':>4}{'solved':>7} | {'clarabel med/p90':>17} | "
            f"{'cvxpy-DPP med/p90':>18} {'ratio':>6} | {'cvxpy-rebuilt med/p90':>22} "
            f"{'ratio':>6} | {'max |dy|':>8} {'cvxpy not opt.':>14}")
    print(head)
    print("-" * len(head))
    for row in cbf_latency_table(args.steps, args.seed):
        print(f"{row['model']:<9}{row['obstacles']:>5}{row['degree']:>4}"
              f"{row['solved']:>7} | {row['clarabel_med']:>8.0f} /{row['clarabel_p90']:>7.0f} | "
              f"{row['dpp_med']:>9.0f} /{row['dpp_p90']:>7.0f} {row['dpp_ratio']:>5.1f}x | "
              f"{row['rebuilt_med']:>12.0f} /{row['rebuilt_p90']:>8.0f} "
              f"{row['rebuilt_ratio']:>5.1f}x | "
              f"{max(row['max_diff_dpp'], row['max_diff_rebuilt']):>8.1e} "
              f"{row['cvxpy_not_optimal']:>14}")
    print("targets: clarabel <= 150 us median at 20 obstacles, >= 5x faster than cvxpy-DPP")
    print()
    print("closed loop, cbf_qp act() (nominal + filter, passthrough when u_nom is safe):")
    for env_id, med, p90, share in closed_loop_latency():
        print(f"  {env_id:<20} median {med:6.0f} us, p90 {p90:6.0f} us, "
              f"intervened on {100 * share:4.1f}% of steps")
    print()
    try:
        from studies._bench_mpc import mpc_latency_table
    except ImportError:
        print("MPC benchmark not available (studies._bench_mpc not found)")
        return
    print("MPC-CBF (studies._bench_mpc):")
    table = mpc_latency_table()
    if isinstance(table, list) and table and isinstance(table[0], dict):
        for row in table:
            print("  " + ", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                                   for k, v in row.items()))
    elif table is not None:
        print(table)


if __name__ == "__main__":
    main()
