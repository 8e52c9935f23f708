"""Regenerate the shipped pretrained weights: ``python -m learners.reproduce``.

Each recipe is (environment, method) -> the exact training configuration. For every
recipe selected, this trains from scratch with :func:`learners.train` into
``--work/<env>/<method>/`` and installs into ``learners/pretrained/<env>/<method>/``; a
named recipe (``--recipe NAME``, :data:`NAMED_RECIPES`) into ``--work/<env>/NAME/<method>/``
and ``learners/pretrained/<env>/NAME/<method>/``:

- ``policy.npz`` — the numpy-only deployable actor (``controllers.make("policy", ...)``);
- ``checkpoint.pt`` — the slim checkpoint (actor and safety critic Q1, float32) that
  :func:`learners.load_critic` reads for the certificate;
- ``config.json``, ``summary.json`` (throughput and the final training-episode statistics,
  as the training command printed them) and ``log.csv`` (every 50th update of the
  per-update log, for the training-curve figures);
- ``README.md`` — the command, seed and package versions that produced the files.

    python -m learners.reproduce                        # every recipe, 2 at a time
    python -m learners.reproduce --env safenav/Nav2D-v0 --methods cac,goal_only
    python -m learners.reproduce --recipe paper          # AUV2D's paper recipe, every method
    python -m learners.reproduce --recipe gamma997       # AUV2D at gamma = 0.997, every method
    python -m learners.reproduce --summary              # training cost of what is shipped
    python -m learners.reproduce --summary results/auv_small/policies \
        --recovery-window 800000:1000000                # + the guard's recovery share there
    python -m learners.reproduce --summary results/auv_gamma_p2_test/policies \
        --success-window 450000:600000                  # + training success there (P2)
    python -m learners.reproduce --summary results/auv_gamma_forward_seeds72/policies \
        --saturation                                    # + whether Stage 2's actor saturated
    python -m learners.reproduce --blocks RUN_DIR --block-size 10000 --max-block 20 \
        --columns collision_rate,success_rate  # a log in env-step blocks from Stage 2's start
    python -m learners.reproduce --snapshot-steps RUN_DIR  # how far the actor moved per snapshot
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from learners.checkpoint import (
    PRETRAINED_DIR,
    package_versions,
    pretrained_dir,
    slim_checkpoint,
)
from learners.config import METHODS, TWO_STAGE
from safenav.spaces import deployment_options, make_call

__all__ = ["NAMED_RECIPES", "RECIPES", "covered_methods", "install", "recipe", "reproduce",
           "write_readme"]

_NAV = "safenav/Nav2D-v0"
_AUV = "safenav/AUV2D-v0"
_CARTPOLE = "safenav/CartPoleSafe-v0"

# CartPole's 60k steps give ~15k updates; with the default Polyak factor (0.005) the
# target critics then complete only ~75 effective backups, so V1 cannot see a collision
# more than ~75 steps (1.5 s) ahead and the policy drifts into the cart bound. tau = 0.02
# restores a ~300-step horizon within the same budget.
# AUV2D: 600-step episodes in a 20 m basin, so 200k steps from 8 environments are only a
# few hundred episodes; with 32 environments the same ~50k updates (the same wall time) see four
# times the episodes, and tau = 0.02 as for CartPole.
_EXTRA = {_NAV: {}, _AUV: {"num_envs": 32, "tau": 0.02}, _CARTPOLE: {"tau": 0.02}}
_STEPS = {_NAV: 200_000, _AUV: 800_000, _CARTPOLE: 60_000}

# CartPole's two-stage methods: Stage 1 is safety_only's 30k steps and Stage 2 gets the
# 60k steps that goal_only trains for (with stage1_fraction 0.5 of 60k, CAC's final policy
# stopped at the edge of the 0.1 m target tolerance on validation episodes).
_TWO_STAGE = {_CARTPOLE: {"steps": 90_000, "stage1_fraction": 1 / 3}}

_PAPER: dict[tuple[str, str], dict] = {
    # safety_only gets the Stage-1 budget of the two-stage methods (stage1_fraction 0.5):
    # CAC's intermediate policy pi_safe, trained on its own (the same algorithm and budget,
    # not the same bits: CAC also initialises its task critic from the shared torch
    # generator, so the two runs draw different action noise from the first update on).
    (env, m): {"seed": 0, "steps": steps // 2 if m == "safety_only" else steps, **_EXTRA[env],
               **(_TWO_STAGE.get(env, {}) if m in TWO_STAGE else {})}
    for env, steps in _STEPS.items() for m in METHODS
}
"""The paper's recipe (Xie et al.'s networks and Algorithm 1 on this project's budgets),
for every environment and method."""

# AUV2D's default, the DVL-annealed recipe: the one whose CAC meets the AUV2D targets on
# the held-out scenes (README, AUV2D; studies/configs/auv_small.toml and auv_methods.toml):
# a DVL (velocity over ground, velocity_obs "both"), exploring starts in training
# (evaluation from the generator's starts at rest), 1.6M env steps with a quarter in Stage
# 1, half-width networks, and for CAC the certificate guard and the Stage-2 step annealed
# to 0. The CAC run is training seed 13, chosen among four seeds of the recipe on
# validation scenes (studies/configs/auv_ship_select.toml); the baselines use the same
# seed and training.
_DVL_ANNEALED = {
    "seed": 13, "steps": 1_600_000, "num_envs": 32, "tau": 0.02, "stage1_fraction": 0.25,
    "actor_hidden": (128, 128), "critic_hidden": (128, 128, 128),
    "policy_snapshot_every": 50_000,
    "env_kwargs": {"velocity_obs": "both", "approach_start": [0.2, 2.0], "approach_prob": 0.5,
                   "start_speed": 1.0},
    "eval_env_kwargs": {"velocity_obs": "both"},
}
_DVL_ANNEALED_METHOD = {"cac": {"cert_tolerance": 0.05, "stage2_lr_final": 0.0},
                        "unrestricted": {"stage2_lr_final": 0.0},
                        "safety_only": {"steps": 400_000}}

RECIPES: dict[tuple[str, str], dict] = {
    **_PAPER,
    **{(_AUV, m): {**_DVL_ANNEALED, **_DVL_ANNEALED_METHOD.get(m, {})} for m in METHODS},
}
"""The training configuration of every shipped policy of the default recipes (TrainConfig
fields): the paper's recipe on Nav2D and CartPole, the DVL-annealed one on AUV2D."""

# AUV2D at a certificate horizon of an episode (docs/auv2d_experiments.md, "A longer
# Stage 1 at gamma = 0.997"; studies/configs/auv_gamma_stage1_long.toml, auv_gamma_fresh.toml):
# the DVL-annealed recipe with gamma = 0.997, 2.0M env steps with a 600k Stage 1, and for
# CAC the guard on the certificate's lower tail. Training seed 21 is the first seed of the
# study file (not its best run); the baselines use the same seed and training, safety_only
# the Stage-1 budget (600k). Two update threads are an execution option that changes no
# number (safety_only trains one critic, so for it they change nothing at all).
_GAMMA997_BASE = {**_DVL_ANNEALED, "seed": 21, "steps": 2_000_000, "stage1_fraction": 0.3,
                  "gamma": 0.997, "update_threads": 2}
_GAMMA997_METHOD = {"cac": {**_DVL_ANNEALED_METHOD["cac"], "cert_tail": 0.1},
                    "unrestricted": _DVL_ANNEALED_METHOD["unrestricted"],
                    "safety_only": {"steps": 600_000}}

# AUV2D with forward-only thrust and an entropy term in the tail guard's recovery step
# (docs/auv2d_experiments.md, "An entropy term in the recovery step";
# studies/configs/auv_recovery_entropy.toml): gamma997's CAC with the thrust floored at
# zero (action_low) and recovery_step "j1_entropy". It met both AUV2D targets in 18 of 19
# fresh training seeds (78-96; Wilson lower bound 75.4% over runs, above the plain
# recipe's 75%: the shipping rule), and in 22 of 23 with the four runs after. The shipped
# run is seed 96, chosen before it trained: the run of the deciding three trained alone
# on two update threads. CAC only: the baselines of this thrust range are studies
# (auv_gamma_forward_baselines.toml), not shipped.
_FORWARD_ENTROPY_CAC = {**_GAMMA997_BASE, **_GAMMA997_METHOD["cac"], "seed": 96,
                        "action_low": (0.0, -1.0), "recovery_step": "j1_entropy"}

NAMED_RECIPES: dict[str, dict[tuple[str, str], dict]] = {
    # AUV2D's default before the DVL-annealed recipe replaced it (2026-12-16); the studies
    # that analyse it name it (`[recipes] "safenav/AUV2D-v0" = "paper"` in studies/configs).
    "paper": {(_AUV, m): _PAPER[(_AUV, m)] for m in METHODS},
    "gamma997": {(_AUV, m): {**_GAMMA997_BASE, **_GAMMA997_METHOD.get(m, {})} for m in METHODS},
    "forward_entropy": {(_AUV, "cac"): _FORWARD_ENTROPY_CAC},
}
"""Recipes shipped beside the default ones, by name: (environment, method) -> TrainConfig
fields; installed into ``learners/pretrained/<env>/<recipe>/<method>/`` and found with
``learners.pretrained(env_id, method, recipe=name)``."""


def recipe(env_id: str, method: str, name: str | None = None) -> dict:
    """The training configuration of the shipped ``env_id``/``method`` policy of recipe
    ``name`` (None: the default recipe). Raises ``ValueError`` naming the recipes there are."""
    table = RECIPES if name is None else NAMED_RECIPES.get(name)
    if table is None:
        raise ValueError(f"no recipe named {name!r}; named recipes: {sorted(NAMED_RECIPES)} "
                         f"(or none, the default)")
    if (env_id, method) not in table:
        raise ValueError(f"recipe {name or 'default'!r} has no ({env_id}, {method}); it "
                         f"covers {sorted(table)}")
    return table[(env_id, method)]


def _recipe_table(name: str | None) -> dict[tuple[str, str], dict]:
    """The (environment, method) -> config table of recipe ``name`` (None: the default);
    empty for a name that is not a recipe."""
    return RECIPES if name is None else NAMED_RECIPES.get(name, {})


def covered_methods(envs: list[str], name: str | None = None) -> list[str]:
    """The methods recipe ``name`` (None: the default) trains for any of ``envs``, in
    :data:`METHODS` order (every method when it covers none of them, so that the recipe
    lookup names what it covers)."""
    table = _recipe_table(name)
    return [m for m in METHODS if any((e, m) in table for e in envs)] or list(METHODS)


def cli_command(env_id: str, method: str, config: dict, keys) -> str:
    """The ``python -m learners.train`` command of a run (``keys``: the non-default fields
    to spell out besides seed and steps), each value as the command line parses it."""
    def value(v) -> str:
        if isinstance(v, dict):
            return shlex.quote(json.dumps(v, separators=(",", ":")))
        if isinstance(v, list | tuple):
            return ",".join(str(x) for x in v)
        return shlex.quote(str(v))

    extra = "".join(f" --{k.replace('_', '-')} {value(config[k])}" for k in keys
                    if k not in ("seed", "steps"))
    return (f"python -m learners.train --env {env_id} --method {method} "
            f"--seed {config['seed']} --steps {config['steps']}{extra} --out DIR")

LOG_STRIDE = 50


def read_log(path: str | Path) -> pd.DataFrame:
    """A training ``log.csv`` (learners/trainer.py), its text column typed as text (it is
    empty outside Stage 2, which would otherwise make pandas guess per chunk)."""
    return pd.read_csv(path, dtype={"restricted_status": str})


def compare_runs(a: str | Path, b: str | Path) -> dict[str, Any]:
    """Whether two runs are the same run: their ``log.csv`` rows at the updates both logs
    hold (a shipped log keeps every 50th row), value for value, and every array of their
    ``policy.npz`` (when both have one: not a run still training) and of the snapshots both
    hold.

    Returns the rows compared, the first update at which they part (None: none), each
    log column that parts with the first update at which it does, earliest first (a
    statistic only one method logs, such as CAC's ``cert_policy`` beside `unrestricted`,
    parts from the first update while the training itself does not), and the numbers of
    policy files compared and of those whose arrays are all equal."""
    from controllers.policy import load_policy

    a, b = Path(a), Path(b)
    la, lb = (read_log(d / "log.csv").set_index("update") for d in (a, b))
    shared = la.index.intersection(lb.index)
    cols = [c for c in la.columns if c in lb.columns]
    xa, xb = la.loc[shared, cols], lb.loc[shared, cols]
    equal_cells = (xa == xb) | (xa.isna() & xb.isna())
    parted = sorted((int(equal_cells.index[~equal_cells[c].values][0]), c)
                    for c in cols if not equal_cells[c].all())
    snaps = sorted(p.relative_to(a) for p in (a / "snapshots").glob("policy_*.npz"))
    final = [Path("policy.npz")] if (a / "policy.npz").exists() and (b / "policy.npz").exists() \
        else []  # a run still training has none yet
    files = final + [f for f in snaps if (b / f).exists()]

    def arrays(path: Path) -> list[np.ndarray]:
        return [x for layer in load_policy(path)[0] for x in layer]

    equal = sum(
        len(wa) == len(wb) and all(np.array_equal(x, y) for x, y in zip(wa, wb, strict=True))
        for wa, wb in ((arrays(a / f), arrays(b / f)) for f in files))
    return {"log rows compared": len(shared),
            "first differing update": parted[0][0] if parted else None,
            "columns that part (first update)": {c: u for u, c in parted},
            "policy files compared": len(files), "policy files equal": equal}


def install(run_dir: Path, env_id: str, method: str, dest_root: Path = PRETRAINED_DIR,
            recipe_name: str | None = None) -> Path:
    """Copy a finished run into the shipped layout (see the module docstring), for the
    default recipe or the named ``recipe_name``."""
    run_dir = Path(run_dir)
    dest = dest_root / pretrained_dir(env_id, method, recipe_name).relative_to(PRETRAINED_DIR)
    dest.mkdir(parents=True, exist_ok=True)
    shutil.copy2(run_dir / "policy.npz", dest / "policy.npz")
    shutil.copy2(run_dir / "config.json", dest / "config.json")
    shutil.copy2(run_dir / "summary.json", dest / "summary.json")
    slim_checkpoint(run_dir / "checkpoint.pt", dest / "checkpoint.pt")
    log = read_log(run_dir / "log.csv")
    log.iloc[::LOG_STRIDE].to_csv(dest / "log.csv", index=False)
    write_readme(dest, env_id, method, recipe_name)
    return dest


def write_readme(dest: Path, env_id: str, method: str, recipe_name: str | None = None) -> Path:
    """Write a shipped run's ``README.md`` (the command that regenerates it, seed, budget,
    wall time, the host that trained it and what retraining elsewhere gives, this
    interpreter's package versions) from its ``config.json`` and
    ``summary.json``."""
    dest = Path(dest)
    config = json.loads((dest / "config.json").read_text())
    summary = json.loads((dest / "summary.json").read_text())
    table = _recipe_table(recipe_name)
    command = cli_command(env_id, method, config, table.get((env_id, method), {}))
    flag = "" if recipe_name is None else f" --recipe {recipe_name}"
    title = method if recipe_name is None else f"{method} (recipe {recipe_name})"
    deploy = deployment_options({"config": config, "env_kwargs": config.get("env_kwargs")})
    env_line = (f"Evaluate it on `{make_call(env_id, deploy)}` (`learners.make_env(path)` "
                f"makes it).\n\n") if deploy else ""
    versions = "\n".join(f"- {k}: {v}" for k, v in package_versions().items())
    host = summary.get("host")
    host_line = ("The host was not recorded (runs trained before `host` entered "
                 "`summary.json`)." if not host else
                 f"Trained on: {host['cpu']} ({host['machine']}, torch CPU kernels "
                 f"{host['torch_cpu_capability']}).")
    path = dest / "README.md"
    path.write_text(
        f"# {env_id} — {title}\n\n"
        f"Regenerate: `python -m learners.reproduce --env {env_id}{flag} --methods {method}`\n"
        f"(equivalently `{command}` followed by `learners.reproduce.install`).\n\n"
        f"{env_line}"
        f"Seed {config['seed']}, {config['steps']} environment steps, "
        f"{summary['updates']} updates, {summary['wall_s']:.0f} s wall time on the machine "
        f"that trained it. The full configuration is `config.json`; `summary.json` holds "
        f"the training command's own report. `log.csv` keeps every {LOG_STRIDE}th row of "
        f"the per-update log.\n\n{host_line} The seeded command repeats this run bit for "
        f"bit on the same CPU and package versions; on another CPU the floating-point "
        f"kernels can differ and retraining gives a new draw of the recipe, not this "
        f"run.\n\nPackage versions:\n{versions}\n"
    )
    return path


def _train_one(job: tuple[str, str, str, str | None]) -> str:
    from learners.training import train

    env_id, method, work, name = job
    config = dict(recipe(env_id, method, name))
    out = Path(work) / pretrained_dir(env_id, method, name).relative_to(PRETRAINED_DIR)
    train(env=env_id, method=method, out=out, progress=False, **config)
    return str(install(out, env_id, method, recipe_name=name))


def reproduce(envs: list[str], methods: list[str], work: Path, jobs: int = 2,
              recipe_name: str | None = None) -> list[str]:
    """Train and install every selected recipe, ``jobs`` at a time (fails before training
    when one does not exist)."""
    todo = [(e, m, str(work), recipe_name) for e in envs for m in methods]
    for e, m, _, name in todo:
        recipe(e, m, name)
    if jobs <= 1:
        return [_train_one(j) for j in todo]
    from learners.training import exit_with_parent

    with ProcessPoolExecutor(max_workers=jobs, initializer=exit_with_parent) as pool:
        return list(pool.map(_train_one, todo))


def _round(x: float, digits: int | None) -> float:
    return x if x != x else round(x, digits)  # NaN (a summary without timings) stays NaN


def summary_table(root: Path = PRETRAINED_DIR,
                  recovery_window: tuple[int, int] | None = None,
                  success_window: tuple[int, int] | None = None,
                  saturation: bool = False) -> pd.DataFrame:
    """Training cost and final training-window rates of every run under ``root``.

    A run is a directory holding ``summary.json``, ``config.json`` and ``log.csv`` (the
    shipped layout by default, whose rows name the recipe, or e.g. a study's ``policies/``
    folder, whose rows name the run's directory). A summary without a wall time reads NaN
    there. ``recovery_window = (start, end)`` adds the guard's recovery share over the
    Stage-2 log rows with ``start <= env_step < end`` (:func:`recovery_share`);
    ``success_window`` the mean training success over the log rows of either stage in its
    window (:func:`success_share`; over Stage 1's last 150k env steps, the prospect
    studies' P2). ``saturation`` adds whether Stage 2's actor saturated
    (:func:`saturation_diagnostics`). Runs with
    ``stage2_anneal_gate`` add ``S2 anneal start``, the env step their anneal started at;
    runs with ``stage1_gate`` add ``S1 env steps`` and ``S1 gate rate``, where their Stage 1
    ended and the gate's success rate then.
    A table with a run on two update threads (``TrainConfig.update_threads``) gets a
    ``threads`` column, torch threads / update threads of each run, to read its wall time by
    (and / the one-critic phases' torch threads, when a run set ``single_critic_threads``);
    a table of runs from more than one recorded CPU (``summary.json``'s ``host``) a ``cpu``
    column ("not recorded" for runs from before the field).
    """
    root = Path(root)
    rows = []
    for f in sorted(root.rglob("summary.json")):
        d = f.parent
        s = json.loads(f.read_text())
        cfg = json.loads((d / "config.json").read_text())
        wall = s.get("wall_s", float("nan"))
        rel = d.relative_to(root)
        run = ({"recipe": rel.parts[1] if len(rel.parts) == 3 else "default"}
               if root == PRETRAINED_DIR else {"run": str(rel)})
        rows.append({**run, "env": cfg["env_id"].split("/")[-1], "method": cfg["method"],
                     "env steps": s["env_steps"], "updates": s["updates"],
                     "wall min": _round(wall / 60, 1),
                     "env steps/s": _round(s.get("env_steps_per_s", float("nan")), None),
                     "updates/s": _round(s.get("overall_updates_per_s", float("nan")), 1),
                     "train success": s["success_rate"], "train collision": s["collision_rate"],
                     **diagnostics(read_log(d / "log.csv"), recovery_window, success_window,
                                   saturation),
                     # TrainConfig.stage2_anneal_gate runs: where the anneal started
                     **({"S2 anneal start": s["stage2_anneal_start"]}
                        if "stage2_anneal_start" in s else {}),
                     # TrainConfig.stage1_gate runs: where Stage 1 ended, and its gate rate
                     **({"S1 env steps": s["stage1_env_steps"],
                         "S1 gate rate": _round(s["stage1_gate_rate"], 3)}
                        if "stage1_env_steps" in s else {}),
                     "threads": (cfg.get("torch_threads", 1), cfg.get("update_threads", 1),
                                 cfg.get("single_critic_threads")),
                     "cpu": (s.get("host") or {}).get("cpu", "not recorded")})
    single_critic = any(r["threads"][2] is not None for r in rows)
    show_threads = single_critic or any(r["threads"][1] != 1 for r in rows)
    several_hosts = len({r["cpu"] for r in rows}) > 1
    for r in rows:  # the columns only where they tell
        torch_threads, update_threads, one_critic = r.pop("threads")
        if show_threads:
            r["threads"] = f"{torch_threads} / {update_threads}" + (
                f" / {one_critic or torch_threads}" if single_critic else "")
        cpu = r.pop("cpu")
        if several_hosts:
            r["cpu"] = cpu
    if root == PRETRAINED_DIR:  # by environment, its default recipe first
        rows.sort(key=lambda r: (r["env"], r["recipe"] != "default", r["recipe"], r["method"]))
    return pd.DataFrame(rows)


def diagnostics(log: pd.DataFrame, recovery_window: tuple[int, int] | None,
                success_window: tuple[int, int] | None = None,
                saturation: bool = False) -> dict:
    out = stage2_diagnostics(log)
    if saturation:
        out.update(saturation_diagnostics(log))
    if recovery_window is not None:
        start, end = recovery_window
        out[f"S2 recovery {start:,}-{end:,}"] = recovery_share(log, start, end)
    if success_window is not None:
        start, end = success_window
        out[f"train success {start:,}-{end:,}"] = success_share(log, start, end)
    return out


def _window_mean(log: pd.DataFrame, column: str, start: int, end: int, digits: int) -> float:
    """Mean of ``column`` over the rows of ``log`` with ``start <= env_step < end`` (its
    NaNs left out), rounded; NaN without the column or without values there."""
    if column not in log:
        return float("nan")
    values = log[(log.env_step >= start) & (log.env_step < end)][column].dropna()
    return round(float(values.mean()), digits) if len(values) else float("nan")


def success_share(log: pd.DataFrame, start: int, end: int) -> float:
    """Mean of ``success_rate`` (the goal rate of the last 100 training episodes at each
    row) over the log rows of either stage with ``start <= env_step < end``: how often the
    training episodes reached the goal in that stretch, a number the trainer has without
    held-out scenes. A mean over the rows the log holds (every update in a study's run,
    every 50th in a shipped log), so the two layouts differ in the last digits. NaN
    without rows there (a run that has not got that far)."""
    return _window_mean(log, "success_rate", start, end, 3)


def recovery_share(log: pd.DataFrame, start: int, end: int) -> float:
    """Mean of the guard's ``recovery`` flag over the Stage-2 log rows with ``start <=
    env_step < end``: how often the certificate guard ascended J1 alone in that stretch of
    training. NaN for a run without a guard or without Stage-2 rows there (e.g. a run still
    training)."""
    return _window_mean(log[log.stage == "stage2"], "recovery", start, end, 2)


def stage2_first_step(log: pd.DataFrame) -> int | None:
    """The env step of a training log's first Stage-2 row (where a ``stage1_gate`` run's
    gate let Stage 2 start); None for a single-stage run or one still in Stage 1."""
    s2 = log.env_step[log.stage == "stage2"]
    return int(s2.min()) if len(s2) else None


BLOCK_COLUMNS = ("success_rate", "collision_rate", "recovery", "entropy", "alpha",
                 "cert_policy")


def block_table(log: pd.DataFrame, block: int = 100_000,
                columns: tuple[str, ...] | list[str] = BLOCK_COLUMNS,
                max_block: int | None = None) -> pd.DataFrame:
    """A training log in env-step blocks counted from Stage 2's first env step: the mean of
    each of ``columns`` over the log rows of each block (for a training-episode column,
    the mean over the updates of its moving window, as ``log.csv`` holds it).

    Row ``k`` covers ``S2 + k * block <= env_step < S2 + (k + 1) * block``, where ``S2`` is
    the first env step of a Stage-2 row (Stage 2 of a ``stage1_gate`` run starts where its
    gate let it); a single-stage run, or one still in Stage 1, counts from env step 0. The
    index is the block's first env step from Stage 2 (``"S2+200k"``, ``"S2-100k"``; for a
    single-stage run the block's first env step, ``"200k"``), with
    ``env steps`` the block's absolute first env step and ``rows`` its number of log rows.
    ``max_block = K`` keeps the blocks before ``S2 + K * block``. A column the log does not
    have (``recovery`` without a guard) reads NaN; a name that is no column of any
    training log is refused."""
    from learners.trainer import LOG_COLUMNS

    if block <= 0:
        raise ValueError(f"block must be a positive number of env steps, got {block}")
    unknown = [c for c in columns if c not in LOG_COLUMNS]
    if unknown:
        raise ValueError(f"{unknown} are not log.csv columns; pick from {list(LOG_COLUMNS)}")
    start = stage2_first_step(log)
    origin = 0 if start is None else start
    k = (log.env_step - origin) // block
    if max_block is not None:
        log, k = log[k < max_block], k[k < max_block]
    out = log.reindex(columns=list(columns)).astype(float).groupby(k).mean()
    out.insert(0, "rows", log.groupby(k).size())
    out.insert(0, "env steps", origin + out.index * block)

    def steps(n: int) -> str:  # in thousands when the block is: "200k", "1,200k"; or "250"
        return f"{n // 1000:,}k" if block % 1000 == 0 else f"{n:,}"

    def label(i: int) -> str:
        off = i * block
        return steps(off) if start is None else f"S2{'+' if off >= 0 else '-'}{steps(abs(off))}"

    out.index = [label(int(i)) for i in out.index]
    return out


def snapshot_steps(run: str | Path) -> pd.DataFrame:
    """How far the actor moved between consecutive policy snapshots of a run
    (``snapshots/policy_*.npz``): the Euclidean distance between their flattened weight
    and bias arrays, indexed by the later snapshot's env step, with the stage it ends in
    (from ``log.csv``'s first Stage-2 env step; "stage1" for a single-stage run)."""
    from controllers.policy import load_policy

    run = Path(run)
    files = sorted((run / "snapshots").glob("policy_*.npz"))
    if len(files) < 2:
        raise ValueError(f"{run / 'snapshots'} holds {len(files)} policy snapshots; the "
                         "distances need two or more (TrainConfig.policy_snapshot_every)")

    def flat(f: Path) -> np.ndarray:
        return np.concatenate([x.ravel() for layer in load_policy(f)[0] for x in layer])

    start = stage2_first_step(read_log(run / "log.csv"))
    steps = [int(f.stem.split("_")[-1]) for f in files]
    prev, rows = flat(files[0]), []
    for f, step in zip(files[1:], steps[1:], strict=True):
        cur = flat(f)
        rows.append({"env step": step, "distance": float(np.linalg.norm(cur - prev)),
                     "stage": "stage2" if start is not None and step > start else "stage1"})
        prev = cur
    return pd.DataFrame(rows).set_index("env step")


def replay_outcomes(run: str | Path, last: int | None = None) -> dict[str, int]:
    """Counts of a run's ``replay.npz``: its transitions and those that end an episode at
    the goal, in a collision or at the time limit; with ``last``, only over the ``last``
    most recent transitions (the buffer's ring order unrolled)."""
    f = Path(run) / "replay.npz"
    if not f.is_file():
        raise FileNotFoundError(f"{f} does not exist: a run keeps its replay data when it "
                                "is paused (--stop-at) or trained with --checkpoint-every")
    with np.load(f, allow_pickle=False) as d:
        size, pos = int(d["size"]), int(d["pos"])
        order = np.roll(np.arange(size), -pos) if size == int(d["capacity"]) else np.arange(size)
        if last is not None:
            if last <= 0:
                raise ValueError(f"last must be positive, got {last}")
            order = order[-last:]
        return {"transitions": int(order.size),
                **{k: int(d[k][:size][order].sum()) for k in ("goal", "collision", "truncated")}}


def _cell(x: float, digits: int) -> str:
    """``digits`` decimals; a small nonzero value (a step size) in as many significant
    digits instead; NaN as an empty cell."""
    if x != x:
        return ""
    return f"{x:.{digits}g}" if x and abs(x) < 10.0 ** (1 - digits) else f"{x:.{digits}f}"


def _markdown(table: pd.DataFrame) -> str:
    """A GitHub Markdown table of ``table``'s columns, each cell as ``str`` gives it."""
    cols = list(table.columns)
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(str(v) for v in row) + " |"
              for row in table.itertuples(index=False)]
    return "\n".join(lines)


def format_blocks(run: Path, table: pd.DataFrame, digits: int = 3) -> str:
    """A :func:`block_table` as a markdown table headed by its run directory."""
    cells = pd.DataFrame({c: [f"{int(v):,}" if c in ("env steps", "rows") else _cell(v, digits)
                              for v in table[c]] for c in table.columns})
    cells.insert(0, "block", list(table.index))
    return f"{run}\n\n" + _markdown(cells)


def parse_window(text: str) -> tuple[int, int]:
    """``"800000:1000000"`` -> ``(800000, 1000000)``; a clear error otherwise."""
    start, sep, end = text.partition(":")
    try:
        window = (int(start.replace("_", "")), int(end.replace("_", "")))
    except ValueError:
        window = None
    if not sep or window is None or not 0 <= window[0] < window[1]:
        raise argparse.ArgumentTypeError(
            f"{text!r}: write START:END in env steps with 0 <= START < END, e.g. 800000:1000000")
    return window


def stage2_diagnostics(log: pd.DataFrame, window: int = 1_000) -> dict[str, float]:
    """What Stage 2 did to the certificate, from a per-update log (full, or the shipped
    every-50th row): the mean certificate over the last ``window`` updates of each stage,
    the share of Stage-2 rows with ``step . g1 < -1e-8`` (below round-off), the mean
    ``cos(g1, g2)``, and for a run with a certificate guard the share of its recovery steps.
    NaN for single-stage methods."""
    s1, s2 = log[log.stage == "stage1"], log[log.stage == "stage2"]
    if s1.empty or s2.empty:
        return dict.fromkeys(("cert end S1", "cert end S2", "S2 step.g1<0", "S2 cos(g1,g2)"),
                             float("nan"))

    def end(st: pd.DataFrame) -> float:
        return round(st.certificate_mean[st["update"] > st["update"].max() - window].mean(), 2)

    out = {"cert end S1": end(s1), "cert end S2": end(s2),
           "S2 step.g1<0": round(float((s2.step_dot_g1 < -1e-8).mean()), 2),
           "S2 cos(g1,g2)": round(s2.cos_g1_g2.mean(), 3)}
    if "recovery" in s2 and s2.recovery.notna().any():  # runs with TrainConfig.cert_tolerance
        out["S2 recovery"] = round(float(s2.recovery.dropna().mean()), 2)
    return out


SATURATION_BLOCK = 10_000


def saturation_diagnostics(log: pd.DataFrame, block: int = SATURATION_BLOCK) -> dict[str, float]:
    """Whether Stage 2's actor saturated, from a per-update log: the lowest median logged
    policy entropy over Stage 2's ``block``-env-step blocks (``S2 entropy min``) and the
    largest temperature of Stage 2 (``S2 alpha max``).

    A recovery step of the certificate guard (``recovery_step = "j1"``) ascends J1 alone,
    with no entropy term; in a long spell of recovery the pre-tanh means can grow without
    bound, the entropy plunges to minus tens or hundreds and the temperature, which that
    step ignores, climbs by orders of magnitude (docs/auv2d_experiments.md, "Stage 1's
    update as the recovery step" and "Fresh seeds 72-77"); read them against runs of the
    same recipe that did not saturate. NaN for single-stage methods."""
    s2 = log[log.stage == "stage2"]
    if s2.empty:
        return {"S2 entropy min": float("nan"), "S2 alpha max": float("nan")}
    medians = s2.groupby(s2.env_step // block)["entropy"].median()
    return {"S2 entropy min": round(float(medians.min()), 1),
            "S2 alpha max": float(f"{s2.alpha.max():.3g}")}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", action="append", dest="envs",
                    help="environment id (repeatable); default: all")
    ap.add_argument("--methods", default=None,
                    help="comma-separated; default: every method the recipe covers")
    ap.add_argument("--work", type=Path, default=Path("runs/reproduce"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--recipe", default=None, metavar="NAME",
                    help=f"a named recipe ({', '.join(sorted(NAMED_RECIPES))}); default: "
                    f"each environment's default recipe")
    ap.add_argument("--summary", nargs="?", const=PRETRAINED_DIR, default=None, type=Path,
                    metavar="ROOT", help="print the training cost of every shipped policy "
                    "(or of every run under ROOT) and exit")
    ap.add_argument("--compare", nargs=2, type=Path, default=None, metavar=("RUN_A", "RUN_B"),
                    help="say whether two run directories hold the same run (log rows at "
                    "their shared updates, policy and snapshot arrays) and exit")
    ap.add_argument("--recovery-window", type=parse_window, default=None, metavar="START:END",
                    help="with --summary: add the certificate guard's recovery share over "
                    "the Stage-2 log rows with START <= env step < END")
    ap.add_argument("--success-window", type=parse_window, default=None, metavar="START:END",
                    help="with --summary: add the mean training success over the log rows "
                    "with START <= env step < END (e.g. 450000:600000, the last 150k of a "
                    "600k Stage 1)")
    ap.add_argument("--saturation", action="store_true",
                    help="with --summary: add the lowest median policy entropy over Stage "
                    f"2's {SATURATION_BLOCK:,}-env-step blocks and Stage 2's largest "
                    "temperature (whether the actor saturated)")
    ap.add_argument("--blocks", nargs="+", type=Path, default=None, metavar="RUN",
                    help="print each run's log.csv in env-step blocks from Stage 2's start "
                    "(the mean of --columns per block) and exit")
    ap.add_argument("--block-size", type=int, default=100_000, metavar="STEPS",
                    help="with --blocks: env steps per block (default 100000)")
    ap.add_argument("--columns", default=",".join(BLOCK_COLUMNS),
                    help="with --blocks: comma-separated log.csv columns (default: "
                    f"{','.join(BLOCK_COLUMNS)})")
    ap.add_argument("--max-block", type=int, default=None, metavar="K",
                    help="with --blocks: only the blocks before S2 + K * block-size")
    ap.add_argument("--snapshot-steps", nargs="+", type=Path, default=None, metavar="RUN",
                    help="print how far each run's actor moved between consecutive policy "
                    "snapshots and exit")
    ap.add_argument("--replay", nargs="+", type=Path, default=None, metavar="RUN",
                    help="print how many of each run's replay transitions reach the goal, "
                    "collide or time out, and exit")
    ap.add_argument("--replay-last", type=int, default=None, metavar="N",
                    help="with --replay: also over the N most recent transitions")
    args = ap.parse_args(argv)
    if args.replay is not None:
        rows = []
        for run in args.replay:
            for last in [None] + ([] if args.replay_last is None else [args.replay_last]):
                try:
                    counts = replay_outcomes(run, last)
                except (ValueError, FileNotFoundError) as e:
                    ap.error(str(e))
                rows.append({"run": str(run), "window": "all" if last is None
                             else f"last {last:,}", **{k: f"{v:,}" for k, v in counts.items()}})
        print(_markdown(pd.DataFrame(rows)))
        return
    if args.snapshot_steps is not None:
        for run in args.snapshot_steps:
            try:
                t = snapshot_steps(run)
            except (ValueError, FileNotFoundError) as e:
                ap.error(str(e))
            rows = pd.DataFrame({"env step": [f"{i:,}" for i in t.index], "stage": t.stage,
                                 "distance": [f"{d:.2f}" for d in t.distance]})
            print(f"{run}\n\n" + _markdown(rows) + "\n")
        return
    for flag, value in (("--recovery-window", args.recovery_window),
                        ("--success-window", args.success_window),
                        ("--saturation", args.saturation or None)):
        if value is not None and args.summary is None:
            ap.error(f"{flag} needs --summary")
    if args.blocks is not None:
        cols = [c.strip() for c in args.columns.split(",") if c.strip()]
        for run in args.blocks:
            f = run / "log.csv"
            if not f.is_file():
                ap.error(f"{f} does not exist: --blocks takes run directories (each holding "
                         "the log.csv its training wrote)")
            try:
                t = block_table(read_log(f), args.block_size, cols, args.max_block)
            except ValueError as e:
                ap.error(str(e))
            print(format_blocks(run, t) + "\n")
        return
    if args.compare is not None:
        for k, v in compare_runs(*args.compare).items():
            print(f"{k}: {v}")
        return
    if args.summary is not None:
        print(_markdown(summary_table(args.summary, args.recovery_window,
                                      args.success_window, args.saturation)))
        return
    table = _recipe_table(args.recipe)
    envs = args.envs or sorted({e for e, _ in table}) or [""]
    methods = args.methods.split(",") if args.methods else covered_methods(envs, args.recipe)
    try:
        for e in envs:
            for m in methods:
                recipe(e, m, args.recipe)
    except ValueError as e:
        ap.error(str(e))
    for dest in reproduce(envs, methods, args.work, args.jobs, args.recipe):
        print(f"installed {dest}")


if __name__ == "__main__":
    main()
