"""Anatomy of the collisions in a finished navigation study: how each robot hit what.

    python -m studies.collisions RESULTS_DIR [--methods a,b] [--workers N]

For every collision episode in ``RESULTS_DIR/episodes.csv`` this replays the episode (the
same run, seed and checkpoint: rollouts are deterministic, and a replay whose outcome is not
the recorded one is reported) with its trajectory recorded, and measures at the moment of
contact:

- ``speed``: the robot's signed ground speed along its heading, m/s, from the last two
  positions (negative: moving backwards);
- ``contact_bearing``: the direction of the obstacle or wall it touched, in the body frame,
  degrees in (-180, 180] (0: dead ahead);
- ``outside_fov``: whether that direction lies outside the range finder's field of view, so
  that the policy could not see what it hit;
- ``command``: the mean first action component over the last second before contact, in the
  normalised action box [-1, 1]: the commanded speed for the unicycle, the surge thrust for
  the AUV (negative: commanding reverse);
- ``water_surge``: for the AUV, its surge speed through the water at contact, m/s (the
  dynamics state's ``u``; NaN for a robot without one). With an ocean current the ground
  speed ``speed`` is not the water speed: a vehicle moving backwards over the ground while
  ``water_surge >= 0`` is carried by the current, not driven by its thrust.

It writes ``collisions.csv`` (one row per collision) and ``collisions.md`` (per env, method
and variant: collisions, the share moving backwards, the share with the contact outside the
field of view, the share of the backwards contacts driven backwards through the water
(AUV), the median impact speed and time; with several variants, also pooled per env and
method: collisions, blind reverses and the rest) beside the study's files. ``--no-replay``
summarises an existing ``collisions.csv`` again. Only the
collision episodes are replayed, so the anatomy covers the study's whole episode set at a
fraction of its cost.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from safenav.barriers import nav_clearance
from studies.store import atomic_write, atomic_write_text
from studies.tables import to_markdown

__all__ = ["anatomy", "collision_anatomy", "main"]

BY = ["env", "method", "variant"]


def anatomy(states: np.ndarray, obstacles: np.ndarray, bounds, robot_radius: float,
            dt: float, fov: float) -> dict[str, float]:
    """What a planar robot touched at the end of ``states`` (rows ``x, y, heading, ...``).

    The contact is the obstacle or wall with the smallest clearance at the last state.
    """
    states = np.asarray(states, dtype=float)
    if states.ndim != 2 or states.shape[0] < 2 or states.shape[1] < 3:
        raise ValueError(f"states must be (T >= 2, >= 3) rows of x, y, heading, ...; "
                         f"got shape {states.shape}")
    x, y, psi = states[-1, :3]
    step = states[-1, :2] - states[-2, :2]
    speed = float(step @ np.array([math.cos(psi), math.sin(psi)])) / dt
    obstacles = np.asarray(obstacles, dtype=float).reshape(-1, 3)
    gaps = nav_clearance(states[-1, :2], obstacles, bounds, robot_radius)  # obstacles, walls
    k = int(np.argmin(gaps))
    if k < len(obstacles):
        angle = math.atan2(obstacles[k, 1] - y, obstacles[k, 0] - x)
    else:  # walls xmin, xmax, ymin, ymax
        angle = (math.pi, 0.0, -math.pi / 2, math.pi / 2)[k - len(obstacles)]
    bearing = (angle - psi + math.pi) % (2.0 * math.pi) - math.pi
    if bearing == -math.pi:
        bearing = math.pi
    return {"speed": speed, "contact_bearing": math.degrees(bearing),
            "outside_fov": bool(abs(bearing) > fov / 2.0 + 1e-12),
            "contact": "wall" if k >= len(obstacles) else "obstacle",
            "contact_gap": float(gaps[k])}


def drive(states: np.ndarray, actions: np.ndarray, dt: float,
          surge_index: int | None, window_s: float = 1.0) -> dict[str, float]:
    """What drove a robot into its contact: ``command``, the mean first action component
    over the last ``window_s`` seconds (normalised; the commanded speed or surge thrust),
    and ``water_surge``, the surge speed through the water at the last state
    (``states[-1, surge_index]``; NaN when ``surge_index`` is None)."""
    actions = np.asarray(actions, dtype=float)
    if actions.ndim != 2 or len(actions) == 0:
        raise ValueError(f"actions must be (T >= 1, k) rows; got shape {actions.shape}")
    k = max(1, int(round(window_s / dt)))
    surge = math.nan if surge_index is None else float(np.asarray(states)[-1, surge_index])
    return {"command": float(actions[-k:, 0].mean()), "water_surge": surge}


def _study(out: Path):
    """The study that wrote ``out``, resolved as it was run (with its variants' policies)."""
    from studies import sweep

    st = json.loads((out / "resolved.json").read_text())["study"]
    return sweep.load_resolved(out / "study.toml", out, profile=st.get("profile"),
                               overrides={"envs": st["envs"], "methods": st["methods"]},
                               skip_unavailable=True, check_build=False)


def _has_obstacles(env_id: str) -> bool:
    """Whether ``env_id``'s episodes take place in a scene of obstacles (navigation)."""
    import gymnasium as gym

    env = gym.make(env_id)
    try:
        env.reset(seed=0)
        return getattr(env.unwrapped.scene, "obstacles", None) is not None
    finally:
        env.close()


def collision_anatomy(out: str | Path, methods: list[str] | None = None, workers: int = 2,
                      log=print) -> pd.DataFrame:
    """Replay and measure every collision of the study in ``out``; return one row each."""
    import gymnasium as gym

    from studies.runner import execute

    out = Path(out)
    for name in ("episodes.csv", "resolved.json", "study.toml"):
        if not (out / name).is_file():
            raise FileNotFoundError(f"{out / name} is missing: point at the folder a study "
                                    f"wrote (e.g. results/compare)")
    rows = pd.read_csv(out / "episodes.csv")
    hits = rows[rows["outcome"] == "collision"]
    if methods:
        unknown = sorted(set(methods) - set(rows["method"]))
        if unknown:
            raise ValueError(f"methods {unknown} are not in {out / 'episodes.csv'}; it has "
                             f"{sorted(rows['method'].unique())}")
        hits = hits[hits["method"].isin(methods)]
    study = _study(out)
    runs = {r.run_hash: r for r in study.runs}
    stale = sorted(set(hits["run_hash"]) - set(runs))
    if stale:
        names = sorted(set(hits.loc[hits["run_hash"].isin(stale), "method"]))
        log(f"skipped the collisions of {names}: their rows come from another configuration "
            f"or checkpoint than the one this study now resolves to (rerun the study)")
    hits = hits[hits["run_hash"].isin(runs)]
    not_nav = sorted(e for e in hits["env"].unique() if not _has_obstacles(e))
    if not_nav:
        log(f"skipped the collisions on {not_nav}: no scene of obstacles to have hit "
            f"(collision anatomy needs a navigation environment)")
        hits = hits[~hits["env"].isin(not_nav)]
    tasks = [(runs[h].to_dict(), int(s), int(k), True)
             for h, s, k in zip(hits["run_hash"], hits["seed"], hits["repeat"], strict=True)]
    env_facts: dict[str, tuple[float, float, int | None]] = {}
    records = []
    for rec, traj in execute(tasks, "local", workers):
        env_id = rec["env"]
        if env_id not in env_facts:
            env = gym.make(env_id)
            base = env.unwrapped
            names = tuple(base.model.state_names)
            env_facts[env_id] = (float(base.model.dt), float(base.config.sensor.fov),
                                 names.index("u") if "u" in names else None)
            env.close()
        dt, fov, surge_index = env_facts[env_id]
        a = anatomy(traj["states"], traj["obstacles"], traj["bounds"],
                    float(traj["robot_radius"]), dt, fov)
        a |= drive(traj["states"], traj["actions"], dt, surge_index)
        records.append({k: rec[k] for k in (*BY, "seed", "repeat", "steps", "outcome")} | a)
    df = pd.DataFrame(records, columns=[*BY, "seed", "repeat", "steps", "outcome", "speed",
                                        "contact_bearing", "outside_fov", "contact",
                                        "contact_gap", "command", "water_surge"])
    changed = int((df["outcome"] != "collision").sum())
    if changed:
        log(f"warning: {changed} replayed episodes did not end in a collision this time "
            f"(non-deterministic controller?); they are kept with their new outcome")
    return df


def _backwards_through_water(d: pd.DataFrame) -> float:
    """Share of the contacts moving backwards over the ground that also moved backwards
    through the water (NaN for a robot without a water speed, or with no such contact)."""
    back = d.loc[d["speed"] < 0, "water_surge"]
    if d["water_surge"].isna().all() or back.empty:
        return math.nan
    return float((back < 0).mean())


def summarize_anatomy(df: pd.DataFrame, episodes: pd.DataFrame) -> pd.DataFrame:
    """Per (env, method, variant): counts and shares of the collision anatomy."""
    n = episodes.groupby(BY).size().rename("episodes")
    hit = df[df["outcome"] == "collision"]
    g = hit.groupby(BY)
    summary = pd.DataFrame({
        "collisions": g.size(),
        "backwards": g["speed"].apply(lambda s: float((s < 0).mean())),
        "outside_fov": g["outside_fov"].mean(),
        "backwards_and_outside_fov": g.apply(
            lambda d: float(((d["speed"] < 0) & d["outside_fov"]).mean()), include_groups=False),
        "backwards_through_water": g.apply(_backwards_through_water, include_groups=False),
        "median_command": g["command"].median(),
        "median_speed": g["speed"].median(),
        "median_step": g["steps"].median(),
    })
    return n.to_frame().join(summary, how="inner").reset_index()


def pool_anatomy(df: pd.DataFrame) -> pd.DataFrame:
    """Per (env, method), over all its variants (e.g. the training runs of a study): the
    variants with a collision, the collisions, and how many of them were blind reverses
    (moving backwards, the contact outside the field of view) and how many were not."""
    hit = df[df["outcome"] == "collision"]
    blind = (hit["speed"] < 0) & hit["outside_fov"].astype(bool)
    g = blind.groupby([hit["env"], hit["method"]], sort=False)
    out = pd.DataFrame({"variants_hit": hit.groupby(["env", "method"], sort=False)["variant"]
                        .nunique(), "collisions": g.size(), "blind_reverses": g.sum()})
    out["other"] = out["collisions"] - out["blind_reverses"]
    return out.reset_index()


def main(argv: list[str] | None = None) -> pd.DataFrame:
    ap = argparse.ArgumentParser(prog="python -m studies.collisions",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, help="a study's results folder")
    ap.add_argument("--methods", default=None, help="comma-separated subset")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-replay", action="store_true",
                    help="summarise the folder's existing collisions.csv again instead of "
                         "replaying the collisions")
    args = ap.parse_args(argv)
    methods = args.methods.split(",") if args.methods else None
    if args.no_replay:
        path = args.results / "collisions.csv"
        if not path.is_file():
            ap.exit(2, f"studies.collisions: {path} does not exist; run without --no-replay "
                       f"first\n")
        df = pd.read_csv(path)
        if methods:
            df = df[df["method"].isin(methods)]
    else:
        df = collision_anatomy(args.results, methods, args.workers)
        with atomic_write(args.results / "collisions.csv") as f:
            df.to_csv(f, index=False)
    episodes = pd.read_csv(args.results / "episodes.csv")
    if methods:
        episodes = episodes[episodes["method"].isin(methods)]
    summary = summarize_anatomy(df, episodes)
    shown = summary.copy()
    for c in ("backwards", "outside_fov", "backwards_and_outside_fov",
              "backwards_through_water"):
        shown[c] = (100 * shown[c]).map(lambda v: "n/a" if math.isnan(v) else f"{v:.0f}%")
    shown["median_command"] = shown["median_command"].map(lambda v: f"{v:+.2f}")
    shown["median_speed"] = shown["median_speed"].map(lambda v: f"{v:+.2f} m/s")
    shown["median_step"] = shown["median_step"].map(lambda v: f"{v:.0f}")
    text = to_markdown(shown)
    if df["variant"].nunique() > 1:
        text += ("\n\nPooled over the variants (blind reverse: moving backwards, the contact "
                 "outside the field of view):\n\n" + to_markdown(pool_anatomy(df)))
    atomic_write_text(args.results / "collisions.md", text + "\n")
    print(text)
    wrote = "" if args.no_replay else f"{args.results / 'collisions.csv'} and "
    print(f"wrote {wrote}{args.results / 'collisions.md'}")
    return summary


if __name__ == "__main__":
    main()
