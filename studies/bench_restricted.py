"""Benchmark of Eq. (3), the restricted direction, against the actor's parameter count.

    python -m studies.bench_restricted [--repeats 200]

Side by side, in one run, on the same random gradient pairs (half of them with the
constraint binding): the reduced exact solve (cvxpy + Clarabel on the 2-variable problem in
span{g1, g2}, compiled once with DPP parameters: ``learners.restricted_direction``), the
same with ``problem.solve`` re-applying the parameters at every solve (and the count of
directions equal to the reduced solve's bit for bit), cvxpy on
the full parameter vector (a fresh problem per solve, as DPP compilation at this size takes
seconds to minutes), and the closed form. Prints median times, ratios and the maximum
deviation from the closed form, relative to ||g2||. The full-vector problem is only run up
to 1e4 parameters (at 1e5 it took ~0.7 s per solve in development, and its DPP build ran
out of memory). The target is a reduced solve <= 2 ms median at the actor's real size.
"""

from __future__ import annotations

import argparse
import os
import time
import warnings

import cvxpy as cp
import numpy as np
import torch

import learners.restricted as restricted_module
from learners.networks import Actor, n_params
from learners.restricted import (
    CLARABEL_SETTINGS,
    restricted_direction,
    restricted_direction_closed_form,
)

FULL_MAX_N = 10_000


def actor_size(env_id: str) -> int:
    """Parameter count of the actor the trainer builds for ``env_id`` (default sizes)."""
    import gymnasium as gym

    import safenav  # noqa: F401  (registers the ids)
    from learners.config import TrainConfig

    env = gym.make(env_id)
    actor = Actor(
        env.observation_space.shape[0],
        env.action_space.shape[0],
        TrainConfig().actor_hidden,
        torch.Generator().manual_seed(0),
    )
    env.close()
    return n_params(actor)


FULL_FAILURES = {"tight": 0}


def full_vector(g1: np.ndarray, g2: np.ndarray) -> np.ndarray:
    """Eq. (3) handed to cvxpy on the full vector (what the trainer must never do), with the
    reduced problem's tight Clarabel settings; where those fail, Clarabel's defaults (counted
    in ``FULL_FAILURES`` and reported)."""
    e = cp.Variable(len(g1))
    prob = cp.Problem(cp.Maximize(g2 @ e), [g1 @ e >= 0, cp.norm(e, 2) <= np.linalg.norm(g2)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        try:
            prob.solve(solver=cp.CLARABEL, warm_start=False, **CLARABEL_SETTINGS)
        except cp.error.SolverError:
            FULL_FAILURES["tight"] += 1
            prob.solve(solver=cp.CLARABEL, warm_start=False)
    return np.asarray(e.value)


def pairs(n: int, k: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for i in range(k):
        g1 = rng.normal(size=n)
        g2 = rng.normal(size=n) - (1.5 if i % 2 else 0.0) * g1  # odd: constraint binds
        out.append((g1, g2))
    return out


def timed(fns, data) -> tuple[list[tuple[float, float]], list[list[np.ndarray]]]:
    """Median (wall, CPU) seconds of each of ``fns`` over ``data``, called interleaved pair
    by pair so that a busy machine slows all of them alike."""
    wall = [[] for _ in fns]
    cpu = [[] for _ in fns]
    outs = [[] for _ in fns]
    for g1, g2 in data:
        for k, fn in enumerate(fns):
            t, c = time.perf_counter(), time.process_time()
            outs[k].append(fn(g1, g2))
            cpu[k].append(time.process_time() - c)
            wall[k].append(time.perf_counter() - t)
    return [
        (float(np.median(w)), float(np.median(c))) for w, c in zip(wall, cpu, strict=True)
    ], outs


PLAIN = restricted_module._Reduced(compiled=False)
"""The reduced problem solved through ``problem.solve`` at every call."""


def with_problem_solve(g1: np.ndarray, g2: np.ndarray) -> np.ndarray:
    """``restricted_direction`` with every solve through cvxpy's ``problem.solve`` (no
    compiled-data reuse): the reference for the reduced solve's bit-for-bit equality."""
    saved = restricted_module._REDUCED
    restricted_module._REDUCED = PLAIN
    try:
        return restricted_direction(g1, g2).e
    finally:
        restricted_module._REDUCED = saved


def _dev(es, refs, data) -> float:
    pairs_ = zip(es, refs, data, strict=True)
    return max(np.linalg.norm(x - y) / np.linalg.norm(b) for x, y, (_, b) in pairs_)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200, help="pairs per size (reduced, closed)")
    ap.add_argument("--env", default="safenav/Nav2D-v0", help="env whose actor sets the size")
    args = ap.parse_args(argv)
    n_actor = actor_size(args.env)
    rng = np.random.default_rng(0)
    restricted_direction(np.ones(3), -np.ones(3) + np.eye(3)[0])  # build + compile once
    with_problem_solve(np.ones(3), -np.ones(3) + np.eye(3)[0])
    sizes = [1_000, 10_000, n_actor, 100_000]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"Eq. (3) solve time; actor of {args.env}: {n_actor} parameters (2 x 256, tanh-Gaussian "
        f"heads); {os.cpu_count()} CPUs, load average {load:.1f}"
    )
    print("times: median wall / median CPU in ms; ratios from CPU time")
    hdr = (
        f"{'n':>7} {'reduced':>13} {'closed form':>13} {'full vector':>15} "
        f"{'red/closed':>10} {'full/red':>9} {'dev red':>8} {'dev full':>8} "
        f"{'problem.solve':>13} {'red/solve':>9} {'same bits':>9}"
    )
    print(hdr)
    print("-" * len(hdr))
    fmt = lambda t: f"{t[0] * 1e3:6.2f}/{t[1] * 1e3:6.2f}"  # noqa: E731
    for n in sizes:
        data = pairs(n, args.repeats, rng)
        (t_red, t_cf, t_ps), (e_red, e_cf, e_ps) = timed(
            [lambda a, b: restricted_direction(a, b).e, restricted_direction_closed_form,
             with_problem_solve], data
        )
        same = sum(x.tobytes() == y.tobytes() for x, y in zip(e_red, e_ps, strict=True))
        dev_red = _dev(e_red, e_cf, data)
        if n <= FULL_MAX_N:
            k = 20 if n <= 1_000 else 6
            (t_full,), (e_full,) = timed([full_vector], data[:k])
            full = f"{fmt(t_full):>15}"
            full_ratio = f"{t_full[1] / t_red[1]:9.1f}"
            dev_full = f"{_dev(e_full, e_cf[:k], data[:k]):8.0e}"
        else:
            full, full_ratio, dev_full = f"{'not run':>15}", f"{'-':>9}", f"{'-':>8}"
        tag = "  <- actor" if n == n_actor else ""
        print(
            f"{n:7d} {fmt(t_red):>13} {fmt(t_cf):>13} {full} {t_red[1] / t_cf[1]:10.1f} "
            f"{full_ratio} {dev_red:8.0e} {dev_full} {fmt(t_ps):>13} "
            f"{t_red[1] / t_ps[1]:9.2f} {same:4d}/{len(data):<4d}{tag}"
        )
    print(
        f"\nfull vector: cvxpy + Clarabel on all n variables, a fresh problem per solve; not "
        f"run above n = {FULL_MAX_N}\n(at 1e5 it took ~0.7 s per solve in development, and its "
        "DPP build ran out of memory)."
    )
    if FULL_FAILURES["tight"]:
        print(
            f"full vector: {FULL_FAILURES['tight']} solve(s) failed at the tight tolerances "
            "and were re-solved at Clarabel's defaults (hence its larger deviation)."
        )
    print(
        "problem.solve: the reduced solve with cvxpy re-applying every parameter per solve "
        "(no compiled-data reuse);\nsame bits: pairs whose direction is bit for bit the "
        "reduced solve's."
    )
    print(
        "dev: max ||e - e_closed|| / ||g2|| over the pairs; medians over "
        f"{args.repeats} pairs (full vector: 20 / 6);\ntarget: reduced <= 2 ms median at the "
        "actor's size."
    )


if __name__ == "__main__":
    main()
