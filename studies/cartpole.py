"""CartPole, the CAC paper's first experiment: both policies stay inside the safe box.

    python -m studies.cartpole [--config FILE] [--train-missing] [--episodes N]

Evaluates the Stage-1 policy (``safety_only``: the intermediate safe policy), the final
CAC policy (``cac``), the other learned baselines (``goal_only``, ``balanced``,
``unrestricted``) and the LQR ``nominal`` reference on ``safenav/CartPoleSafe-v0``
(``studies/configs/cartpole.toml``). Reported per method: episodes that stayed inside the
bounds ``|x| <= x_max, |theta| <= theta_max`` (no ``collision`` outcome, ``min_h >= 0``),
success (``|x - target| <= goal_tolerance`` at the time limit) and the final distance to
the target; ``figures/cartpole`` plots the recorded trajectories with the bounds. Writes
``results/cartpole/``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pandas as pd

from studies import sweep
from studies.figures import cartpole_figure
from studies.store import atomic_write_text
from studies.tables import to_markdown

CONFIG = Path(__file__).resolve().parent / "configs" / "cartpole.toml"


def bounds_summary(study, rows: pd.DataFrame, out: Path) -> list[str]:
    """``bounds.json`` (for the figure) and the per-method inside-the-bounds numbers."""
    import safenav
    from studies.spec import coerce_env_options

    spec = study.runs[0]
    cfg = dataclasses.replace(safenav.env_class(spec.env_id).default_config,
                              **coerce_env_options(spec.env_id, spec.env_options))
    atomic_write_text(out / "bounds.json", json.dumps(
        {"x_max": cfg.x_max, "theta_max": cfg.theta_max, "target": cfg.target,
         "goal_tolerance": cfg.goal_tolerance}))
    table = []
    for method, g in rows.groupby("method", sort=False):
        table.append({
            "method": method, "episodes": len(g),
            "inside bounds": f"{int((g.outcome != 'collision').sum())}/{len(g)}",
            "min h >= 0": f"{int((g.min_h >= 0).sum())}/{len(g)}",
            "reached target": f"{int((g.outcome == 'success').sum())}/{len(g)}",
            "final |x - target| m": f"{g.final_goal_distance.mean():.3f}"})
    md = to_markdown(pd.DataFrame(table))
    print(md)
    atomic_write_text(out / "bounds_table.md", md)
    return ["Inside the safe box and at the target:", "", md]


def main(argv: list[str] | None = None):
    return sweep.main("cartpole", __doc__, CONFIG, argv, figures=cartpole_figure,
                      post=bounds_summary)


if __name__ == "__main__":
    main()
