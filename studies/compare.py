"""The main comparison table: every method through ``safenav.rollout`` on shared seeds.

    python -m studies.compare [--config FILE] [--full] [--episodes N] [--methods a,b]
                              [--train-missing] [--backend local|ray] [--workers N] [--out DIR]

Runs the study in ``--config`` (default ``studies/configs/compare.toml``: Nav2D and AUV2D;
``nominal, cbf_qp, mpc_cbf, cac, cac+shield, cac+cert, safety_only, goal_only,
balanced, unrestricted``) through :mod:`studies.runner` (resumable; ``--fresh`` starts over), then
writes into ``--out`` (default ``results/compare/``):

- ``episodes.csv`` — one row per episode; ``table.csv`` — every statistic with its
  interval bounds; ``table.md`` and ``table.tex`` — the rendered table;
- ``figures/`` — trajectories of every method on the same scenes, the latency plot and
  the training curves of the learned methods' logs (:mod:`studies.figures`);
- ``README.md`` — the command that produced the folder, and what was skipped or trained.

Methods that cannot run here are skipped with a printed note, never a crash: a controller
module not written yet, or a learned method with no checkpoint. Learned methods use
``learners.pretrained`` weights; without them, policies trained earlier by
``--train-missing`` into ``<out>/policies/`` are used, and ``--train-missing`` trains the
missing ones with the study's ``[train]`` budget (saying so: such numbers are not
representative of the method).
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

import pandas as pd

from studies.runner import add_backend_args, run_study, study_overrides
from studies.spec import Study, load_study
from studies.store import atomic_write, atomic_write_text
from studies.tables import display_table, summarize, to_latex, to_markdown

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
DEFAULT_CONFIG = CONFIG_DIR / "compare.toml"


def _short(env_id: str) -> str:
    return env_id.split("/")[-1]


def local_policy_dir(out: Path, env_id: str, method: str) -> Path:
    return out / "policies" / _short(env_id) / method


def train_missing(study: Study, out: Path, log=print, workers: int = 1) -> None:
    """Train each learned method lacking weights with the study's short ``[train]`` budget
    (``workers`` trainings at a time)."""
    from studies.spec import coerce_env_options
    from studies.sweep import run_trainings, train_kwargs, train_table, variant_env_options

    jobs = []
    for env_id, method in study.missing_checkpoints:
        d = local_policy_dir(out, env_id, method)
        if (d / "policy.npz").exists():
            continue
        cfg = train_kwargs(train_table(study, "default", method))
        steps = int(cfg.pop("steps", 20_000))
        log(f"training a SHORT {method} policy on {env_id} ({steps} env steps) into {d}: "
            f"not the shipped weights; its numbers are not representative")
        env_kwargs = coerce_env_options(env_id, variant_env_options(study, "default", env_id))
        jobs.append(dict(env=env_id, method=method, seed=0, steps=steps, out=d,
                         env_kwargs=env_kwargs, **cfg))
    run_trainings(jobs, workers, log)


def _local_checkpoints(study_kwargs: dict, path: Path, out: Path) -> tuple[dict, list[str]]:
    """Checkpoints in ``out/policies`` for learned methods that have no other checkpoint."""
    probe = load_study(path, skip_unavailable=True, check_build=False, **study_kwargs)
    extra: dict[str, dict[str, str]] = {}
    notes = []
    for env_id, method in probe.missing_checkpoints:
        d = local_policy_dir(out, env_id, method)
        if (d / "policy.npz").exists():
            extra.setdefault(method, {})[env_id] = str(d)
            notes.append(f"{method} on {env_id}: SHORT policy trained by --train-missing "
                         f"({d}), not the shipped weights")
    return extra, notes


def _readme(study: Study, command: str, notes: list[str], elapsed: float) -> str:
    lines = [f"# {study.name}: {study.description}", "",
             "Regenerate this folder (it resumes; add `--fresh` to start over):", "",
             f"```bash\n{command}\n```", "",
             f"{len(study.episode_seeds)} held-out episode seeds per environment "
             f"({study.episode_seeds[0]}..{study.episode_seeds[-1]}), identical for every "
             f"method. Runs: {len(study.runs)}. Wall time of the last invocation: "
             f"{elapsed / 60:.1f} min.", "",
             "Files: `episodes.csv` (one row per episode), `table.csv` (every statistic with "
             "its 95% interval bounds), `table.md`, `table.tex`, `resolved.json` (resolved "
             "configuration, git revision, versions), `figures/` "
             "(`python -m studies.figures` regenerates them from these files alone).", ""]
    if notes:
        lines += ["Notes:", "", *[f"- {n}" for n in notes], ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> pd.DataFrame:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="study TOML file")
    ap.add_argument("--full", action="store_true", help="the full study ([profiles.full])")
    ap.add_argument("--episodes", type=int, default=None, help="override the episode count")
    ap.add_argument("--methods", default=None, help="comma-separated subset of methods")
    ap.add_argument("--envs", default=None, help="comma-separated subset of environments")
    ap.add_argument("--train-missing", action="store_true",
                    help="train short policies for learned methods without weights")
    ap.add_argument("--no-figures", action="store_true")
    add_backend_args(ap)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    command = shlex.join(["python", "-m", "studies.compare", *(argv if argv is not None
                                                              else sys.argv[1:])])
    overrides = study_overrides(args)
    kwargs = {"profile": "full" if args.full else None, "overrides": overrides}
    probe = load_study(args.config, skip_unavailable=True, check_build=False, **kwargs)
    out = args.out or Path("results") / probe.name
    if args.train_missing:
        train_missing(probe, out, workers=args.workers)
    extra, notes = _local_checkpoints(kwargs, args.config, out)
    study = load_study(args.config, skip_unavailable=True, extra_checkpoints=extra, **kwargs)
    if study.missing_checkpoints:
        notes.append("learned methods without weights were skipped; `python -m studies.compare "
                     "--train-missing` trains short ones (not representative), or name "
                     "checkpoints in the study file's [checkpoints] table")
    for n in notes:
        print(f"note: {n}")
    notes += [f"skipped {label}: {why}" for label, why in study.skipped]  # run_study prints
    if not study.runs:
        print("nothing to run: every method was skipped")
        return pd.DataFrame()
    rows = run_study(study, out, backend=args.backend, workers=args.workers,
                     address=args.address, fresh=args.fresh, progress=not args.no_progress,
                     command=command, log=lambda m: print(m))
    summary = summarize(rows)
    table = display_table(summary)
    with atomic_write(out / "table.csv") as f:
        summary.to_csv(f, index=False)
    atomic_write_text(out / "table.md", to_markdown(table))
    atomic_write_text(out / "table.tex", to_latex(table))
    print()
    print(to_markdown(table))
    if not args.no_figures:
        from studies import figures

        for path in figures.compare_figures(out):
            print(f"wrote {path}")
    elapsed = time.perf_counter() - t0
    atomic_write_text(out / "README.md", _readme(study, command, notes, elapsed))
    print(f"compare: {len(rows)} episodes, {elapsed / 60:.1f} min -> {out}")
    return summary


if __name__ == "__main__":
    main()
