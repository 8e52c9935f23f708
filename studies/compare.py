"""The main comparison table: every method through ``safenav.rollout`` on shared seeds.

    python -m studies.compare [--episodes N] [--methods nominal,...] [--out results/compare]

Writes ``episodes.csv`` (one row per episode) and ``table.{csv,md,tex}`` into ``--out`` and
prints the Markdown table.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import gymnasium as gym
import pandas as pd

import controllers
import safenav
from studies.tables import display_table, summarize, to_latex, to_markdown

ENVS = ("safenav/Nav2D-v0", "safenav/AUV2D-v0", "safenav/CartPoleSafe-v0")


def main(argv: list[str] | None = None) -> pd.DataFrame:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--methods", default="nominal")
    ap.add_argument("--envs", default=",".join(ENVS))
    ap.add_argument("--out", type=Path, default=Path("results/compare"))
    args = ap.parse_args(argv)
    frames = []
    for env_id in args.envs.split(","):
        env = gym.make(env_id)
        for method in args.methods.split(","):
            rows = safenav.rollout(controllers.make(method, env), env, range(args.episodes),
                                   progress=True, desc=f"{env_id} {method}")
            rows.insert(0, "method", method)
            rows.insert(0, "env", env_id)
            frames.append(rows)
    episodes = pd.concat(frames, ignore_index=True)
    summary = summarize(episodes)
    table = display_table(summary)
    args.out.mkdir(parents=True, exist_ok=True)
    episodes.to_csv(args.out / "episodes.csv", index=False)
    summary.to_csv(args.out / "table.csv", index=False)
    (args.out / "table.md").write_text(to_markdown(table))
    (args.out / "table.tex").write_text(to_latex(table))
    print(to_markdown(table))
    return summary


if __name__ == "__main__":
    main()
