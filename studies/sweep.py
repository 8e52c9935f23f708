"""Shared driver of the variant studies (robustness, ablations, cartpole).

Each is a study file whose ``[[variants]]`` are the sweep's points; this module runs it
through :mod:`studies.runner`, optionally trains the learned policies a variant lacks
(``--train-missing``: the study's ``[train]`` budget plus the variant's ``train`` table,
into ``<out>/policies/<env>/<variant>/<method>/``; ``--variant NAME`` keeps only the named
variants, for training and evaluation alike), and writes ``table.{csv,md,tex}`` of
:func:`studies.tables.summarize` by (env, method, variant), figures and a README naming
the command.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path

import pandas as pd

from studies.runner import add_backend_args, run_study, study_overrides
from studies.spec import Study, StudyError, _deep_merge, coerce_env_options, load_study
from studies.store import atomic_write, atomic_write_text
from studies.tables import display_table, summarize, to_latex, to_markdown

BY = ("env", "method", "variant")


def policy_dir(out: Path, env_id: str, variant: str, method: str) -> Path:
    return out / "policies" / env_id.split("/")[-1] / variant / method


def local_checkpoints(study: Study, out: Path) -> dict[str, dict[str, dict[str, str]]]:
    """Policies trained earlier by ``--train-missing`` for the variants that lack one."""
    found: dict[str, dict[str, dict[str, str]]] = {}
    for variant, env_id, method in study.missing_by_variant:
        d = policy_dir(out, env_id, variant, method)
        if (d / "policy.npz").exists():
            found.setdefault(variant, {}).setdefault(method, {})[env_id] = str(d)
    return found


def load_resolved(config: Path, out: Path, **kw) -> Study:
    """The study in ``config`` with the variant policies that ``--train-missing`` left in
    ``out`` (keywords: :func:`studies.spec.parse_study`)."""
    probe = load_study(config, **{**kw, "check_build": False})
    return load_study(config, variant_checkpoints=local_checkpoints(probe, out), **kw)


def train_kwargs(table: dict) -> dict:
    """A TOML ``[train]`` table as ``learners.train`` keywords (arrays become tuples)."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()}


def train_table(study: Study, variant: str, method: str) -> dict:
    """The TrainConfig overrides of one missing policy: the study's ``[train]`` table, its
    ``method.<name>`` overrides, then the variant's ``train`` table."""
    base = {k: v for k, v in study.train.items() if k != "method"}
    per_method = study.train.get("method", {})  # tables checked at load (spec)
    return {**base, **per_method.get(method, {}), **study.variant_train.get(variant, {})}


def _train_one(job: dict) -> float:
    """One ``learners.train`` call of :func:`train_missing`; returns its wall time in s."""
    import learners

    t0 = time.perf_counter()
    learners.train(**{"progress": False, **job})
    return time.perf_counter() - t0


def train_missing(study: Study, out: Path, log=print, workers: int = 1) -> None:
    """Train every learned policy a variant lacks, ``workers`` trainings at a time (each in
    its own process, one torch thread; a finished policy is never retrained)."""
    jobs = []
    for variant, env_id, method in study.missing_by_variant:
        d = policy_dir(out, env_id, variant, method)
        if (d / "policy.npz").exists():
            continue
        cfg = train_kwargs(train_table(study, variant, method))
        steps = int(cfg.pop("steps", 20_000))
        seed = int(cfg.pop("seed", 0))  # a variant may train another seed
        # The policy is trained on the variant's environment (e.g. its alpha0), plus the
        # training-only options of its `train.env_options` (e.g. exploring starts).
        train_only = cfg.pop("env_options", {})
        eval_opts = variant_env_options(study, variant, env_id)
        env_opts = coerce_env_options(env_id, _deep_merge(eval_opts, train_only))
        if train_only:  # recorded for studies.select, which validates on the eval env
            cfg["eval_env_kwargs"] = coerce_env_options(env_id, eval_opts)
        log(f"training {method} on {env_id} for variant {variant} (seed {seed}, {steps} "
            f"env steps, {cfg or 'defaults'}"
            + (f", training-only env options {train_only}" if train_only else "")
            + f") into {d}")
        jobs.append(dict(env=env_id, method=method, seed=seed, steps=steps, out=d,
                         env_kwargs=env_opts, **cfg))
    run_trainings(jobs, workers, log)


def run_trainings(jobs: list[dict], workers: int = 1, log=print) -> None:
    """Run ``learners.train(**job)`` for every job, ``workers`` at a time (one process each;
    the others keep training when one fails, and every failure is reported at the end)."""
    if workers <= 1 or len(jobs) <= 1:
        for job in jobs:
            log(f"  trained {job['out']} in {_train_one(job):.0f} s")
        return
    import concurrent.futures as cf
    import multiprocessing as mp

    failed = []
    from learners.training import exit_with_parent

    with cf.ProcessPoolExecutor(min(workers, len(jobs)), mp_context=mp.get_context("spawn"),
                                initializer=exit_with_parent) as ex:
        futures = {ex.submit(_train_one, job): job for job in jobs}
        for fut in cf.as_completed(futures):
            job = futures[fut]
            try:
                log(f"  trained {job['out']} in {fut.result():.0f} s")
            except Exception as e:
                failed.append(f"{job['out']}: {type(e).__name__}: {e}")
                log(f"  FAILED {job['out']}: {e}")
    if failed:
        raise RuntimeError("training failed for " + "; ".join(failed))


def variant_env_options(study: Study, variant: str, env_id: str) -> dict:
    """The raw environment options of ``variant`` on ``env_id`` (study file, then variant)."""
    doc = tomllib.loads(study.source)
    base = doc.get("env_options", {}).get(env_id, {})
    for v in doc.get("variants", []):
        if v["name"] == variant:
            return _deep_merge(base, v.get("env_options", {}))
    return base


def main(name: str, doc: str, config: Path, argv: list[str] | None = None,
         figures: Callable[[Path], list[Path]] | None = None,
         post: Callable[[Study, pd.DataFrame, Path], list[str]] | None = None) -> pd.DataFrame:
    ap = argparse.ArgumentParser(prog=f"python -m studies.{name}",
                                 description=doc.splitlines()[0])
    ap.add_argument("--config", type=Path, default=config)
    ap.add_argument("--profile", default=None, help="apply [profiles.NAME] (e.g. quick)")
    ap.add_argument("--episodes", type=int, default=None)
    ap.add_argument("--methods", default=None, help="comma-separated subset")
    ap.add_argument("--envs", default=None, help="comma-separated subset")
    ap.add_argument("--train-missing", action="store_true",
                    help="train the learned policies a variant lacks (study [train] budget)")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME",
                    help="train and evaluate only this variant (repeatable; default: all). "
                         "episodes.csv and the tables then hold these variants only; the "
                         "journal keeps every episode, and a run without --variant "
                         "tabulates them all, running nothing twice")
    add_backend_args(ap)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    command = shlex.join(["python", "-m", f"studies.{name}",
                          *(argv if argv is not None else sys.argv[1:])])
    overrides = study_overrides(args)
    kw = {"profile": args.profile, "overrides": overrides, "skip_unavailable": True,
          "only_variants": args.variant or None}
    try:
        probe = load_study(args.config, check_build=False, **kw)
    except StudyError as e:  # a bad file, --variant, --methods or --envs: say which
        raise SystemExit(str(e)) from None
    out = args.out or Path("results") / probe.name
    if args.train_missing:
        train_missing(probe, out, workers=args.workers)
    study = load_resolved(args.config, out, **kw)
    notes = [f"skipped {label}: {why}" for label, why in study.skipped]
    if study.missing_by_variant:
        # (with --train-missing already given, the study file gained a variant meanwhile)
        train_cmd = command if args.train_missing else f"{command} --train-missing"
        print(f"note: {len(study.missing_by_variant)} learned (variant, env, method) "
              f"combinations have no checkpoint and were skipped; `{train_cmd}` "
              f"trains them with the study's [train] budget")
    if not study.runs:
        print(f"{name}: nothing to run")
        return pd.DataFrame()
    rows = run_study(study, out, backend=args.backend, workers=args.workers,
                     address=args.address, fresh=args.fresh, progress=not args.no_progress,
                     command=command)
    summary = summarize(rows, by=BY)
    table = display_table(summary, by=BY)
    with atomic_write(out / "table.csv") as f:
        summary.to_csv(f, index=False)
    atomic_write_text(out / "table.md", to_markdown(table))
    atomic_write_text(out / "table.tex", to_latex(table))
    print(to_markdown(table))
    extra = post(study, rows, out) if post else []
    if figures is not None:
        for p in figures(out):
            print(f"wrote {p}")
    elapsed = time.perf_counter() - t0
    atomic_write_text(out / "README.md", "\n".join([
        f"# {name}: {study.description}", "", "Regenerate (resumes; `--fresh` restarts):", "",
        f"```bash\n{command}\n```", "",
        f"{len(study.episode_seeds)} held-out episodes per (env, method, variant); "
        f"{len(study.runs)} runs; last invocation {elapsed / 60:.1f} min. `table.csv` holds "
        "every statistic with its 95% interval bounds; `figures/` is regenerated by "
        "`python -m studies.figures`.", "", *extra,
        *(["Notes:", "", *[f"- {n}" for n in notes]] if notes else [])]) + "\n")
    print(f"{name}: {len(rows)} episodes, {elapsed / 60:.1f} min -> {out}")
    return summary
