"""Benchmark of one training update, phase by phase: where a training's wall time goes.

    python -m studies.bench_trainer [--env safenav/AUV2D-v0] [--run DIR] [--updates 100]
                                   [--fill 5000] [--set FIELD=VALUE ...]

Builds the trainer of a configuration (a run directory's ``config.json`` with ``--run``,
else the defaults for ``--env``), fills its replay buffer with random-action steps and
times, in one process and phase by phase, ``--updates`` updates of each phase's critics
alone (Stage 1: Q1; Stage 2: Q1 and Q2) and of the whole update (Stage 1: with the SAC
actor step on Q1; Stage 2: with both actor gradients and Eq. (3), whose solve time is the
trainer's own ``solve_s`` counter).
Prints median milliseconds per update, the ratios between the phases, and what the
configuration's update count costs at these rates (its env steps at
``updates_per_step / num_envs`` updates each; collection is not included). Timings follow
the machine's load: run it alone and read the ratios.

``--set FIELD=VALUE`` (repeatable; VALUE is JSON, e.g. ``critic_hidden=[128,128,128]``,
``torch_threads=2``) benchmarks a second configuration, the first with those TrainConfig
fields changed, in the same process with the rounds interleaved, and prints the ratio of
the two projected update times: a candidate recipe's saving, measured side by side.
``--set update_threads=2`` measures the two-thread update, which changes no number of the
run, only its time (``TrainConfig.update_threads``); ``--set single_critic_threads=2`` the
Stage-1 update on two torch threads (``TrainConfig.single_critic_threads``, the same).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import numpy as np
import torch

from learners.averaging import run_config
from learners.config import TrainConfig
from learners.trainer import Trainer


def load_config(run: str | None, env_id: str) -> TrainConfig:
    """The run's TrainConfig (its ``config.json``), or the defaults for ``env_id``."""
    if run is None:
        return TrainConfig(env_id=env_id, method="cac")
    try:
        return TrainConfig.from_dict(run_config(run))
    except FileNotFoundError as e:
        raise SystemExit(f"--run: {e}") from None


def with_overrides(cfg: TrainConfig, sets: list[str]) -> TrainConfig:
    """``cfg`` with ``FIELD=VALUE`` overrides (VALUE parsed as JSON, else a string)."""
    changes = {}
    for item in sets:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise SystemExit(f"--set {item!r}: write FIELD=VALUE, e.g. critic_hidden=[128,128]")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        changes[name] = value
    try:
        return TrainConfig.from_dict({**dataclasses.asdict(cfg), **changes})
    except (TypeError, ValueError) as e:
        raise SystemExit(f"--set: {e}") from None


def updates_per_phase(cfg: TrainConfig) -> dict[str, int]:
    """The trainer's update count in each phase (its schedule in ``Trainer.train``), and
    Stage 2's critic warm-up (``"warmup"``, critics only) apart."""
    out, first, e = {}, True, cfg.num_envs
    for phase, n in cfg.stage_steps():
        # vector steps whose env-step count reaches learning_starts (first phase only)
        k0 = max(-(-cfg.learning_starts // e), 1) if first else 1
        out[phase] = int(cfg.updates_per_step * max(n // e - k0 + 1, 0))
        first = False
    if "stage2" in out:
        out["warmup"] = cfg.stage2_critic_warmup
    return out


def time_updates(tr: Trainer, phase_index: int, n: int, actor: bool) -> tuple[float, float]:
    """Median wall seconds per update and mean Eq. (3) solve seconds per update."""
    tr.phase_index = phase_index
    for _ in range(5):  # warm-up: allocations, the solver's first build
        tr.update(actor=actor)
    walls, solve0 = [], tr.timing["solve_s"]
    for _ in range(n):
        t = time.perf_counter()
        tr.update(actor=actor)
        walls.append(time.perf_counter() - t)
    return float(np.median(walls)), (tr.timing["solve_s"] - solve0) / n


def bench(tr: Trainer, n: int) -> list[tuple[str, float, float]]:
    """(phase, median s/update, Eq. (3) s/update) of each timed phase, on ``tr``'s threads."""
    torch.set_num_threads(tr.cfg.torch_threads)
    return [
        ("S1 critics", *time_updates(tr, 0, n, actor=False)),
        ("stage 1", *time_updates(tr, 0, n, actor=True)),
        ("S2 critics", *time_updates(tr, 1, n, actor=False)),
        ("stage 2", *time_updates(tr, 1, n, actor=True)),
    ]


def report(cfg: TrainConfig, rows: list[tuple[str, float, float]]) -> float:
    """Print one configuration's table; return its projected seconds of updates."""
    print(f"{cfg.env_id} {cfg.method}: batch {cfg.batch_size}, actor {list(cfg.actor_hidden)}, "
          f"critics {list(cfg.critic_hidden)} (twin), torch threads {cfg.torch_threads}, "
          f"stage-2 step {cfg.stage2_step}, {cfg.updates_per_step:g} updates per vector step")
    base = rows[0][1]
    print(f"{'update':>11} {'ms/update':>10} {'x S1 critics':>13} {'Eq. (3) ms':>11}")
    for name, wall, solve in rows:
        print(f"{name:>11} {wall * 1e3:10.1f} {wall / base:13.2f} {solve * 1e3:11.2f}")
    counts = updates_per_phase(cfg)
    per = {"stage1": rows[1][1], "warmup": rows[2][1], "stage2": rows[3][1]}
    total = sum(counts[p] * per[p] for p in counts)
    parts = ", ".join(f"{p} {counts[p]:,} updates x {per[p] * 1e3:.1f} ms" for p in counts)
    print(f"this configuration ({cfg.steps:,} env steps): {parts} = {total / 60:.1f} min "
          f"of updates (collection not included)")
    return total


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="safenav/AUV2D-v0")
    ap.add_argument("--run", help="a training run directory: benchmark its configuration")
    ap.add_argument("--updates", type=int, default=100, help="timed updates per phase")
    ap.add_argument("--fill", type=int, default=5_000,
                    help="random-action transitions in the buffer first (at least a batch)")
    ap.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                    help="also benchmark the configuration with this TrainConfig field "
                         "changed (repeatable; VALUE is JSON)")
    args = ap.parse_args(argv)
    if args.updates < 1:
        raise SystemExit("--updates must be at least 1")
    cfgs = [load_config(args.run, args.env)]
    if args.set:
        cfgs.append(with_overrides(cfgs[0], args.set))
    for cfg in cfgs:
        if not cfg.two_stage:
            raise SystemExit(f"method {cfg.method!r} has no Stage 2; benchmark a cac run")
        if args.fill < cfg.batch_size:
            raise SystemExit(f"--fill must be at least the batch size, {cfg.batch_size}")
    trainers = [Trainer(cfg, None, progress=False) for cfg in cfgs]
    for tr in trainers:
        while tr.buffer.size < args.fill:
            tr.collect(random_actions=True)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"{os.cpu_count()} CPUs, load average {load:.1f}")
    print("S1 critics: the Stage-1 critic update alone (Q1); S2 critics: Stage 2's (Q1 and "
          "Q2; also the critic warm-up); stage 1 / 2: the whole update with the actor step")
    rows: list[list[tuple[str, float, float]]] = []
    for _ in range(2):  # two interleaved rounds; the second is reported
        rows = [bench(tr, args.updates) for tr in trainers]
    totals = [report(cfg, r) for cfg, r in zip(cfgs, rows, strict=True)]
    if len(totals) == 2:
        print(f"with {' '.join(args.set)}: {totals[1] / totals[0]:.2f} x the first "
              f"configuration's update time")


if __name__ == "__main__":
    main()
