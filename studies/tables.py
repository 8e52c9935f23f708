"""Episode rows -> comparison table cells (DESIGN.md §3), and their renderings."""

from __future__ import annotations

import numpy as np
import pandas as pd

from safenav.metrics import bootstrap_ci, wilson_interval

__all__ = ["display_table", "fmt_rate", "rate_cell", "summarize", "to_latex", "to_markdown"]


def rate_cell(outcomes: pd.Series, name: str) -> dict:
    """``{name, name_lo, name_hi}``: the share of ``outcomes`` equal to ``name`` and its 95%
    Wilson interval."""
    k, n = int((outcomes == name).sum()), len(outcomes)
    lo, hi = wilson_interval(k, n)
    return {f"{name}": k / n if n else float("nan"), f"{name}_lo": lo, f"{name}_hi": hi}


def summarize(rows: pd.DataFrame, by=("env", "method"), seed: int = 0) -> pd.DataFrame:
    """One table row per group: rates with 95% Wilson intervals, means with bootstrap CIs."""
    rng = np.random.default_rng(seed)
    out = []
    for key, g in rows.groupby(list(by), sort=False):
        cell = dict(zip(by, key if isinstance(key, tuple) else (key,), strict=True))
        cell["episodes"] = len(g)
        for name in ("success", "collision", "timeout"):
            cell.update(rate_cell(g["outcome"], name))
        for col in ("spl", "path_length", "min_clearance", "mean_clearance", "cbf_violations",
                    "interventions"):
            cell[col] = float(g[col].mean())
            cell[f"{col}_lo"], cell[f"{col}_hi"] = bootstrap_ci(g[col], rng)
        cell["step_ms_median"] = float(g["median_step_ms"].median())
        cell["step_ms_p90"] = float(g["p90_step_ms"].median())
        out.append(cell)
    return pd.DataFrame(out)


def fmt_rate(r, lo, hi) -> str:
    """A rate and its interval in percent: ``"92.8 [90.2, 94.8]"``."""
    return f"{100 * r:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def display_table(summary: pd.DataFrame, by=("env", "method")) -> pd.DataFrame:
    """Human-readable columns (percentages with intervals); ``by`` names the key columns."""
    rows = []
    for _, c in summary.iterrows():
        rows.append({
            **{k: c[k] for k in by}, "n": int(c["episodes"]),
            "success %": fmt_rate(c["success"], c["success_lo"], c["success_hi"]),
            "collision %": fmt_rate(c["collision"], c["collision_lo"], c["collision_hi"]),
            "timeout %": fmt_rate(c["timeout"], c["timeout_lo"], c["timeout_hi"]),
            "SPL": f"{c['spl']:.3f}",
            "path m": f"{c['path_length']:.2f}",
            "min clear m": f"{c['min_clearance']:.3f}",
            "mean clear m": f"{c['mean_clearance']:.3f}",
            "CBF viol/ep": f"{c['cbf_violations']:.2f}",
            "interv/ep": f"{c['interventions']:.1f}",
            "ms/step med": f"{c['step_ms_median']:.3f}",
            "ms/step p90": f"{c['step_ms_p90']:.3f}",
        })
    return pd.DataFrame(rows)


def to_markdown(df: pd.DataFrame) -> str:
    """A GitHub Markdown table (no optional dependency)."""
    cols = list(df.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    lines += ["| " + " | ".join(str(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def to_latex(df: pd.DataFrame) -> str:
    cols = list(df.columns)
    esc = lambda s: str(s).replace("%", r"\%").replace("_", r"\_")  # noqa: E731
    lines = [r"\begin{tabular}{" + "l" * 2 + "r" * (len(cols) - 2) + "}", r"\toprule",
             " & ".join(esc(c) for c in cols) + r" \\", r"\midrule"]
    lines += [" & ".join(esc(v) for v in row) + r" \\" for row in df.itertuples(index=False)]
    lines += [r"\bottomrule", r"\end{tabular}"]
    return "\n".join(lines) + "\n"
