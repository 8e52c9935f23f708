"""Across training seeds: how often a recipe meets its targets, and its mean over runs.

    python -m studies.seeds STUDY_DIR [STUDY_DIR ...] [--variant REGEX]
                            [--success-target 0.90] [--collision-target 0.05]
                            [--min-train-success RATE]
                            [--out DIR] [--boot 10000] [--seed 0]

A study's table gives one row per variant with 95% intervals over its evaluation
episodes; when each variant is one training run of a recipe (``variant = "seed 12"``), those
intervals say nothing about the next training run. This entry point reads the
``episodes.csv`` of one or more study directories, keeps the variants whose name matches
``--variant`` (by default ``^seed \\d+$``: the final policies of ``auv_anneal.toml`` and
``auv_small.toml``), and reports, per (env, method) and study directory (each directory
one recipe), and pooled over the directories when there are several:

- one row per run: success and collision with Wilson intervals over its episodes, and
  whether its point estimates meet the targets;
- the runs meeting the success target, the collision target and both, ``k / n`` with a
  Wilson interval over runs (the probability that one more training run meets them);
- the mean success and collision over runs with a two-level percentile bootstrap interval
  (resample the runs, then each chosen run's episodes), so both the spread between training
  runs and each run's evaluation noise widen it; with a handful of runs it is a rough
  interval, and it is reported with the run count;
- the worst run (lowest success, highest collision);
- with several directories, each against the first (the reference recipe): the difference
  of the mean success and collision over runs, with a percentile interval from independent
  two-level bootstraps of the two recipes, and for each target count a two-sided Fisher
  exact test of ``k / n`` against the reference's (few runs give wide intervals and large
  p-values: they say how much the runs can tell, not that the recipes are equal), and how
  many runs per recipe a test at level 0.05 would need for 80% power if the observed
  per-run rates were the true ones (:func:`studies.stats.runs_for_power`; ``_runs_80``
  in ``compare.csv``, empty for equal counts): a planning figure for more seeds.

With ``--min-train-success RATE``, a selection rule that uses training data only: each
run's training success over its last ``log_window`` training episodes (``success_rate`` in
the ``summary.json`` that ``--train-missing`` writes beside the policy, the "train success"
of ``learners.reproduce --summary``) is added to the run table (``train_success``,
``accepted``), and the summary gains one row per study for its accepted runs alone
(``study`` = ``"<study>, train success >= RATE"``): what the recipe delivers when runs that
train poorly are retrained rather than shipped. The comparison stays on all runs. A
threshold chosen by looking at runs is tested only on runs trained after it was fixed.

Every run of a group must have been evaluated on the same scenes (the same ``seed`` column
values); otherwise their rates are not comparable and the command stops, naming the runs.
Runs are labelled ``<study directory name>/<variant>``. ``--out`` writes ``seeds.csv`` (one
row per run), ``summary.csv`` (one per group), ``compare.csv`` (one per recipe after the
first, with several directories) and ``seeds.md`` (the tables) there.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import fisher_exact

from safenav.metrics import wilson_interval
from studies.stats import runs_for_power
from studies.store import atomic_write, atomic_write_text
from studies.sweep import policy_dir
from studies.tables import fmt_rate, rate_cell

__all__ = ["SeedsError", "accepted_summary", "attach_train_success", "compare_studies",
           "load_runs", "run_table", "summarize_runs", "two_level_bootstrap"]

DEFAULT_VARIANT = r"^seed \d+$"
OUTCOMES = ("success", "collision", "timeout")


class SeedsError(ValueError):
    """Bad input to :mod:`studies.seeds`; the message says what to fix."""


@dataclass(frozen=True)
class Targets:
    success: float | None = None  # success rate >= this
    collision: float | None = None  # collision rate <= this


def load_runs(dirs, variant: str = DEFAULT_VARIANT) -> pd.DataFrame:
    """Episode rows of the variants matching ``variant`` in each study directory, with a
    ``run`` column ``<directory name>/<variant>``."""
    try:
        pattern = re.compile(variant)
    except re.error as e:
        raise SeedsError(f"--variant {variant!r} is not a regular expression: {e}") from None
    frames = []
    for d in map(Path, dirs):
        path = d / "episodes.csv"
        if not path.is_file():
            raise SeedsError(f"{path} does not exist: pass a study's output directory "
                             "(one holding episodes.csv), e.g. results/auv_small")
        rows = pd.read_csv(path)
        missing = {"env", "method", "variant", "seed", "outcome"} - set(rows.columns)
        if missing:
            raise SeedsError(f"{path} lacks the columns {sorted(missing)}: is it a study's "
                             "episodes.csv?")
        rows["variant"] = rows["variant"].fillna("").astype(str)
        keep = rows["variant"].map(lambda v: pattern.search(v) is not None)
        if not keep.any():
            names = sorted(set(rows["variant"]))
            raise SeedsError(f"no variant of {path} matches --variant {variant!r}; its "
                             f"variants: {names}")
        rows = rows[keep].copy()
        rows["study"] = d.resolve().name
        rows["run"] = rows["study"] + "/" + rows["variant"]
        frames.append(rows)
    runs = pd.concat(frames, ignore_index=True)
    for (env, method), g in runs.groupby(["env", "method"], sort=False):
        scenes = {run: frozenset(r["seed"]) for run, r in g.groupby("run", sort=False)}
        first, ref = next(iter(scenes.items()))
        differ = [run for run, s in scenes.items() if s != ref]
        if differ:
            raise SeedsError(f"{env} {method}: runs {differ} were evaluated on other scenes "
                             f"than {first}; compare runs evaluated on the same seeds")
    return runs


def run_table(runs: pd.DataFrame, targets: Targets = Targets()) -> pd.DataFrame:
    """One row per run: episodes, rates with Wilson intervals, and the targets it meets."""
    out = []
    for (env, method, study, run), g in runs.groupby(["env", "method", "study", "run"],
                                                     sort=False):
        row = {"env": env, "method": method, "study": study, "run": run, "episodes": len(g)}
        for name in OUTCOMES:
            row.update(rate_cell(g["outcome"], name))
        row.update(_meets(row["success"], row["collision"], targets))
        out.append(row)
    return pd.DataFrame(out)


def _meets(success: float, collision: float, targets: Targets) -> dict:
    out = {}
    if targets.success is not None:
        out["meets_success"] = bool(success >= targets.success)
    if targets.collision is not None:
        out["meets_collision"] = bool(collision <= targets.collision)
    if len(out) == 2:
        out["meets_both"] = out["meets_success"] and out["meets_collision"]
    return out


def two_level_bootstrap(counts: np.ndarray, rng: np.random.Generator, n_boot: int = 10000,
                        level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Percentile interval of the mean outcome rates over runs.

    ``counts`` is ``(runs, outcomes)``: each run's episode count per outcome. A replicate
    draws ``runs`` runs with replacement, then for each draw that run's episodes with
    replacement (a multinomial of its episode count and observed rates, drawn afresh for
    every draw, so a run drawn twice is resampled twice), and averages the rates. Returns
    ``(lo, hi)``, one entry per outcome."""
    boots = _bootstrap_means(counts, rng, n_boot)
    lo, hi = np.quantile(boots, [(1 - level) / 2, (1 + level) / 2], axis=0)
    return lo, hi


def _bootstrap_means(counts, rng: np.random.Generator, n_boot: int) -> np.ndarray:
    """``(n_boot, outcomes)`` replicates of the mean rates of :func:`two_level_bootstrap`."""
    counts = np.asarray(counts, dtype=np.int64)
    if counts.ndim != 2 or len(counts) == 0:
        raise SeedsError("need counts of shape (runs, outcomes) with at least one run")
    n = counts.sum(axis=1)
    if (n <= 0).any():
        raise SeedsError("every run needs at least one episode")
    p = counts / n[:, None]
    r = len(counts)
    idx = rng.integers(0, r, size=(n_boot, r))
    rates = np.empty((n_boot, r, counts.shape[1]))
    for j in range(r):
        at = idx == j
        draws = rng.multinomial(n[j], p[j], size=int(at.sum()))
        rates[at] = draws / n[j]
    return rates.mean(axis=1)


def summarize_runs(table: pd.DataFrame, n_boot: int = 10000, seed: int = 0) -> pd.DataFrame:
    """One row per (env, method, study) of :func:`run_table`'s rows, and per (env, method)
    over all studies (``study`` = ``"all"``) where there are several: target counts over
    runs, means with two-level intervals, and the worst run."""
    rng = np.random.default_rng(seed)
    out = []
    for (env, method), t_all in table.groupby(["env", "method"], sort=False):
        studies = list(dict.fromkeys(t_all["study"]))
        groups = [(st, t_all[t_all["study"] == st]) for st in studies]
        if len(studies) > 1:
            groups.append(("all", t_all))
        for study, t in groups:
            lo, hi = two_level_bootstrap(_counts(t), rng, n_boot)
            row = {"env": env, "method": method, "study": study, "runs": len(t)}
            for i, name in enumerate(OUTCOMES):
                row.update({f"mean_{name}": float(t[name].mean()),
                            f"mean_{name}_lo": float(lo[i]), f"mean_{name}_hi": float(hi[i])})
            row["worst_success"] = float(t["success"].min())
            row["worst_collision"] = float(t["collision"].max())
            for key in ("meets_success", "meets_collision", "meets_both"):
                if key in t:
                    k = int(t[key].sum())
                    klo, khi = wilson_interval(k, len(t))
                    row.update({key: k, f"{key}_lo": klo, f"{key}_hi": khi})
            out.append(row)
    return pd.DataFrame(out)


def attach_train_success(table: pd.DataFrame, dirs, min_train_success: float) -> pd.DataFrame:
    """``table`` with each run's ``train_success`` (its training ``summary.json``'s
    ``success_rate``, found under ``<study dir>/policies/``) and ``accepted``
    (``train_success >= min_train_success``)."""
    by_name = {Path(d).resolve().name: Path(d) for d in dirs}
    values = []
    for _, r in table.iterrows():
        variant = r["run"].removeprefix(r["study"] + "/")  # load_runs' label, inverted
        path = policy_dir(by_name[r["study"]], r["env"], variant, r["method"]) / "summary.json"
        if not path.is_file():
            raise SeedsError(f"{path} does not exist: --min-train-success reads each run's "
                             "training summary, which the study's --train-missing writes; "
                             "train the run there, or drop --min-train-success")
        try:
            values.append(float(json.loads(path.read_text())["success_rate"]))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as e:
            raise SeedsError(f"{path} holds no training success_rate ({e!r}): is it the "
                             "summary.json of a learners.train run?") from None
    out = table.assign(train_success=values)
    out["accepted"] = out["train_success"] >= min_train_success
    return out


def accepted_summary(table: pd.DataFrame, min_train_success: float, n_boot: int = 10000,
                     seed: int = 0) -> pd.DataFrame:
    """:func:`summarize_runs` of each study's accepted runs alone (``attach_train_success``
    first), one row per (env, method, study) with at least one accepted run."""
    frames = []
    for study in dict.fromkeys(table["study"]):
        t = table[(table["study"] == study) & table["accepted"]]
        if len(t):
            label = f"{study}, train success >= {min_train_success:g}"
            frames.append(summarize_runs(t.assign(study=label), n_boot, seed))
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


def _counts(t: pd.DataFrame) -> np.ndarray:
    """Each run's outcome counts, exact from its rates (k / n) and episode count."""
    return np.rint(t[list(OUTCOMES)].to_numpy() * t[["episodes"]].to_numpy()).astype(np.int64)


def compare_studies(table: pd.DataFrame, n_boot: int = 10000, seed: int = 0) -> pd.DataFrame:
    """Each study of :func:`run_table`'s rows against the first, per (env, method): the
    difference of the mean rates over runs (``study - reference``) with a percentile
    interval of the difference of independent two-level bootstraps, and a two-sided Fisher
    exact test of each target count. Empty with a single study."""
    rng = np.random.default_rng(seed)
    out = []
    for (env, method), t_all in table.groupby(["env", "method"], sort=False):
        studies = list(dict.fromkeys(t_all["study"]))
        ref_name, ref = studies[0], t_all[t_all["study"] == studies[0]]
        ref_mean = ref[list(OUTCOMES)].mean().to_numpy()
        for study in studies[1:]:
            t = t_all[t_all["study"] == study]
            diff = (_bootstrap_means(_counts(t), rng, n_boot)
                    - _bootstrap_means(_counts(ref), rng, n_boot))
            lo, hi = np.quantile(diff, [0.025, 0.975], axis=0)
            mean = t[list(OUTCOMES)].mean().to_numpy() - ref_mean
            row = {"env": env, "method": method, "study": study, "reference": ref_name,
                   "runs": len(t), "reference_runs": len(ref)}
            for i, name in enumerate(OUTCOMES):
                row.update({f"diff_{name}": float(mean[i]), f"diff_{name}_lo": float(lo[i]),
                            f"diff_{name}_hi": float(hi[i])})
            for key in ("meets_success", "meets_collision", "meets_both"):
                if key in t:
                    k, kr = int(t[key].sum()), int(ref[key].sum())
                    _, p = fisher_exact([[k, len(t) - k], [kr, len(ref) - kr]])
                    need = runs_for_power(k / len(t), kr / len(ref))
                    row.update({key: k, f"{key}_reference": kr, f"{key}_p": float(p),
                                f"{key}_runs_80": math.nan if need is None else need})
            out.append(row)
    return pd.DataFrame(out)


def _runs_80(n: float) -> str:
    return "equal counts" if math.isnan(n) else f"80% power at {int(n)} runs each"


def _pct(x: float) -> str:
    return f"{100 * x:.1f}"


def to_markdown(table: pd.DataFrame, summary: pd.DataFrame,
                compare: pd.DataFrame | None = None) -> str:
    """The run table, the summary and (if any rows) the comparison as markdown tables."""
    selected = "train_success" in table
    extra = " train success | accepted |" if selected else ""
    lines = ["| env | method | run | episodes | success % | collision % | meets |" + extra,
             "|---|---|---|---|---|---|---|" + "---|---|" * selected]
    for _, r in table.iterrows():
        meets = ", ".join(k.removeprefix("meets_") for k in ("meets_success", "meets_collision")
                          if bool(r.get(k, False))) or "-"
        rates = " | ".join(fmt_rate(r[o], r[f"{o}_lo"], r[f"{o}_hi"])
                           for o in ("success", "collision"))
        cells = (f" {r['train_success']:.2f} | {'yes' if r['accepted'] else 'no'} |"
                 if selected else "")
        lines.append(f"| {r['env']} | {r['method']} | {r['run']} | {r['episodes']} | "
                     f"{rates} | {meets} |" + cells)
    lines += ["", "| env | method | study | runs | mean success % | mean collision % "
              "| worst success % | worst collision % | meet success | meet collision | meet both |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for _, r in summary.iterrows():
        cells = []
        for key in ("meets_success", "meets_collision", "meets_both"):
            cells.append(f"{r[key]} / {r['runs']} [{_pct(r[key + '_lo'])}, "
                         f"{_pct(r[key + '_hi'])}]" if key in r else "-")
        lines.append(
            f"| {r['env']} | {r['method']} | {r['study']} | {r['runs']} | "
            + " | ".join(fmt_rate(r[f"mean_{o}"], r[f"mean_{o}_lo"], r[f"mean_{o}_hi"])
                         for o in ("success", "collision"))
            + f" | {_pct(r['worst_success'])} | "
            f"{_pct(r['worst_collision'])} | " + " | ".join(cells) + " |")
    if compare is not None and len(compare):
        lines += ["", "| env | method | study | vs | runs | success diff (points) "
                  "| collision diff (points) | meet collision (p) | meet both (p) |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for _, r in compare.iterrows():
            diffs = " | ".join(
                f"{100 * r[f'diff_{o}']:+.1f} [{100 * r[f'diff_{o}_lo']:+.1f}, "
                f"{100 * r[f'diff_{o}_hi']:+.1f}]" for o in ("success", "collision"))
            cells = [f"{r[k]} / {r['runs']} vs {r[k + '_reference']} / {r['reference_runs']} "
                     f"(p = {r[k + '_p']:.2f}; {_runs_80(r[k + '_runs_80'])})" if k in r else "-"
                     for k in ("meets_collision", "meets_both")]
            lines.append(f"| {r['env']} | {r['method']} | {r['study']} | {r['reference']} | "
                         f"{r['runs']} vs {r['reference_runs']} | {diffs} | "
                         + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _rate_arg(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0.0 <= x <= 1.0:
        raise argparse.ArgumentTypeError(f"{text} is a rate: give it in [0, 1] (0.9, not 90)")
    return x


def main(argv: list[str] | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    ap = argparse.ArgumentParser(prog="python -m studies.seeds", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("dirs", nargs="+", metavar="STUDY_DIR", help="study output directories")
    ap.add_argument("--variant", default=DEFAULT_VARIANT,
                    help=f"regular expression on variant names (default {DEFAULT_VARIANT!r})")
    ap.add_argument("--success-target", type=_rate_arg, default=None,
                    help="a run meets the success target when its success rate >= this")
    ap.add_argument("--collision-target", type=_rate_arg, default=None,
                    help="a run meets the collision target when its collision rate <= this")
    ap.add_argument("--min-train-success", type=_rate_arg, default=None, metavar="RATE",
                    help="also summarise each study's runs whose training success (last "
                         "log window of training episodes) is at least RATE")
    ap.add_argument("--out", default=None, help="write seeds.csv, summary.csv, seeds.md here")
    ap.add_argument("--boot", type=int, default=10000, help="bootstrap replicates")
    ap.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    args = ap.parse_args(argv)
    if args.boot < 100:
        ap.error(f"--boot {args.boot}: use at least 100 replicates")
    targets = Targets(args.success_target, args.collision_target)
    try:
        runs = load_runs(args.dirs, args.variant)
        table = run_table(runs, targets)
        if args.min_train_success is not None:
            table = attach_train_success(table, args.dirs, args.min_train_success)
    except SeedsError as e:
        sys.exit(f"studies.seeds: {e}")
    summary = summarize_runs(table, args.boot, args.seed)
    if args.min_train_success is not None:
        summary = pd.concat([summary, accepted_summary(table, args.min_train_success,
                                                       args.boot, args.seed)],
                            ignore_index=True)
    compare = compare_studies(table, args.boot, args.seed)
    text = to_markdown(table, summary, compare)
    print(text, end="")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        files = [("seeds.csv", table), ("summary.csv", summary)]
        if len(compare):
            files.append(("compare.csv", compare))
        for name, df in files:
            with atomic_write(out / name) as f:
                df.to_csv(f, index=False)
        atomic_write_text(out / "seeds.md", text)
        print(f"wrote {out}/" + ", ".join(name for name, _ in files) + ", seeds.md")
    return table, summary


if __name__ == "__main__":
    main()
