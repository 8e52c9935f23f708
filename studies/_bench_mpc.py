"""Per-step latency of the MPC-CBF against the same NLP rebuilt with ``casadi.Opti`` every step.

A Nav2D-like scene (10 m x 10 m, five obstacles, unicycle, dt = 0.1 s) is driven in closed
loop by :class:`controllers.mpc_cbf.MPCCBF` (``nlpsol`` built once, parameters, shifted
primal-dual warm start). The reference rebuilds the identical problem — same cost, RK4 model,
DCBF rows, bounds, IPOPT options and the same shifted primal initial guess — with
``casadi.Opti`` at a subset of the states the MPC visited, and solves it. Both are timed in
the same run, so the ratio is measured side by side; the first controls of the two are also
compared (they solve the same NLP, so they should agree up to the choice of local solution).

Run ``python -m studies._bench_mpc`` (``--steps``, ``--ref-steps``, ``--horizons``).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import casadi as ca
import numpy as np

from controllers.mpc_cbf import MPCCBF, MPCConfig, _base_solver_options
from safenav.barriers import NavBarrier
from safenav.models import Unicycle

__all__ = ["bench_scene", "mpc_latency_table"]

_OBSTACLES = np.array([[3.0, 3.0, 0.6], [5.0, 5.5, 0.7], [7.0, 3.8, 0.5], [3.8, 7.4, 0.5],
                       [7.4, 7.6, 0.6]])
_START = np.array([1.0, 1.0, 0.3])
_GOAL = np.array([9.0, 9.0])
_GOAL_TOL = 0.3


def bench_scene() -> tuple[Unicycle, NavBarrier, np.ndarray, np.ndarray]:
    """``(model, barrier, start, goal)`` of the benchmark scene (Nav2D constants)."""
    model = Unicycle(dt=0.1)
    barrier = NavBarrier(_OBSTACLES, (0.0, 10.0, 0.0, 10.0), robot_radius=0.15,
                         safety_margin=0.1, state_dim=3)
    return model, barrier, _START.copy(), _GOAL.copy()


def _opti_solve(model, cfg: MPCConfig, x0, target, u_prev, slots, walls, U0) -> np.ndarray:
    """Build the MPC-CBF NLP with ``casadi.Opti`` from scratch, solve it, return u_0."""
    n, m, N = model.state_dim, model.control_dim, cfg.horizon
    T = N + cfg.tail_steps  # the tail: last input held, DCBF rows, no cost
    opti = ca.Opti()
    X = opti.variable(n, T + 1)
    U = opti.variable(m, N)
    half = 0.5 * (model.u_high - model.u_low)

    def h_rows(x):
        rows = [ca.sqrt((x[0] - c[0]) ** 2 + (x[1] - c[1]) ** 2) - c[2] for c in slots]
        rows += [w[0] * x[0] + w[1] * x[1] + w[2] for w in walls]
        return ca.vertcat(*rows)

    opti.subject_to(X[:, 0] == x0)
    dyn, cbf, cost = [], [], 0
    for k in range(T):
        uk = U[:, min(k, N - 1)]
        dyn.append(X[:, k + 1] - model.step_sym(X[:, k], uk))
        cbf.append(h_rows(X[:, k + 1]) - (1.0 - cfg.gamma) * h_rows(X[:, k]))
        if k >= N:
            continue
        du = uk - (u_prev if k == 0 else U[:, k - 1])
        cost += cfg.control_weight * ca.sumsqr(uk / half) \
            + cfg.rate_weight * ca.sumsqr(du / half)
        e = X[:2, k + 1] - target
        cost += (cfg.terminal_weight if k == N - 1 else cfg.goal_weight) * ca.sumsqr(e)
    # Vectorised constraints: one subject_to per block keeps the rebuild itself lean.
    opti.subject_to(ca.vertcat(*dyn) == 0)
    opti.subject_to(ca.vertcat(*cbf) >= cfg.cbf_margin)
    opti.subject_to(opti.bounded(np.tile(model.u_low, (N, 1)).T, U,
                                 np.tile(model.u_high, (N, 1)).T))
    opti.minimize(cost)
    Xg = np.empty((T + 1, n))
    Xg[0] = x0
    for k in range(T):
        Xg[k + 1] = model.step(Xg[k], U0[min(k, N - 1)])
    opti.set_initial(X, Xg.T)
    opti.set_initial(U, U0.T)
    # Same IPOPT options; no dual warm start (a rebuilt problem has no previous duals).
    opts = {k: v for k, v in _base_solver_options(
        dataclasses.replace(cfg, warm_start_dual=False)).items() if k != "error_on_fail"}
    opti.solver("ipopt", {k: v for k, v in opts.items() if not k.startswith("ipopt.")},
                {k[6:]: v for k, v in opts.items() if k.startswith("ipopt.")})
    try:
        sol = opti.solve()
        return np.atleast_1d(np.asarray(sol.value(U[:, 0]), dtype=float))
    except RuntimeError:
        return np.full(m, np.nan)


def _closed_loop(mpc: MPCCBF, model, barrier, start, goal, steps: int):
    """Drive the scene for ``steps`` MPC steps (restarting at the goal); per-step records."""
    x = start.copy()
    mpc.reset()
    records = []
    prev = None
    in_episode = 0
    for _ in range(steps):
        guess = (np.tile(mpc.brake, (mpc.config.horizon, 1)) if prev is None else
                 np.concatenate([prev.plan_controls[1:], prev.plan_controls[-1:]]))
        u_prev = mpc.brake if prev is None else prev.control
        t0 = time.perf_counter()
        res = mpc.solve(x, goal)
        dt = time.perf_counter() - t0
        records.append({"x0": x.copy(), "u_prev": np.asarray(u_prev, dtype=float).copy(),
                        "guess": guess, "control": res.control.copy(), "time": dt,
                        "status": res.status, "iterations": res.iterations})
        x = model.step(x, res.control)
        prev = res
        in_episode += 1
        if np.hypot(*(x[:2] - goal)) < _GOAL_TOL or in_episode >= 300:
            x, prev, in_episode = start.copy(), None, 0
            mpc.reset()
    return records


def mpc_latency_table(horizons=(10, 20), steps: int = 300, ref_steps: int = 25,
                      config: MPCConfig | None = None) -> list[dict]:
    """Latency rows (median and p90 per step, ms) for the MPC-CBF and the rebuilt reference.

    Args:
        horizons: prediction horizons to time.
        steps: closed-loop MPC steps timed per horizon.
        ref_steps: states (evenly spread over the closed loop) at which the Opti reference
            is rebuilt and solved.
        config: base :class:`MPCConfig` (its horizon is replaced).

    Returns:
        One dict per (horizon, method): ``method, horizon, median_ms, p90_ms, n, failures,
        median_iterations`` and, on the MPC-CBF row, ``speedup_vs_rebuilt`` (reference median
        / MPC median) and ``max_control_diff`` (largest |u_mpc - u_ref| over the shared states).
    """
    model, barrier, start, goal = bench_scene()
    base = config if config is not None else MPCConfig()
    rows = []
    for N in horizons:
        cfg = dataclasses.replace(base, horizon=int(N))
        mpc = MPCCBF(model, barrier, cfg)
        mpc.solve(start, goal)  # first call pays one-off allocations; not timed
        recs = _closed_loop(mpc, model, barrier, start, goal, steps)
        t = 1e3 * np.array([r["time"] for r in recs])
        idx = np.linspace(0, len(recs) - 1, min(ref_steps, len(recs))).round().astype(int)
        ref_t, diffs = [], []
        for i in idx:
            r = recs[i]
            values, names = mpc.barrier_parameters(r["x0"])
            K = cfg.n_obstacles
            slots, walls = values[: 3 * K].reshape(K, 3), values[3 * K:].reshape(-1, 3)
            t0 = time.perf_counter()
            u_ref = _opti_solve(model, cfg, r["x0"], goal, r["u_prev"], slots, walls,
                                r["guess"])
            ref_t.append(1e3 * (time.perf_counter() - t0))
            diffs.append(float(np.max(np.abs(u_ref - r["control"]))))
        ref_t = np.array(ref_t)
        med, ref_med = float(np.median(t)), float(np.median(ref_t))
        rows.append({
            "method": f"mpc_cbf nlpsol SX + {cfg.solver}, built once", "horizon": int(N),
            "median_ms": med, "p90_ms": float(np.quantile(t, 0.9)), "n": len(t),
            "failures": sum(r["status"] != "solved" for r in recs),
            "median_iterations": float(np.median([r["iterations"] for r in recs])),
            "speedup_vs_rebuilt": ref_med / med, "max_control_diff": float(np.nanmax(diffs)),
            "median_control_diff": float(np.nanmedian(diffs)),
        })
        rows.append({
            "method": "casadi.Opti rebuilt every step + ipopt", "horizon": int(N),
            "median_ms": ref_med, "p90_ms": float(np.quantile(ref_t, 0.9)), "n": len(ref_t),
            "failures": int(np.sum(~np.isfinite(diffs))), "median_iterations": float("nan"),
        })
    return rows


def _format(rows: list[dict]) -> str:
    lines = [f"{'method':<44} {'N':>3} {'median ms':>10} {'p90 ms':>8} {'n':>5} {'fail':>5} "
             f"{'speedup':>8} {'|du| max':>9}"]
    for r in rows:
        sp = f"{r['speedup_vs_rebuilt']:.1f}x" if "speedup_vs_rebuilt" in r else ""
        du = f"{r['max_control_diff']:.1e}" if "max_control_diff" in r else ""
        lines.append(f"{r['method']:<44} {r['horizon']:>3} {r['median_ms']:>10.2f} "
                     f"{r['p90_ms']:>8.2f} {r['n']:>5} {r['failures']:>5} {sp:>8} {du:>9}")
    return "\n".join(lines)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--horizons", type=int, nargs="+", default=[10, 20])
    ap.add_argument("--steps", type=int, default=300, help="timed MPC steps per horizon")
    ap.add_argument("--ref-steps", type=int, default=25, help="rebuilt-Opti steps per horizon")
    ap.add_argument("--tail-steps", type=int, default=MPCConfig.tail_steps,
                    help="MPCConfig.tail_steps (0: the plain N-step MPC-CBF)")
    args = ap.parse_args(argv)
    cfg = MPCConfig(tail_steps=args.tail_steps)
    print(f"MPC-CBF latency, Nav2D-like scene with 5 obstacles, tail_steps={cfg.tail_steps}")
    print(_format(mpc_latency_table(tuple(args.horizons), args.steps, args.ref_steps, cfg)))


if __name__ == "__main__":
    main()
