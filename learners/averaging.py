"""The deployable policy averaged over a run's last snapshots (weight averaging).

    python -m learners.averaging RUN_DIR [--last-fraction 0.25] [--out FILE]

A run trained with ``policy_snapshot_every`` keeps ``snapshots/policy_<env steps>.npz``.
:func:`average_policy` averages, parameter by parameter, the snapshots taken in the last
``last_fraction`` of the run's env steps (with the final ``policy.npz`` when no snapshot
was taken at its step count) and writes the result as a ``policy.npz``-format file,
``RUN_DIR/policy_averaged.npz`` by default. This is stochastic weight averaging
(Izmailov et al., UAI 2018) of the actor's deterministic path, applied after training:
it needs no evaluation and no validation scenes, so the averaged policy is a fixed
function of the run, and its held-out evaluation is as unbiased as the final policy's.

For a two-stage method (``cac``, ``unrestricted``) the window must lie inside Stage 2 (the
Stage-1 policy is the safety-only policy); a window that reaches into Stage 1 is an error.
The file's metadata records the averaged files and their env steps (``averaged``).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np

from controllers.policy import load_policy
from learners.config import TrainConfig

__all__ = ["average_policy", "averaging_window", "run_config", "run_policies"]

_SNAPSHOT = re.compile(r"policy_(\d+)\.npz")


def run_config(run_dir: str | Path) -> dict:
    """The ``config.json`` of a training run directory."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir}: no config.json; pass a training run directory "
                                "(the `out` of learners.train)")
    return json.loads(path.read_text())


def run_policies(run_dir: str | Path) -> list[tuple[int, Path]]:
    """``(env steps, path)`` of a run's snapshots and of its final ``policy.npz`` (unless a
    snapshot was taken at the final step count), ordered by env steps."""
    run_dir = Path(run_dir)
    found: dict[int, Path] = {}
    for p in sorted((run_dir / "snapshots").glob("policy_*.npz")):
        m = _SNAPSHOT.fullmatch(p.name)
        if m:
            found[int(m.group(1))] = p
    final = run_dir / "policy.npz"
    if final.is_file():
        steps = int(load_policy(final)[1].get("env_steps", -1))
        found.setdefault(steps, final)
    return sorted(found.items())


def averaging_window(run_dir: str | Path, last_fraction: float = 0.25) -> list[tuple[int, Path]]:
    """``(env steps, path)`` of the policies :func:`average_policy` averages: those of the
    last ``last_fraction`` of ``run_dir``'s env steps (at least two, inside Stage 2 for a
    two-stage method)."""
    run_dir = Path(run_dir)
    if not 0.0 < last_fraction <= 1.0:
        raise ValueError(f"last_fraction must be in (0, 1], got {last_fraction}")
    config = run_config(run_dir)
    total = int(config["steps"])
    start = round(total * (1.0 - last_fraction))
    s1 = TrainConfig.from_dict(config).stage2_start() or 0
    if start < s1:
        raise ValueError(f"the last {last_fraction:g} of {total:,} env steps starts at "
                         f"{start:,}, inside Stage 1 (which ends at {s1:,}); choose "
                         f"last_fraction <= {(total - s1) / total:g}")
    window = [(s, p) for s, p in run_policies(run_dir) if start <= s <= total]
    if len(window) < 2:
        raise ValueError(f"{run_dir}: {len(window)} policy file(s) from {start:,} env steps on; "
                         "averaging needs at least two: train with policy_snapshot_every "
                         f"<= {max(1, (total - start) // 2):,} (and let the run finish)")
    return window


def average_policy(run_dir: str | Path, last_fraction: float = 0.25,
                   out: str | Path | None = None, command: str | None = None) -> Path:
    """Average the policies of the last ``last_fraction`` of ``run_dir``'s env steps
    (module docstring); returns the written file."""
    run_dir = Path(run_dir)
    window = averaging_window(run_dir, last_fraction)
    layers, metas = zip(*(load_policy(p) for _, p in window), strict=True)
    shapes, ref = [(w.shape, b.shape) for w, b in layers[-1]], metas[-1]
    for (_, p), lay, m in zip(window, layers, metas, strict=True):
        if [(w.shape, b.shape) for w, b in lay] != shapes:
            raise ValueError(f"{p}: its layers differ from {window[-1][1]}'s; snapshots of one "
                             "run must share an architecture")
        for field in ("env_id", "observation_space", "action_space"):
            if m.get(field) != ref.get(field):
                raise ValueError(f"{p}: {field} differs from {window[-1][1]}'s")
    averaged = {}
    for i in range(len(shapes)):
        for j, name in enumerate(("weight", "bias")):
            averaged[f"layer{i}_{name}"] = np.mean(
                [lay[i][j].astype(np.float64) for lay in layers], axis=0).astype(np.float32)
    meta = dict(ref)
    meta["averaged"] = {"last_fraction": float(last_fraction),
                        "env_steps": [int(s) for s, _ in window],
                        "files": [str(p) for _, p in window]}
    meta["command"] = command or f"learners.averaging.average_policy({str(run_dir)!r}, " \
                                 f"last_fraction={last_fraction!r})"
    out = Path(out) if out is not None else run_dir / "policy_averaged.npz"
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez(tmp, metadata=np.array(json.dumps(meta)), **averaged)
    tmp.replace(out)
    return out


def main(argv: list[str] | None = None) -> Path:
    import shlex

    ap = argparse.ArgumentParser(prog="python -m learners.averaging",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path, help="a training run directory with snapshots/")
    ap.add_argument("--last-fraction", type=float, default=0.25,
                    help="average the snapshots of this last fraction of the run's env steps")
    ap.add_argument("--out", type=Path, default=None,
                    help="output file (default RUN_DIR/policy_averaged.npz)")
    args = ap.parse_args(argv)
    command = shlex.join(["python", "-m", "learners.averaging",
                          *(argv if argv is not None else sys.argv[1:])])
    try:
        path = average_policy(args.run_dir, args.last_fraction, args.out, command=command)
    except (ValueError, FileNotFoundError) as e:
        sys.exit(f"error: {e}")
    meta = load_policy(path)[1]["averaged"]
    steps = meta["env_steps"]
    print(f"averaged {len(steps)} policies ({steps[0]:,} to {steps[-1]:,} env steps) -> {path}")
    return path


if __name__ == "__main__":
    main()
