"""The training entry point: :func:`train` and the command line built from TrainConfig.

    python -m learners.train --env safenav/Nav2D-v0 --method cac --seed 0 --steps 200000 \\
        --out runs/nav2d-cac-0

Every other TrainConfig field is a flag too (``--num-envs 8``, ``--delta 0.1``,
``--critic-hidden 256,256,256``, ``--env-kwargs '{"max_steps": 200}'``); ``--help`` lists
them with their one-line docs. The run directory receives ``config.json``, ``log.csv``
(one row per update), ``checkpoint.pt``, ``policy.npz`` and ``summary.json``; the
throughput (environment steps/s, updates/s) is printed at the end.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import shlex
import sys
import types
import typing
from pathlib import Path
from typing import Any

from learners.config import TrainConfig
from learners.trainer import Trainer

__all__ = ["build_parser", "exit_with_parent", "main", "train"]

_ALIASES = {"env_id": "env"}


def train(
    env: str = "safenav/Nav2D-v0",
    method: str = "cac",
    seed: int = 0,
    steps: int = 200_000,
    out: str | Path | None = None,
    *,
    progress: bool = True,
    command: str | None = None,
    env_instance: Any | None = None,
    resume: bool = False,
    stop_at: int | None = None,
    **overrides: Any,
) -> dict[str, Any]:
    """Train one configuration; returns the summary (throughput, final episode statistics).

    ``overrides`` are TrainConfig fields. ``out=None`` keeps the log in memory only
    (``summary["log"]``) and writes no files. ``env_instance`` replaces the batched
    environment (tests use tiny synthetic ones). ``resume=True`` continues from
    ``out/checkpoint.pt`` (see :meth:`Trainer.resume`). ``stop_at`` pauses the run there
    with a resumable checkpoint (see :meth:`Trainer.train`).
    """
    cfg = TrainConfig(env_id=env, method=method, seed=seed, steps=steps, **overrides)
    if command is None:
        command = (
            "learners.train("
            + ", ".join(
                f"{k}={v!r}"
                for k, v in dict(
                    env=env,
                    method=method,
                    seed=seed,
                    steps=steps,
                    out=None if out is None else str(out),
                    **overrides,
                ).items()
            )
            + ")"
        )
    trainer = Trainer(cfg, out, env=env_instance, progress=progress, command=command)
    if resume:
        if out is None:
            raise ValueError("resume=True needs the run directory `out`")
        trainer.resume(Path(out) / "checkpoint.pt")
    summary = trainer.train(stop_at=stop_at)
    if out is None:
        summary["log"] = trainer.log_rows
    return summary


def exit_with_parent() -> None:
    """Make this pool worker exit as soon as the process that started it is gone.

    Use as the ``initializer`` of a process pool that trains. Killing a parent (SIGKILL, or
    SIGTERM with no clean-up) does not stop its pool workers: a training worker would go
    on for an hour writing snapshots and ``policy.npz`` into its run directory, possibly
    one that a new launch is using. A daemon thread waits on the parent's sentinel and
    ends the worker (``os._exit``) when it closes. No-op in a process without a
    multiprocessing parent.
    """
    import multiprocessing
    import os
    import threading

    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch() -> None:
        parent.join()
        os._exit(1)

    threading.Thread(target=watch, name="exit-with-parent", daemon=True).start()


def _field_type(f: dataclasses.Field) -> Any:
    hints = typing.get_type_hints(TrainConfig)
    return hints[f.name]


def _tuple_parser(kind: type, what: str):
    """A parser of comma-separated ``kind`` values, as ``128,128`` (also ``[128, 128]`` or
    ``(128, 128)``); ``what`` names them in the error (``integer widths such as 128,128``)."""

    def parse(s: str) -> tuple:
        body = s.strip().removeprefix("[").removesuffix("]").removeprefix("(").removesuffix(")")
        try:
            return tuple(kind(x) for x in body.split(",") if x.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected comma-separated {what}; got {s!r}") from None

    return parse


_parse_widths = _tuple_parser(int, "integer widths such as 128,128")
_parse_floats = _tuple_parser(float, "numbers such as 0,-1")


def _parser_for(tp: Any):
    origin = typing.get_origin(tp)
    if tp is bool:

        def parse_bool(s: str) -> bool:
            if s.lower() in ("1", "true", "yes"):
                return True
            if s.lower() in ("0", "false", "no"):
                return False
            raise argparse.ArgumentTypeError(f"expected true/false, got {s!r}")

        return parse_bool
    if tp in (int, float, str):
        return tp
    if origin is tuple:
        return _parse_floats if typing.get_args(tp)[0] is float else _parse_widths
    if origin is dict:
        return json.loads
    if origin in (typing.Union, types.UnionType):
        inner = [a for a in typing.get_args(tp) if a is not type(None)]
        base = _parser_for(inner[0])
        return lambda s: None if s.lower() == "none" else base(s)
    return ast.literal_eval


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m learners.train",
        description="Train CAC or a baseline (a TrainConfig) and write a run directory.",
    )
    p.add_argument("--out", type=Path, required=True, help="run directory to write")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from OUT/checkpoint.pt (written every --checkpoint-every steps)",
    )
    p.add_argument(
        "--stop-at",
        type=int,
        default=None,
        metavar="N",
        help="pause after N env steps with a checkpoint and its replay data, to continue "
        "with --resume (N = Stage 1's end: a Stage-2-start checkpoint)",
    )
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + _ALIASES.get(f.name, f.name).replace("_", "-")
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        p.add_argument(
            flag,
            dest=f.name,
            type=_parser_for(_field_type(f)),
            default=default,
            help=f"{_doc(f.name)} (default: {default!r})",
        )
    return p


def _doc(name: str) -> str:
    """The field's one-line docstring, read from the source of TrainConfig."""
    import inspect

    src = inspect.getsource(TrainConfig).splitlines()
    for i, line in enumerate(src):
        if line.strip().startswith(f"{name}:") and i + 1 < len(src):
            doc = src[i + 1].strip()
            if doc.startswith('"""'):
                return doc.strip('"')
    return ""


def main(argv: list[str] | None = None) -> dict[str, Any]:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(argv)
    fields = {f.name: getattr(args, f.name) for f in dataclasses.fields(TrainConfig)}
    cfg = TrainConfig(**fields)
    command = "python -m learners.train " + shlex.join(argv)
    trainer = Trainer(cfg, args.out, progress=not args.no_progress, command=command)
    if args.resume:
        ckpt = args.out / "checkpoint.pt"
        if not ckpt.is_file():
            raise SystemExit(f"--resume: no checkpoint at {ckpt}")
        trainer.resume(ckpt)
        print(f"resuming at {trainer.env_step} env steps, {trainer.updates} updates")
    if args.stop_at is not None:
        try:
            trainer.check_stop_at(args.stop_at)
        except ValueError as e:
            raise SystemExit(f"--stop-at: {e}") from None
    s = trainer.train(stop_at=args.stop_at)
    print(
        f"{cfg.method} on {cfg.env_id}, seed {cfg.seed}: {s['env_steps']} env steps, "
        f"{s['updates']} updates, {s['episodes']} episodes in {s['wall_s']:.1f} s"
    )
    print(
        f"throughput: {s['env_steps_per_s']:.0f} env-steps/s, "
        f"{s['overall_updates_per_s']:.1f} updates/s overall "
        f"({s['updates_per_s']:.1f} updates/s of update time; collection "
        f"{s['collect_s']:.1f} s, updates {s['update_s']:.1f} s, Eq. (3) {s['solve_s']:.1f} s)"
    )
    print(
        f"last {cfg.log_window} episodes: success {s['success_rate']:.2f}, "
        f"collision {s['collision_rate']:.2f}, timeout {s['timeout_rate']:.2f}"
    )
    print(f"wrote {args.out}/(config.json, log.csv, checkpoint.pt, policy.npz, summary.json)")
    if "stopped_at" in s:
        print(f"paused at {s['stopped_at']} env steps; continue with the same flags and --resume")
    return s
