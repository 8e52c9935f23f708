"""Choose the deployed policy of a training run among its snapshots, on validation scenes.

    python -m studies.select RUN_DIR [--episodes 200] [--seed-base 10000] [--after STEPS]
                             [--with-average [--last-fraction 0.25]]
                             [--workers N] [--backend local|ray]

A run trained with ``policy_snapshot_every`` holds ``snapshots/policy_<env steps>.npz``
beside its final ``policy.npz``. The final policy is not always the best one the run
produced: on AUV2D a guarded CAC policy can stall (time out in most scenes) at one
snapshot between two that succeed in 95% of them (``studies/configs/auv_snapshots.toml``).
This entry point evaluates every candidate (each snapshot taken after ``--after`` env
steps, by default the end of Stage 1 for the two-stage methods, whose Stage-1 snapshots
are the safety-only policy; and the final policy) on ``--episodes`` validation scenes, seeds
``seed_base + i``, and picks, by a rule fixed before any result is seen:

    maximise  success rate - collision rate  (validation);
    ties: the lower collision rate, then the later snapshot.

Validation seeds must lie below 1,000,000, where the held-out evaluation ranges start
(:mod:`studies.spec`), so the held-out numbers of the chosen policy stay unbiased; the
validation score of the winner is optimistic (the best of many noisy estimates) and is not
a result. Writes, inside the run directory:

- ``selection/`` — the validation study (episodes, resumable like every study) and
  ``table.{csv,md}`` with one row per candidate and its score;
- ``policy_selected.npz`` — a copy of the chosen policy (load it with
  ``controllers.make("policy", env, checkpoint=path)``);
- ``selected.json`` — the chosen file, its env steps, the rule, its validation row, the
  command and the candidates' scores.

With ``--with-average`` the candidates are instead the policies of the averaging window
(:func:`learners.averaging.averaging_window`, the last ``--last-fraction`` of the run's
env steps) and their average (``policy_averaged.npz``, written as ``learners.averaging``
writes it when absent): the average, a fixed function of the run, is kept unless a
validation scene set shows a window policy doing better; the rule is the same, with the
average winning ties of score and collision. This mode writes ``validation/``,
``policy_validated.npz`` and ``validated.json`` instead, so both selections of one run
can coexist.

The environment and its options come from the run's ``config.json``: its
``eval_env_kwargs`` where the run was trained with training-only options (a study's
``train.env_options``, e.g. exploring starts), else its ``env_kwargs``, so each candidate is
validated on the environment it is deployed on; ``--env-options`` replaces them (a JSON
object), e.g. for a run whose config predates ``eval_env_kwargs``.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from pathlib import Path

import pandas as pd

from studies.runner import add_backend_args, run_study
from studies.spec import HELD_OUT_SEED_BASE, StudyError, parse_study
from studies.store import atomic_write, atomic_write_bytes, atomic_write_text
from studies.tables import display_table, summarize, to_markdown

__all__ = ["AVERAGED", "RULE", "RULE_WITH_AVERAGE", "candidates", "choose",
           "select_snapshot", "selection_study_text", "window_candidates"]

RULE = "max(success - collision) on validation; ties: lower collision, then later snapshot"
RULE_WITH_AVERAGE = ("max(success - collision) on validation among the averaging window's "
                     "policies and their average; ties: lower collision, then the average, "
                     "then later snapshot")
AVERAGED = "averaged"   # the candidate name of the window's average


def _run_config(run_dir: Path) -> dict:
    from learners.averaging import run_config

    try:
        return run_config(run_dir)
    except FileNotFoundError as e:
        raise StudyError(str(e)) from None


def stage1_steps(run_dir: str | Path) -> int:
    """Env steps of the run's Stage 1 when a Stage 2 follows it (cac, unrestricted), else 0:
    a two-stage method's deployed policy is one its Stage 2 trained."""
    from learners.averaging import run_stages

    try:  # no config.json, or a stage1_gate run without its summary.json
        return run_stages(run_dir)[0]
    except FileNotFoundError as e:
        raise StudyError(str(e)) from None


def candidates(run_dir: str | Path, after: int | None = None) -> list[tuple[int, Path]]:
    """``(env steps, path)`` of every snapshot taken after ``after`` env steps (default:
    :func:`stage1_steps`), and of the final ``policy.npz`` unless a snapshot was taken at
    its step count; by env steps."""
    from learners.averaging import run_policies

    run_dir = Path(run_dir)
    after = stage1_steps(run_dir) if after is None else int(after)
    found = [(s, p) for s, p in run_policies(run_dir) if s > after]
    if not found:
        raise StudyError(f"{run_dir}: no policy snapshots after {after} env steps and no "
                         "final policy.npz; train with policy_snapshot_every > 0 (and let "
                         "the run finish)")
    return found


def window_candidates(run_dir: str | Path,
                      last_fraction: float = 0.25) -> list[tuple[int | str, Path]]:
    """The ``--with-average`` candidates: the averaging window's ``(env steps, path)`` and
    ``(AVERAGED, policy_averaged.npz)``. An existing ``policy_averaged.npz`` is used when it
    averages exactly this window (so studies that evaluated it keep their rows); otherwise
    it is written as ``python -m learners.averaging RUN_DIR`` would write it."""
    from controllers.policy import load_policy
    from learners.averaging import average_policy, averaging_window

    run_dir = Path(run_dir)
    try:
        window = averaging_window(run_dir, last_fraction)
    except (ValueError, FileNotFoundError) as e:
        raise StudyError(str(e)) from None
    path = run_dir / "policy_averaged.npz"
    meta = load_policy(path)[1].get("averaged", {}) if path.is_file() else {}
    if (meta.get("env_steps") != [s for s, _ in window]
            or meta.get("last_fraction") != float(last_fraction)):
        words = ["python", "-m", "learners.averaging", str(run_dir)]
        if last_fraction != 0.25:
            words += ["--last-fraction", repr(float(last_fraction))]
        average_policy(run_dir, last_fraction, path, command=shlex.join(words))
    return [*window, (AVERAGED, path)]


def _variant_name(key: int | str) -> str:
    return key if isinstance(key, str) else f"{key:09d}"


def _toml(value) -> str:
    """``value`` (a JSON-like config value) as a TOML value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return ("inf" if value > 0 else "-inf") if math.isinf(value) else repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{ " + ", ".join(f"{json.dumps(str(k))} = {_toml(v)}"
                                for k, v in value.items()) + " }"
    raise StudyError(f"cannot write the run's option value {value!r} into a study file")


def selection_study_text(run_dir: str | Path, cands: list[tuple[int | str, Path]],
                         episodes: int, seed_base: int,
                         env_options: dict | None = None) -> str:
    """The validation study of ``cands`` as study-file TOML: one variant per candidate,
    named by its env steps (nine digits) or, for the average, :data:`AVERAGED`.

    ``env_options`` (default: the run's evaluation options, module docstring) are the
    environment's options."""
    if episodes < 1:
        raise StudyError(f"--episodes must be >= 1, got {episodes}")
    if seed_base < 0 or seed_base + episodes > HELD_OUT_SEED_BASE:
        raise StudyError(f"validation seeds {seed_base}..{seed_base + episodes - 1} reach into "
                         f"the held-out range (seeds >= {HELD_OUT_SEED_BASE:,}); choose "
                         f"--seed-base and --episodes with seed_base + episodes <= "
                         f"{HELD_OUT_SEED_BASE:,}")
    cfg = _run_config(Path(run_dir))
    env_id, method = cfg["env_id"], cfg["method"]
    lines = ["[study]", 'name = "selection"',
             f"description = {_toml(f'snapshot selection of {run_dir}')}",
             f"envs = [{_toml(env_id)}]", f"methods = [{_toml(method)}]",
             f"episodes = {int(episodes)}", f"eval_seed_base = {int(seed_base)}", ""]
    lines.append(f"[env_options.{_toml(env_id)}]")
    if env_options is None:
        env_options = cfg.get("eval_env_kwargs")
        if env_options is None:
            env_options = cfg.get("env_kwargs") or {}
    for key, value in env_options.items():
        lines.append(f"{json.dumps(key)} = {_toml(value)}")
    for key, path in cands:
        lines += ["", "[[variants]]", f"name = {_toml(_variant_name(key))}",
                  f"checkpoints = {_toml({method: {env_id: str(path)}})}"]
    return "\n".join(lines) + "\n"


def _score(summary: pd.DataFrame) -> pd.Series:
    return summary["success"] - summary["collision"]


def choose(summary: pd.DataFrame) -> pd.Series:
    """The row of ``summary`` (one per candidate: ``success``, ``collision``, ``steps``
    and, optionally, a boolean ``averaged``) that :data:`RULE` (with an ``averaged`` column:
    :data:`RULE_WITH_AVERAGE`) picks."""
    if summary.empty:
        raise ValueError("no candidates to choose from")
    averaged = summary["averaged"] if "averaged" in summary else False
    scored = summary.assign(score=_score(summary), averaged=averaged)
    order = scored.sort_values(["score", "collision", "averaged", "steps"],
                               ascending=[False, True, False, False], kind="mergesort")
    return order.iloc[0]


def select_snapshot(run_dir: str | Path, *, episodes: int = 200, seed_base: int = 10_000,
                    after: int | None = None, backend: str = "local", workers: int = 2,
                    address: str | None = None, progress: bool = True,
                    command: str | None = None, env_options: dict | None = None,
                    with_average: bool = False, last_fraction: float = 0.25,
                    log=print) -> dict:
    """Evaluate the candidates of ``run_dir`` on validation scenes and write the choice
    (module docstring); returns the contents of ``selected.json`` (``with_average``:
    ``validated.json``)."""
    run_dir = Path(run_dir)
    if with_average:
        if after is not None:
            raise StudyError("--after does not apply with --with-average: the candidates "
                             "are the averaging window's (set it with --last-fraction)")
        cands = window_candidates(run_dir, last_fraction)
        out, chosen_file, record_file = "validation", "policy_validated.npz", "validated.json"
    else:
        cands = candidates(run_dir, after)
        out, chosen_file, record_file = "selection", "policy_selected.npz", "selected.json"
    names = {_variant_name(k): (k, p) for k, p in cands}
    text = selection_study_text(run_dir, cands, episodes, seed_base, env_options)
    study = parse_study(text, where=f"{run_dir} selection")
    out = run_dir / out
    command = command or shlex.join(["python", "-m", "studies.select", str(run_dir)])
    snaps = [k for k, _ in cands if not isinstance(k, str)]
    log(f"selecting among {len(cands)} candidates of {run_dir} ({snaps[0]:,} to "
        f"{snaps[-1]:,} env steps{', and their average' if with_average else ''}) on "
        f"{episodes} validation scenes (seeds {seed_base}+)")
    rows = run_study(study, out, backend=backend, workers=workers, address=address,
                     progress=progress, command=command, log=log)
    by = ("env", "method", "variant")
    summary = summarize(rows, by=by)
    # the average is dated at the window's last policy (the run's end)
    summary["steps"] = [snaps[-1] if v == AVERAGED else int(v) for v in summary["variant"]]
    if with_average:
        summary["averaged"] = summary["variant"] == AVERAGED
    summary["score"] = _score(summary)
    summary = summary.sort_values(["steps", *(["averaged"] if with_average else [])])
    summary = summary.reset_index(drop=True)
    best = choose(summary)
    key, path = names[best["variant"]]
    with atomic_write(out / "table.csv") as f:
        summary.to_csv(f, index=False)
    table = display_table(summary, by=by)
    table.insert(3, "score", [f"{s:.3f}" for s in summary["score"]])
    atomic_write_text(out / "table.md", to_markdown(table))
    atomic_write_bytes(run_dir / chosen_file, path.read_bytes())
    record = {
        "selected": str(path), "env_steps": int(best["steps"]),
        "rule": RULE_WITH_AVERAGE if with_average else RULE,
        "validation": {"episodes": int(episodes), "seed_base": int(seed_base),
                       "success": float(best["success"]),
                       "collision": float(best["collision"]),
                       "timeout": float(best["timeout"]), "score": float(best["score"])},
        "candidates": {(r.variant if r.variant == AVERAGED else int(r.steps)):
                       round(float(r.score), 6) for r in summary.itertuples()},
        "command": command,
    }
    if with_average:
        record["averaged"] = key == AVERAGED
        record["last_fraction"] = float(last_fraction)
    atomic_write_text(run_dir / record_file, json.dumps(record, indent=2) + "\n")
    log(to_markdown(table))
    what = "the average of the window" if key == AVERAGED else f"{int(best['steps']):,} env steps"
    log(f"selected {path} ({what}; validation success {best['success']:.3f}, collision "
        f"{best['collision']:.3f}) -> {run_dir / chosen_file}")
    return record


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m studies.select",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path, help="a training run directory with snapshots/")
    ap.add_argument("--episodes", type=int, default=200, help="validation scenes per candidate")
    ap.add_argument("--seed-base", type=int, default=10_000,
                    help=f"first validation seed (all must be < {HELD_OUT_SEED_BASE:,})")
    ap.add_argument("--after", type=int, default=None,
                    help="only snapshots taken after this many env steps (default: the end "
                         "of Stage 1 for cac and unrestricted, else 0)")
    ap.add_argument("--with-average", action="store_true",
                    help="candidates: the averaging window's policies and their average "
                         "(writes validation/, policy_validated.npz, validated.json)")
    ap.add_argument("--last-fraction", type=float, default=0.25,
                    help="with --with-average: the window, as learners.averaging's option")
    ap.add_argument("--env-options", type=json.loads, default=None, metavar="JSON",
                    help="the environment's options as a JSON object (default: the run's "
                         "eval_env_kwargs, else its env_kwargs)")
    add_backend_args(ap)
    args = ap.parse_args(argv)
    if args.env_options is not None and not isinstance(args.env_options, dict):
        ap.error(f"--env-options must be a JSON object, got {args.env_options!r}")
    if args.out is not None or args.fresh:
        ap.error("--out and --fresh do not apply: the selection is written inside RUN_DIR "
                 "(delete RUN_DIR/selection to start over)")
    command = shlex.join(["python", "-m", "studies.select",
                          *(argv if argv is not None else sys.argv[1:])])
    try:
        return select_snapshot(args.run_dir, episodes=args.episodes, seed_base=args.seed_base,
                               after=args.after, backend=args.backend, workers=args.workers,
                               address=args.address, progress=not args.no_progress,
                               command=command, env_options=args.env_options,
                               with_average=args.with_average,
                               last_fraction=args.last_fraction)
    except StudyError as e:
        sys.exit(f"error: {e}")


if __name__ == "__main__":
    main()
