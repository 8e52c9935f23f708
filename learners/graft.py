"""Graft parts of one run's paused state into another run's checkpoint, to resume.

    python -m learners.graft --base RUN_A --donor RUN_B --out RUN_A_WITH_B [--part actor]
    python -m learners.graft ... --part task_critic,rng

The experiment this serves: two seeds of one configuration, paused at the same env step
(``learners.train ... --stop-at N``), one of which goes on to fail in Stage 2 and one to
pass. Does the outcome follow the seed's safety critic, its actor, or the rest of its
state? ``OUT`` receives everything of ``BASE`` (networks, optimisers, temperature, replay
data, RNG states, counters, ``config.json``, ``log.csv`` and policy snapshots) except the
parts named, which come from ``DONOR``:

- ``safety_critic`` (the default): ``Q1``, its target network and its Adam state;
- ``actor``: the actor, its Adam state, any ``actor_ema`` average, and the entropy
  temperature with its optimiser (the policy's exploration is part of the policy);
- ``task_critic``: ``Q2``, its target and its Adam state (in Stage 1 of the two-stage
  methods ``Q2`` is not trained, so at Stage 2's start this is its random initialisation);
- ``rng``: the trainer's random streams (minibatch indices, action noise), so that the
  run draws what the donor would have drawn next. The training environments' episode
  seeds follow the configuration's ``seed`` and stay the base's.

Continue it with ``BASE``'s own training flags plus ``--out OUT --resume``. With
``--donor`` equal to ``--base`` the copy is unchanged: the control cell, which resumes
exactly as the grafted one does (a resumed run starts fresh episodes,
:meth:`Trainer.resume`).

``OUT/graft.json`` records the two sources, their seeds, the env step and the parts. The two runs
must share their configuration except ``seed`` (so the networks have the same shapes and
the critic the same meaning) and sit at the same env step. Configurations whose Stage 2
compares against the critic's own running certificate (``cert_tolerance``) are refused:
that reference was taken with the base's critic and policy and would not describe the
graft. The window of recent training episodes (the log's episode columns) stays the base's;
it is replaced within ``log_window`` episodes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

from learners.checkpoint import load_checkpoint
from learners.config import TrainConfig

__all__ = ["PARTS", "graft", "main"]

#: The checkpoint entries of each part that can be grafted.
PARTS = {
    "safety_critic": ("q1", "q1_targ", "q1_opt"),
    "actor": ("actor", "actor_ema", "actor_opt", "log_alpha", "alpha_opt"),
    "task_critic": ("q2", "q2_targ", "q2_opt"),
    "rng": ("torch_generator", "numpy_generator", "cert_generators"),
}


def _run_dir(path: str | Path) -> Path:
    path = Path(path)
    run = path.parent if path.name == "checkpoint.pt" else path
    if not (run / "checkpoint.pt").is_file():
        raise FileNotFoundError(f"no checkpoint.pt in {run}")
    return run


def graft(base: str | Path, donor: str | Path, out: str | Path,
          part: str | Sequence[str] = "safety_critic") -> Path:
    """Write ``out``: ``base``'s run directory with ``donor``'s ``part`` (one name, a
    comma-separated list or a sequence of them; module docstring); returns ``out``.
    Nothing existing is overwritten."""
    parts = [p.strip() for p in part.split(",")] if isinstance(part, str) else list(part)
    unknown = [p for p in parts if p not in PARTS]
    if unknown or not parts:
        raise ValueError(f"part must be one or more of {', '.join(PARTS)}, got {part!r}")
    keys = [k for p in parts for k in PARTS[p]]
    base, donor, out = _run_dir(base), _run_dir(donor), Path(out)
    if out.exists() and any(out.iterdir()):
        raise FileExistsError(f"{out} exists and is not empty; choose a new directory")
    if not (base / "replay.npz").is_file():
        raise FileNotFoundError(
            f"{base} has no replay.npz to resume from; pause the run with "
            "`learners.train ... --stop-at N` (or train with --checkpoint-every)"
        )
    a, b = load_checkpoint(base), load_checkpoint(donor)
    cfg_a, cfg_b = TrainConfig.from_dict(a["config"]), TrainConfig.from_dict(b["config"])
    differ = [f.name for f in dataclasses.fields(TrainConfig)
              if f.name != "seed" and getattr(cfg_a, f.name) != getattr(cfg_b, f.name)]
    if differ:
        raise ValueError(
            f"{base} and {donor} differ in {', '.join(differ)}; a part can only be grafted "
            "between runs of one configuration (seeds may differ)"
        )
    if cfg_a.cert_tolerance is not None:
        raise ValueError(
            "the configuration sets cert_tolerance, whose reference certificate was taken "
            "with the base run's own critic and policy; graft into a configuration without it"
        )
    if a["env_step"] != b["env_step"] or a["phase_index"] != b["phase_index"]:
        raise ValueError(
            f"{base} is at env step {a['env_step']} (phase {a['phase_index']}), {donor} at "
            f"{b['env_step']} (phase {b['phase_index']}); pause both at the same step "
            "(`learners.train ... --stop-at N`)"
        )
    state: dict[str, Any] = dict(a)
    for key in keys:
        state[key] = b[key]
    out.mkdir(parents=True, exist_ok=True)
    for name in ("config.json", "log.csv", "replay.npz"):
        shutil.copy2(base / name, out / name)
    if (base / "snapshots").is_dir():
        shutil.copytree(base / "snapshots", out / "snapshots", dirs_exist_ok=True)
    torch.save(state, out / "checkpoint.pt")
    record = {
        "base": str(base),
        "donor": str(donor),
        "base_seed": cfg_a.seed,
        "donor_seed": cfg_b.seed,
        "env_step": int(a["env_step"]),
        "parts": parts,
        "grafted": keys if base.resolve() != donor.resolve() else [],
    }
    (out / "graft.json").write_text(json.dumps(record, indent=2) + "\n")
    return out


def main(argv: list[str] | None = None) -> Path:
    p = argparse.ArgumentParser(
        prog="python -m learners.graft",
        description="Copy a paused run with parts of another run's state (safety critic, "
        "actor, task critic, random streams), to continue with `learners.train ... --resume`.",
    )
    p.add_argument("--base", type=Path, required=True,
                   help="run directory whose state is kept, all but the grafted part")
    p.add_argument("--donor", type=Path, required=True,
                   help="run directory whose part is taken (the base itself: a plain copy)")
    p.add_argument("--part", default="safety_critic",
                   help=f"what to take from the donor, one or more of {', '.join(PARTS)}, "
                   "comma-separated (default: safety_critic)")
    p.add_argument("--out", type=Path, required=True, help="new run directory to write")
    args = p.parse_args(argv)
    try:
        out = graft(args.base, args.donor, args.out, args.part)
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        raise SystemExit(f"learners.graft: {e}") from None
    rec = json.loads((out / "graft.json").read_text())
    whose = f"seed {rec['donor_seed']}'s" if rec["grafted"] else "its own"
    what = " and ".join(p.replace("_", " ") for p in rec["parts"])
    print(f"wrote {out}: seed {rec['base_seed']}'s run at {rec['env_step']} env steps with "
          f"{whose} {what}; continue it with the base run's training flags plus "
          "--out OUT --resume")
    return out


if __name__ == "__main__":
    main()
