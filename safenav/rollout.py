"""The one evaluation path: every method in the project is scored by :func:`rollout`.

A controller is anything with ``reset(seed=None)`` and ``act(obs, info) -> action``
(normalised action). A controller may expose ``last_result`` after ``act`` with fields
``intervened`` (bool), ``slack`` (float) and ``status`` (str); the rollout counts
interventions, slack and non-``"solved"`` statuses from it. Compute time is the wall time
of ``act`` alone.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np
import pandas as pd

__all__ = ["COLUMNS", "Controller", "Episode", "rollout", "run_episode"]

COLUMNS = (
    "seed", "outcome", "steps", "path_length", "shortest_path", "spl", "min_clearance",
    "mean_clearance", "min_h", "cbf_violations", "interventions", "max_slack",
    "solver_failures", "mean_step_ms", "median_step_ms", "p90_step_ms", "return_r1",
    "return_r2", "final_goal_distance",
)


@runtime_checkable
class Controller(Protocol):
    def reset(self, seed: int | None = None) -> None: ...

    def act(self, obs: np.ndarray, info: dict) -> np.ndarray: ...


class Episode(NamedTuple):
    """One episode: its table row and (optionally) its trajectory."""

    row: dict
    states: np.ndarray | None
    actions: np.ndarray | None
    h: np.ndarray | None


def run_episode(controller: Controller, env, seed: int, *, record: bool = False) -> Episode:
    """Run one seeded episode to its end and compute its metrics."""
    obs, info = env.reset(seed=int(seed))
    controller.reset(seed=int(seed))
    base = env.unwrapped
    pos_idx = list(base.model.position_index)
    shortest = float(base.shortest_path_length())
    states, actions, hs = [info["state"]], [], [info["h"]]
    clear = [info["clearance"]]
    times: list[float] = []
    path = 0.0
    violations = interventions = failures = 0
    max_slack = 0.0
    ret1 = ret2 = 0.0
    prev = np.asarray(info["state"])[pos_idx]
    done = False
    while not done:
        t0 = time.perf_counter()
        action = controller.act(obs, info)
        times.append(time.perf_counter() - t0)
        res = getattr(controller, "last_result", None)
        if res is not None:
            interventions += bool(getattr(res, "intervened", False))
            max_slack = max(max_slack, float(getattr(res, "slack", 0.0)))
            failures += getattr(res, "status", "solved") not in ("solved", "passthrough")
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
        pos = np.asarray(info["state"])[pos_idx]
        path += float(np.linalg.norm(pos - prev))
        prev = pos
        violations += not info["cbf_ok"]
        ret1 += info["r1"]
        ret2 += info["r2"]
        clear.append(info["clearance"])
        hs.append(info["h"])
        if record:
            states.append(info["state"])
            actions.append(np.asarray(action, dtype=float))
    outcome = info["outcome"]
    success = outcome == "success"
    spl = float(success) * shortest / max(path, shortest) if np.isfinite(shortest) and \
        max(path, shortest) > 0 else float(success)
    ms = 1e3 * np.asarray(times)
    row = {
        "seed": int(seed), "outcome": outcome, "steps": len(times), "path_length": path,
        "shortest_path": shortest, "spl": spl, "min_clearance": float(np.min(clear)),
        "mean_clearance": float(np.mean(clear)), "min_h": float(np.min(hs)),
        "cbf_violations": int(violations), "interventions": int(interventions),
        "max_slack": max_slack, "solver_failures": int(failures),
        "mean_step_ms": float(ms.mean()), "median_step_ms": float(np.median(ms)),
        "p90_step_ms": float(np.quantile(ms, 0.9)), "return_r1": ret1, "return_r2": ret2,
        "final_goal_distance": float(info["l"]),
    }
    if not record:
        return Episode(row, None, None, None)
    return Episode(row, np.array(states), np.array(actions), np.array(hs))


def rollout(controller: Controller, env, seeds: Iterable[int], *, progress: bool = False,
            desc: str | None = None) -> pd.DataFrame:
    """Evaluate ``controller`` on ``env`` over ``seeds``: one row per episode (:data:`COLUMNS`)."""
    if not isinstance(controller, Controller):
        raise TypeError(f"controller must have reset(seed) and act(obs, info); got "
                        f"{type(controller).__name__}")
    seeds = [int(s) for s in seeds]
    it = seeds
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(seeds, desc=desc or "rollout", leave=False)
    rows = [run_episode(controller, env, s).row for s in it]
    return pd.DataFrame(rows, columns=list(COLUMNS))
