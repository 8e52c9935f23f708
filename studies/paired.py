"""Two methods on the same scenes: the per-run change, paired scene by scene.

    python -m studies.paired STUDY_DIR [STUDY_DIR ...] --base cac --other cac+cert
                             [--variant REGEX] [--out DIR] [--boot 10000] [--seed 0]

A study that evaluates two methods on every variant (each variant one training run, e.g.
``auv_cert.toml``: CAC with and without a filter) runs both on the same seeded scenes, so
each scene is a matched pair. For every variant matching ``--variant`` (default: all) this
reports both methods' success and collision rates, the change (``other - base``, points),
and for each outcome the discordant scenes (``fixed``: the base failed the outcome's test
and the other passed; ``broken``: the reverse; for collision, "passed" means no collision)
with the two-sided exact McNemar test (a binomial test of ``fixed`` out of ``fixed +
broken`` at 1/2), and the share of the other method's steps at which it intervened
(a filter changing the action; from the rows' ``interventions`` and ``steps``). Over the
variants: how many improve, how many get worse, and the mean change with a two-level
percentile bootstrap interval (resample the variants, then each chosen variant's paired
scenes), so when the variants are training runs the spread between runs widens it as
much as the scenes do. (When they are settings of one policy,
e.g. ``auv_cert_shift.toml``'s currents, the interval is over those settings.)

Several study directories are read as one: two methods trained by different studies (e.g.
CAC in ``auv_gamma_forward`` and ``goal_only`` in ``auv_gamma_forward_baselines``) pair on
the variants and scene seeds the studies share. A pair counts only when it is the same
scene: where both rows carry ``shortest_path`` (a function of the scene alone) they must
agree, so studies that drew different scenes under one seed (other env options) fail
with a message instead of pairing unlike scenes.

With ``--other-suffix SUFFIX`` the other side is a variant, not a method: the rows of
``--other`` in the variant named ``<name><SUFFIX>`` pair with ``--base``'s rows in the
variant ``<name>`` (e.g. ``seed 57`` of ``auv_gamma_forward`` against ``seed 57,
j1_entropy`` of ``auv_recovery_entropy``: one training seed rerun with one option
changed), and the two may name the same method; ``--variant`` matches ``<name>``.

Writes ``paired.csv`` (one row per variant), ``paired_summary.csv`` and ``paired.md`` to
``--out`` (default ``STUDY_DIR/paired_<base>_vs_<other>`` of the first directory).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import binomtest

from studies.store import atomic_write, atomic_write_text

__all__ = ["PairedError", "load_pairs", "main", "pair_table", "summarize_pairs", "to_markdown"]

OUTCOMES = ("success", "collision")
KEY = ["env", "variant", "seed", "repeat"]


class PairedError(ValueError):
    """Bad input to the paired comparison; the message says what to pass instead."""


def _read_episodes(study_dir) -> pd.DataFrame:
    path = Path(study_dir) / "episodes.csv"
    if not path.is_file():
        raise PairedError(f"{path} does not exist: pass a study's output directory (one "
                          f"holding episodes.csv), e.g. results/auv_cert")
    rows = pd.read_csv(path)
    missing = {"env", "method", "variant", "seed", "outcome"} - set(rows.columns)
    if missing:
        raise PairedError(f"{path} lacks the columns {sorted(missing)}: is it a study's "
                          f"episodes.csv?")
    rows["variant"] = rows["variant"].fillna("").astype(str)
    if "repeat" not in rows:
        rows["repeat"] = 0
    rows["study_dir"] = str(study_dir)
    return rows


def load_pairs(study_dir, base: str, other: str, variant: str = "",
               other_suffix: str = "") -> pd.DataFrame:
    """One row per (env, variant, scene) evaluated by both methods: ``base_<outcome>`` and
    ``other_<outcome>`` indicators (1 or 0) for each outcome of :data:`OUTCOMES`.

    ``study_dir`` is one study's output directory or a list of them, read as one. With
    ``other_suffix`` the other side is ``other``'s rows in the variants named ``<name>`` +
    ``other_suffix``, paired with ``base``'s in ``<name>`` (module docstring)."""
    dirs = [study_dir] if isinstance(study_dir, str | Path) else list(study_dir)
    if not dirs:
        raise PairedError("no study directory given: pass at least one (e.g. results/auv_cert)")
    where = dirs[0] if len(dirs) == 1 else " + ".join(str(d) for d in dirs)
    try:
        pattern = re.compile(variant)
    except re.error as e:
        raise PairedError(f"--variant {variant!r} is not a regular expression: {e}") from None
    if base == other and not other_suffix:
        raise PairedError(f"--base and --other are both {base!r}: name two methods, or "
                          f"pass --other-suffix to pair two variants of one method")
    rows = pd.concat([_read_episodes(d) for d in dirs], ignore_index=True)
    methods = sorted(set(rows["method"]))
    for m in (base, other):
        if m not in methods:
            raise PairedError(f"{where} has no rows of method {m!r}; its methods: {methods}")
    sides = []
    for side, m in (("base", base), ("other", other)):
        r = rows[rows["method"] == m]
        if other_suffix:
            suffixed = r["variant"].str.endswith(other_suffix)
            if side == "base":
                r = r[~suffixed]
            elif not suffixed.any():
                raise PairedError(f"{where}: no variant of method {m!r} ends with "
                                  f"{other_suffix!r}; its variants: "
                                  f"{sorted(set(r['variant']))}")
            else:
                r = r[suffixed].assign(
                    variant=r.loc[suffixed, "variant"].str[:-len(other_suffix)])
        r = r[r["variant"].map(lambda v: pattern.search(v) is not None)]
        dup = r.duplicated(KEY, keep=False)
        if dup.any():
            first = r[dup].iloc[0]
            in_dirs = sorted(set(r[dup]["study_dir"]))
            raise PairedError(
                f"{where}: method {m!r} has scene {first['seed']} of variant "
                f"{first['variant']!r} twice" + (
                    f", in {in_dirs}: pass only one study that evaluates {m!r} on that "
                    f"variant" if len(in_dirs) > 1 else " in one variant"))
        cols = {f"{side}_{o}": (r["outcome"] == o).astype(int) for o in OUTCOMES}
        for c in ("steps", "interventions", "shortest_path"):
            if c in r:
                cols[f"{side}_{c}"] = r[c]
        sides.append(pd.concat([r[KEY], pd.DataFrame(cols, index=r.index)], axis=1))
    pairs = sides[0].merge(sides[1], on=KEY, how="inner")
    if pairs.empty:
        raise PairedError(f"no scene of {where} was evaluated by both {base!r} and "
                          f"{other + other_suffix!r}"
                          + (f" in a variant matching {variant!r}" if variant else ""))
    if {"base_shortest_path", "other_shortest_path"} <= set(pairs.columns):
        a, b = pairs["base_shortest_path"], pairs["other_shortest_path"]
        unlike = a.notna() & b.notna() & ~np.isclose(a, b, rtol=1e-9, atol=1e-9)
        if unlike.any():
            r = pairs[unlike].iloc[0]
            raise PairedError(
                f"{where}: scene {r['seed']} of variant {r['variant']!r} is not the same "
                f"scene for {base!r} and {other!r} (shortest path {r['base_shortest_path']:.4g}"
                f" m against {r['other_shortest_path']:.4g} m; {int(unlike.sum())} pairs "
                f"differ): the studies drew their scenes with different env options; pair "
                f"only studies evaluated on the same scenes")
        pairs = pairs.drop(columns=["base_shortest_path", "other_shortest_path"])
    return pairs


def _mcnemar(fixed: int, broken: int) -> float:
    n = fixed + broken
    return 1.0 if n == 0 else float(binomtest(fixed, n, 0.5).pvalue)


def pair_table(pairs: pd.DataFrame) -> pd.DataFrame:
    """One row per (env, variant): rates of both methods, the change, the discordant
    scenes and the McNemar p-value of each outcome."""
    out = []
    for (env, var), g in pairs.groupby(["env", "variant"], sort=False):
        row = {"env": env, "variant": var, "n": len(g)}
        if {"other_steps", "other_interventions"} <= set(g.columns):
            # Share of the other method's steps where its filter changed the action.
            row["other_intervened"] = g["other_interventions"].sum() / g["other_steps"].sum()
        for o in OUTCOMES:
            b, t = g[f"base_{o}"].to_numpy(), g[f"other_{o}"].to_numpy()
            good_b, good_t = (b, t) if o == "success" else (1 - b, 1 - t)
            fixed = int(((good_b == 0) & (good_t == 1)).sum())
            broken = int(((good_b == 1) & (good_t == 0)).sum())
            row |= {f"base_{o}": b.mean(), f"other_{o}": t.mean(),
                    f"change_{o}": t.mean() - b.mean(), f"fixed_{o}": fixed,
                    f"broken_{o}": broken, f"p_{o}": _mcnemar(fixed, broken)}
        out.append(row)
    return pd.DataFrame(out)


def _boot_mean_change(groups: list[np.ndarray], rng: np.random.Generator,
                      n_boot: int) -> np.ndarray:
    """Replicates of the mean over runs of each run's mean paired difference."""
    r = len(groups)
    means = np.empty(n_boot)
    for i in range(n_boot):
        pick = rng.integers(0, r, size=r)
        means[i] = np.mean([groups[j][rng.integers(0, len(groups[j]), len(groups[j]))].mean()
                            for j in pick])
    return means


def summarize_pairs(pairs: pd.DataFrame, table: pd.DataFrame, n_boot: int = 10000,
                    seed: int = 0) -> pd.DataFrame:
    """Per env and outcome, over the runs: runs better / worse / unchanged, the mean of
    both methods' rates, the mean change and its two-level bootstrap interval."""
    rng = np.random.default_rng(seed)
    out = []
    for env, t in table.groupby("env", sort=False):
        g = pairs[pairs["env"] == env]
        for o in OUTCOMES:
            sign = 1 if o == "success" else -1  # a better run: more success, fewer collisions
            change = t[f"change_{o}"].to_numpy()
            groups = [(v[f"other_{o}"] - v[f"base_{o}"]).to_numpy(dtype=float)
                      for _, v in g.groupby("variant", sort=False)]
            boots = _boot_mean_change(groups, rng, n_boot)
            lo, hi = np.quantile(boots, [0.025, 0.975])
            out.append({"env": env, "outcome": o, "runs": len(t),
                        "better": int((sign * change > 0).sum()),
                        "worse": int((sign * change < 0).sum()),
                        "same": int((change == 0).sum()),
                        "base_mean": t[f"base_{o}"].mean(), "other_mean": t[f"other_{o}"].mean(),
                        "mean_change": change.mean(), "change_lo": lo, "change_hi": hi})
    return pd.DataFrame(out)


def _pts(x: float) -> str:
    return f"{100 * x:+.1f}"


def to_markdown(table: pd.DataFrame, summary: pd.DataFrame, base: str, other: str) -> str:
    lines = [f"# {other} against {base}, paired on the same scenes\n",
             f"| env | variant | n | {base} success % | {other} success % | change | "
             f"fixed / broken | McNemar p | {base} collision % | {other} collision % | "
             f"change | fixed / broken | McNemar p | {other} steps intervened % |",
             "|" + "---|" * 14]
    for _, r in table.iterrows():
        cells = [r["env"], r["variant"], str(r["n"])]
        for o in OUTCOMES:
            cells += [f"{100 * r[f'base_{o}']:.1f}", f"{100 * r[f'other_{o}']:.1f}",
                      _pts(r[f"change_{o}"]), f"{r[f'fixed_{o}']} / {r[f'broken_{o}']}",
                      f"{r[f'p_{o}']:.3g}"]
        share = r.get("other_intervened", float("nan"))
        cells.append("n/a" if pd.isna(share) else f"{100 * share:.1f}")
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Over the variants (change: mean over variants, points, 95% two-level "
              "bootstrap interval; better / worse / same: variants):", "",
              f"| env | outcome | variants | better / worse / same | {base} mean % | "
              f"{other} mean % | mean change [95%] |", "|" + "---|" * 7]
    for _, s in summary.iterrows():
        lines.append(f"| {s['env']} | {s['outcome']} | {s['runs']} | {s['better']} / "
                     f"{s['worse']} / {s['same']} | {100 * s['base_mean']:.1f} | "
                     f"{100 * s['other_mean']:.1f} | {_pts(s['mean_change'])} "
                     f"[{_pts(s['change_lo'])}, {_pts(s['change_hi'])}] |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> tuple[pd.DataFrame, pd.DataFrame]:
    ap = argparse.ArgumentParser(prog="python -m studies.paired", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("study_dir", metavar="STUDY_DIR", nargs="+",
                    help="a study's output directory; several are read as one")
    ap.add_argument("--base", required=True, help="the reference method (e.g. cac)")
    ap.add_argument("--other", required=True, help="the method compared to it (e.g. cac+cert)")
    ap.add_argument("--variant", default="",
                    help="regular expression on variant names (default: every variant)")
    ap.add_argument("--other-suffix", default="",
                    help="pair --other's variant '<name><SUFFIX>' with --base's variant "
                         "'<name>' (e.g. ', j1_entropy'): one method, an option changed")
    ap.add_argument("--out", default=None,
                    help="output directory (default STUDY_DIR/paired_<base>_vs_<other> of "
                         "the first STUDY_DIR)")
    ap.add_argument("--boot", type=int, default=10000, help="bootstrap replicates")
    ap.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    args = ap.parse_args(argv)
    if args.boot < 100:
        ap.error(f"--boot {args.boot}: use at least 100 replicates")
    try:
        pairs = load_pairs(args.study_dir, args.base, args.other, args.variant,
                           args.other_suffix)
    except PairedError as e:
        sys.exit(f"studies.paired: {e}")
    table = pair_table(pairs)
    summary = summarize_pairs(pairs, table, args.boot, args.seed)
    other = args.other + args.other_suffix
    text = to_markdown(table, summary, args.base, other)
    print(text, end="")
    out = Path(args.out) if args.out else Path(args.study_dir[0]) / re.sub(
        r"[^A-Za-z0-9_.-]+", "_", f"paired_{args.base}_vs_{other}")
    out.mkdir(parents=True, exist_ok=True)
    for name, df in (("paired.csv", table), ("paired_summary.csv", summary)):
        with atomic_write(out / name) as f:
            df.to_csv(f, index=False)
    atomic_write_text(out / "paired.md", text)
    print(f"wrote {out}/paired.csv, paired_summary.csv, paired.md")
    return table, summary


if __name__ == "__main__":
    main()
