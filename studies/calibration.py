"""Safety-critic calibration: does the certificate predict which episodes stay safe?

    python -m studies.calibration [--config FILE] [--profile quick] [--episodes N]
                                  [--repeats K] [--checkpoint METHOD=ENV=PATH ...]
                                  [--variant NAME ...]
                                  [--backend local|ray] [--workers N] [--out DIR]

For every learned method with a checkpoint and every environment of the study
(default ``studies/configs/calibration.toml``: ``cac`` and ``safety_only`` on Nav2D and
AUV2D, 100 held-out start states, 10 rollouts each), the runner rolls the trained
stochastic policy out ``repeats`` times from each start state (same scene, reseeded action
noise; every episode through ``safenav.run_episode``). Then, per (env, method):

- ``c(s0) = (1 - gamma) V1(s0)`` from the checkpoint's safety critic
  (``learners.load_critic``) at the first observation of each start state;
- the empirical safe-episode rate of each start state (an episode is safe when it ends
  without collision; the stricter "no CBF-condition violation" rate is reported too);
- Spearman and Pearson correlation between the two over start states with 95% bootstrap
  intervals (start states resampled); the split-half reliability of the safe rate itself
  (Spearman of the even- against the odd-numbered rollouts' rates over start states,
  Spearman-Brown corrected to all rollouts), which bounds how well *any* score can rank
  the measured rates — low reliability means too few rollouts, not a poor critic; AUROC
  of ``c(s0)`` for "this rollout stays safe" over all rollouts (with a start-state
  bootstrap interval), and the expected calibration error of the reliability bins;
- the same Spearman correlation against the *discounted* safety of the rollouts,
  ``1 - gamma^T`` for a collision after ``T`` steps and 1 otherwise
  (:func:`discounted_safety`): the Monte-Carlo value of what ``c(s0)`` estimates, up to the
  steps with ``r1 < 1`` before the end and the critic's bootstrap at a timeout. With
  ``gamma = 0.99`` a collision after 300 steps costs the certificate 0.05 and the safe rate
  a whole episode, so a critic can rank its own target well and the safe rate poorly: the
  two correlations side by side say which of the two a miss is;
- the *Spearman ceiling* (:func:`spearman_ceiling`): the largest Spearman correlation any
  score without ties can reach against the measured safe rates. Start states that are
  all safe in every rollout tie; when most do, even a perfect ranking of the others
  correlates weakly, and a target above the ceiling cannot be met on that start set;
- a ``V1`` heatmap over the workspace of the first start state's scene, the robot at rest
  heading toward the goal, noise-free sensing.

A study's variants may name other checkpoints of a method (``[[variants]]`` with a
``checkpoints`` table, e.g. critics trained with exploring starts,
``configs/calibration_explore.toml``); results are keyed ``env|method`` for the default
variant and ``env|method|variant`` otherwise.

Writes into ``--out`` (default ``results/calibration/``): ``episodes.csv`` (every
rollout), ``calibration.csv`` (one row per start state), ``stats.json``, ``table.md``,
``heatmap_<env>_<method>.npz``, ``figures/`` and ``README.md``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import rankdata

import safenav
from studies.runner import add_backend_args, run_study
from studies.spec import RunSpec, StudyError, coerce_env_options, load_study
from studies.stats import auroc, bootstrap_corr, expected_calibration_error, pearson, spearman
from studies.store import atomic_write, atomic_write_text
from studies.tables import to_markdown

CONFIG = Path(__file__).resolve().parent / "configs" / "calibration.toml"


def _checkpoint_dir(spec: RunSpec) -> Path:
    p = Path(spec.checkpoint)
    return p if p.is_dir() else p.parent


def start_certificates(spec: RunSpec, seeds, critic) -> np.ndarray:
    """``c(s0)`` at the first observation of each episode seed (as the rollouts saw it)."""
    from studies.methods import make_env

    env = make_env(spec)
    obs = np.stack([env.reset(seed=int(s))[0] for s in seeds])
    env.close()
    return np.asarray(critic.certificate(obs), dtype=float)


def observations_at(env, xy: np.ndarray, heading: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free observations (and clearances) of the current scene with the robot at rest
    at ``xy`` facing ``heading`` (``env.unwrapped.probe``; the episode is left untouched)."""
    base = env.unwrapped
    states = np.zeros((len(xy), base.model.state_dim))
    states[:, :2] = xy
    states[:, 2] = heading
    obs, clear, _ = base.probe(states)
    return obs, clear


def heatmap(spec: RunSpec, seed: int, critic, n: int = 60) -> dict[str, np.ndarray]:
    """``c(s)`` on an ``n x n`` grid of the scene of ``seed`` (heading toward the goal)."""
    import gymnasium as gym

    opts = dict(spec.env_options)
    opts["sensor"] = {**opts.get("sensor", {}), "noise_std": 0.0}
    env = gym.make(spec.env_id, **coerce_env_options(spec.env_id, opts))
    env.reset(seed=int(seed))
    scene = env.unwrapped.scene
    xmin, xmax, ymin, ymax = scene.bounds
    xs = np.linspace(xmin, xmax, n)
    ys = np.linspace(ymin, ymax, n)
    X, Y = np.meshgrid(xs, ys)
    xy = np.column_stack([X.ravel(), Y.ravel()])
    d = np.asarray(scene.goal)[None] - xy
    obs, clear = observations_at(env, xy, np.arctan2(d[:, 1], d[:, 0]))
    c = np.asarray(critic.certificate(obs), dtype=float)
    c[clear < 0] = np.nan  # inside an obstacle or wall
    env.close()
    return {"xs": xs, "ys": ys, "certificate": c.reshape(n, n),
            "obstacles": np.asarray(scene.obstacles), "bounds": np.asarray(scene.bounds),
            "goal": np.asarray(scene.goal), "start": np.asarray(scene.start),
            "robot_radius": np.float64(scene.robot_radius),
            "safety_margin": np.float64(scene.safety_margin),
            "goal_tolerance": np.float64(scene.goal_tolerance)}


def result_key(env_id: str, method: str, variant: str = "default") -> str:
    """Key of one (env, method, variant) in ``stats.json``: ``env|method[|variant]``."""
    return f"{env_id}|{method}" + ("" if variant == "default" else f"|{variant}")


def split_half_reliability(rollouts: pd.DataFrame, column: str = "safe") -> float:
    """Spearman-Brown corrected split-half rank reliability of the per-start rate of
    ``column``: the Spearman correlation over start states between the mean of the even-
    and of the odd-numbered repeats, ``r``, stepped up to all repeats as ``2 r / (1 + r)``
    when ``r > 0`` (the step-up holds for positive reliabilities; a negative ``r``, halves
    that disagree, is returned as it is). In [-1, 1]; nan with fewer than two repeats per
    start state or when either half is constant."""
    if rollouts.repeat.nunique() < 2:
        return float("nan")
    half = rollouts.repeat.to_numpy() % 2
    even = rollouts[half == 0].groupby("seed")[column].mean()
    odd = rollouts[half == 1].groupby("seed")[column].mean()
    even, odd = even.align(odd, join="inner")
    r = spearman(even.to_numpy(), odd.to_numpy()) if len(even) >= 3 else float("nan")
    return float(2 * r / (1 + r)) if r > 0 else float(r)


def spearman_ceiling(rate: np.ndarray) -> float:
    """The largest Spearman correlation between ``rate`` and any score without ties.

    Spearman is the Pearson correlation of the ranks; ``rate``'s ranks are fixed (ties
    share their mean rank) and the score's ranks are a permutation of ``1..n``. Within a
    group of tied rates only the sum of the score ranks it receives matters, so the
    maximum gives every group the block of ranks that its rate's order implies: the
    score that sorts like ``rate``, ties broken in any order. nan when ``rate`` is constant.
    """
    rate = np.asarray(rate, dtype=float)
    return spearman(rankdata(rate, method="ordinal").astype(float), rate)


def discounted_safety(outcome: pd.Series, steps: pd.Series, gamma: float) -> np.ndarray:
    """Per rollout: ``1 - gamma^steps`` if it ended in a collision, else 1 — the
    normalised discounted safety return ``(1 - gamma) sum_t gamma^t r1_t`` of an episode
    whose ``r1`` is 1 until an absorbing collision (0 ever after), a goal (1 ever after) or
    a time limit (taken as safe ever after)."""
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"gamma must be in (0, 1), got {gamma}")
    hit = (outcome.to_numpy() == "collision")
    return np.where(hit, 1.0 - gamma ** steps.to_numpy(dtype=float), 1.0)


def calibration_stats(per_start: pd.DataFrame, rollouts: pd.DataFrame,
                      rng: np.random.Generator, n_boot: int = 2000) -> dict[str, float]:
    """Correlations (bootstrap CIs over start states), the safe rate's split-half
    reliability, AUROC over rollouts, ECE."""
    c, rate = per_start.certificate.to_numpy(), per_start.safe_rate.to_numpy()
    out = {"start_states": len(per_start), "rollouts": len(rollouts),
           "safe_rate": float(rollouts.safe.mean()),
           "certificate_mean": float(c.mean()), "spearman": spearman(c, rate),
           "pearson": pearson(c, rate), "spearman_strict": spearman(
               c, per_start.no_violation_rate.to_numpy()),
           "rate_reliability": split_half_reliability(rollouts),
           "spearman_ceiling": spearman_ceiling(rate)}
    out["spearman_lo"], out["spearman_hi"] = bootstrap_corr(c, rate, rng, spearman, n_boot)
    out["pearson_lo"], out["pearson_hi"] = bootstrap_corr(c, rate, rng, pearson, n_boot)
    score = rollouts.certificate.to_numpy()
    label = rollouts.safe.to_numpy()
    out["auroc"] = auroc(score, label)
    groups = [np.flatnonzero(rollouts.seed.to_numpy() == s) for s in per_start.seed]
    boots = []
    for _ in range(min(n_boot, 500)):
        idx = np.concatenate([groups[i] for i in rng.integers(0, len(groups), len(groups))])
        boots.append(auroc(score[idx], label[idx]))
    boots = np.asarray(boots)
    boots = boots[np.isfinite(boots)]
    out["auroc_lo"], out["auroc_hi"] = (np.quantile(boots, [0.025, 0.975]).tolist()
                                        if len(boots) else (float("nan"), float("nan")))
    out["ece"] = expected_calibration_error(c, rate)
    if "discounted_safe" in per_start:  # (after the draws above: their intervals unchanged)
        disc = per_start.discounted_safe.to_numpy()
        out["spearman_discounted"] = spearman(c, disc)
        out["spearman_discounted_lo"], out["spearman_discounted_hi"] = bootstrap_corr(
            c, disc, rng, spearman, n_boot)
        out["discounted_safe_mean"] = float(disc.mean())
    return out


def analyse(study, rows: pd.DataFrame, out: Path, heatmaps: int = 1,
            log=print) -> tuple[pd.DataFrame, dict]:
    """Per-start table, statistics and heatmaps for every run of ``study``."""
    import learners

    per_start_all, stats = [], {}
    for spec in study.runs:
        r = rows[rows.run_hash == spec.run_hash].copy()
        try:
            critic = learners.load_critic(_checkpoint_dir(spec))
        except FileNotFoundError as e:  # e.g. weights shipped without their checkpoint.pt
            log(f"{spec.label}: no safety critic to calibrate ({e}); skipped")
            continue
        seeds = np.array(study.episode_seeds)
        cert = dict(zip(seeds.tolist(), start_certificates(spec, seeds, critic), strict=True))
        r["certificate"] = r.seed.map(cert)
        r["safe"] = (r.outcome != "collision").astype(float)
        r["no_violation"] = (r.cbf_violations == 0).astype(float)
        r["discounted_safe"] = discounted_safety(r.outcome, r.steps, critic.gamma)
        g = r.groupby("seed", sort=True)
        ps = pd.DataFrame({"certificate": g.certificate.first(), "safe_rate": g.safe.mean(),
                           "discounted_safe": g.discounted_safe.mean(),
                           "no_violation_rate": g.no_violation.mean(),
                           "success_rate": g.outcome.apply(lambda o: (o == "success").mean()),
                           "rollouts": g.size()}).reset_index()
        ps.insert(0, "variant", spec.variant)
        ps.insert(0, "method", spec.method)
        ps.insert(0, "env", spec.env_id)
        per_start_all.append(ps)
        key = result_key(spec.env_id, spec.method, spec.variant)
        stats[key] = calibration_stats(ps, r, np.random.default_rng(0))
        stats[key]["gamma"] = critic.gamma
        stats[key]["v1_target_action"] = critic.config.v1_target_action
        # V1 heatmaps over a workspace: navigation envs only (CartPole has no scene).
        has_scene = hasattr(safenav.env_class(spec.env_id).default_config, "scene")
        for s in study.episode_seeds[:heatmaps if has_scene else 0]:
            hm = heatmap(spec, s, critic)
            meta = {"env": spec.env_id, "method": spec.method, "seed": int(s),
                    "variant": spec.variant}
            name = f"heatmap_{spec.env_id.split('/')[-1]}_{spec.method}"
            name += "" if spec.variant == "default" else f"_{spec.variant}"
            name += "" if heatmaps == 1 else f"_{s}"
            with atomic_write(out / f"{name}.npz", "wb") as f:
                np.savez_compressed(f, meta=np.array(json.dumps(meta)), **hm)
        log(f"{spec.label}: Spearman {stats[key]['spearman']:.3f} "
            f"[{stats[key]['spearman_lo']:.3f}, {stats[key]['spearman_hi']:.3f}], "
            f"AUROC {stats[key]['auroc']:.3f}")
    if not per_start_all:
        return pd.DataFrame(), stats
    return pd.concat(per_start_all, ignore_index=True), stats


def stats_table(stats: dict) -> pd.DataFrame:
    rows = []
    variants = any(key.count("|") > 1 for key in stats)
    for key, s in stats.items():
        env, method, *variant = key.split("|")
        rows.append({
            "env": env, "method": method,
            **({"variant": variant[0] if variant else "default"} if variants else {}),
            "start states": s["start_states"],
            "rollouts": s["rollouts"], "safe %": f"{100 * s['safe_rate']:.1f}",
            "mean c(s0)": f"{s['certificate_mean']:.3f}",
            "Spearman": f"{s['spearman']:.3f} [{s['spearman_lo']:.3f}, {s['spearman_hi']:.3f}]",
            "Pearson": f"{s['pearson']:.3f} [{s['pearson_lo']:.3f}, {s['pearson_hi']:.3f}]",
            "AUROC": f"{s['auroc']:.3f} [{s['auroc_lo']:.3f}, {s['auroc_hi']:.3f}]",
            "ECE": f"{s['ece']:.3f}",
            **({"Spearman vs discounted": f"{s['spearman_discounted']:.3f} "
                f"[{s['spearman_discounted_lo']:.3f}, {s['spearman_discounted_hi']:.3f}]"}
               if "spearman_discounted" in s else {}),
            "rate reliability": f"{s['rate_reliability']:.3f}",
            "Spearman ceiling": f"{s['spearman_ceiling']:.3f}"})
    return pd.DataFrame(rows)


def parse_checkpoints(items: list[str]) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for it in items:
        try:
            method, env_id, path = it.split("=", 2)
        except ValueError:
            raise SystemExit(f"--checkpoint wants METHOD=ENV_ID=PATH, got {it!r}") from None
        out.setdefault(method, {})[env_id] = path
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", type=Path, default=CONFIG)
    ap.add_argument("--profile", default=None)
    ap.add_argument("--episodes", type=int, default=None, help="start states")
    ap.add_argument("--repeats", type=int, default=None, help="rollouts per start state")
    ap.add_argument("--heatmaps", type=int, default=1, help="scenes with a V1 heatmap")
    ap.add_argument("--checkpoint", action="append", default=[],
                    help="METHOD=ENV_ID=PATH (a training run directory); repeatable")
    ap.add_argument("--variant", action="append", default=[], metavar="NAME",
                    help="calibrate only this variant of the study (repeatable; with --out, "
                         "so the study's own results folder keeps every variant)")
    add_backend_args(ap)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    command = shlex.join(["python", "-m", "studies.calibration",
                          *(argv if argv is not None else sys.argv[1:])])
    overrides = {k: v for k, v in (("episodes", args.episodes), ("repeats", args.repeats))
                 if v is not None}
    try:
        study = load_study(args.config, profile=args.profile, overrides=overrides,
                           skip_unavailable=True,
                           extra_checkpoints=parse_checkpoints(args.checkpoint),
                           only_variants=args.variant or None)
    except StudyError as e:
        raise SystemExit(str(e)) from None
    out = args.out or Path("results") / study.name
    if not study.runs:
        for label, why in study.skipped:
            print(f"skipped {label}: {why}")
        print("calibration: no learned checkpoint available; nothing to calibrate")
        return {}
    rows = run_study(study, out, backend=args.backend, workers=args.workers,
                     address=args.address, fresh=args.fresh, progress=not args.no_progress,
                     command=command)
    per_start, stats = analyse(study, rows, out, heatmaps=args.heatmaps)
    with atomic_write(out / "calibration.csv") as f:
        per_start.to_csv(f, index=False)
    atomic_write_text(out / "stats.json", json.dumps(stats, indent=2))
    table = to_markdown(stats_table(stats))
    atomic_write_text(out / "table.md", table)
    print(table)
    from studies.figures import calibration_figures

    for p in calibration_figures(out):
        print(f"wrote {p}")
    notes = [f"skipped {label}: {why}" for label, why in study.skipped]
    atomic_write_text(out / "README.md", "\n".join([
        f"# calibration: {study.description}", "", "Regenerate (resumes; `--fresh` restarts):",
        "", f"```bash\n{command}\n```", "",
        f"{len(study.episode_seeds)} start states x {study.repeats} rollouts of the "
        "stochastic policy per (env, method). An episode is *safe* when it ends without "
        "collision; `spearman_strict` in stats.json uses 'no CBF-condition violation'.", "",
        table, *(["Notes:", "", *[f"- {n}" for n in notes]] if notes else [])]) + "\n")
    print(f"calibration: {time.perf_counter() - t0:.0f} s -> {out}")
    return stats


if __name__ == "__main__":
    main()
