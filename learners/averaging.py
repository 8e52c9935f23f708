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

    python -m learners.averaging RUN_DIR --committee [--last-fraction 0.25] [--out FILE]

writes instead the *committee* of the same window, ``RUN_DIR/policy_committee.npz``
(:func:`committee_policy`): an output ensemble, not a weight average. Its action is
``tanh(mean_k mu_k(obs))``, the tanh of the members' mean pre-tanh outputs (the means of
their Gaussians), so a member that stalls or collides in a state is outvoted there by the
others, where a weight average can land between members on a network that behaves like
none of them. It is written in the ``policy.npz`` format as one wider network, exactly: the
first layer stacks the members' first layers, each hidden layer is block-diagonal in
theirs, and the output layer is ``(1/K) [W_1 ... W_K]`` with the mean of their biases
(K members of width h cost a K h-wide network, whose hidden layers take about K^2 times
one member's multiply-adds; a study's `ms/step` columns show the cost). Like the average
it needs no evaluation, so its held-out evaluation is unbiased.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

import numpy as np
import scipy.linalg

from controllers.policy import load_policy
from learners.config import TrainConfig

__all__ = ["average_policy", "averaging_window", "committee_policy", "run_config",
           "run_policies", "run_stages"]

_SNAPSHOT = re.compile(r"policy_(\d+)\.npz")


def run_config(run_dir: str | Path) -> dict:
    """The ``config.json`` of a training run directory."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir}: no config.json; pass a training run directory "
                                "(the `out` of learners.train)")
    return json.loads(path.read_text())


def run_stages(run_dir: str | Path) -> tuple[int, int]:
    """``(Stage 2's first env step, the run's env steps)`` of a training run directory; 0
    for the first when the method has no Stage 2. From ``config.json``, and from
    ``summary.json`` where the run's Stage 1 ran beyond its planned end
    (``TrainConfig.stage1_gate``; such a run's length is known only once it has ended)."""
    config = run_config(run_dir)
    cfg = TrainConfig.from_dict(config)
    s1, total = cfg.stage2_start() or 0, cfg.steps
    if cfg.stage1_gate is not None:
        path = Path(run_dir) / "summary.json"
        if not path.is_file():
            raise FileNotFoundError(f"{run_dir}: no summary.json; a run with stage1_gate "
                                    "has its stage boundary there, once it has finished")
        extra = int(json.loads(path.read_text())["stage1_env_steps"]) - s1
        s1, total = s1 + extra, total + extra
    return s1, total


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
    s1, total = run_stages(run_dir)
    start = round(total * (1.0 - last_fraction))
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
    window, layers, ref = _window_layers(run_dir, last_fraction)
    averaged = {}
    for i in range(len(layers[-1])):
        for j, name in enumerate(("weight", "bias")):
            averaged[f"layer{i}_{name}"] = np.mean(
                [lay[i][j].astype(np.float64) for lay in layers], axis=0).astype(np.float32)
    return _write(run_dir, window, ref, averaged, "averaged", last_fraction, out, command)


def committee_policy(run_dir: str | Path, last_fraction: float = 0.25,
                     out: str | Path | None = None, command: str | None = None) -> Path:
    """Write the committee of the policies of the last ``last_fraction`` of ``run_dir``'s
    env steps, ``tanh(mean_k mu_k(obs))``, as one block-structured network in the
    ``policy.npz`` format (module docstring); returns the written file."""
    run_dir = Path(run_dir)
    window, layers, ref = _window_layers(run_dir, last_fraction)
    k, n = len(layers), len(layers[0])
    if n < 2:
        raise ValueError(f"{window[-1][1]}: a committee needs at least one hidden layer")
    arrays = {}
    for i in range(n):
        ws = [lay[i][0].astype(np.float64) for lay in layers]
        bs = [lay[i][1].astype(np.float64) for lay in layers]
        if i == 0:
            w, b = np.concatenate(ws, axis=0), np.concatenate(bs)
        elif i < n - 1:
            w, b = scipy.linalg.block_diag(*ws), np.concatenate(bs)
        else:
            w, b = np.concatenate(ws, axis=1) / k, np.mean(bs, axis=0)
        arrays[f"layer{i}_weight"] = w.astype(np.float32)
        arrays[f"layer{i}_bias"] = b.astype(np.float32)
    return _write(run_dir, window, ref, arrays, "committee", last_fraction, out, command)


def _window_layers(run_dir: Path, last_fraction: float):
    """The window's ``(env steps, path)`` list, each member's layers and the last member's
    metadata, after checking that the members share an architecture and spaces."""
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
    return window, layers, ref


def _write(run_dir: Path, window, ref: dict, arrays: dict, kind: str, last_fraction: float,
           out: str | Path | None, command: str | None) -> Path:
    """Write ``arrays`` as ``RUN_DIR/policy_<kind>.npz`` (or ``out``), recording the window
    under ``metadata[kind]``."""
    meta = dict(ref)
    meta["n_layers"] = len(arrays) // 2
    meta[kind] = {"last_fraction": float(last_fraction),
                  "env_steps": [int(s) for s, _ in window],
                  "files": [str(p) for _, p in window]}
    function = "average_policy" if kind == "averaged" else "committee_policy"
    meta["command"] = command or f"learners.averaging.{function}({str(run_dir)!r}, " \
                                 f"last_fraction={last_fraction!r})"
    out = Path(out) if out is not None else run_dir / f"policy_{kind}.npz"
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez(tmp, metadata=np.array(json.dumps(meta)), **arrays)
    tmp.replace(out)
    return out


def main(argv: list[str] | None = None) -> Path:
    import shlex

    ap = argparse.ArgumentParser(prog="python -m learners.averaging",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("run_dir", type=Path, help="a training run directory with snapshots/")
    ap.add_argument("--last-fraction", type=float, default=0.25,
                    help="average the snapshots of this last fraction of the run's env steps")
    ap.add_argument("--committee", action="store_true",
                    help="write the committee (output ensemble) of the window instead, "
                         "RUN_DIR/policy_committee.npz")
    ap.add_argument("--out", type=Path, default=None,
                    help="output file (default RUN_DIR/policy_averaged.npz, or "
                         "policy_committee.npz with --committee)")
    args = ap.parse_args(argv)
    command = shlex.join(["python", "-m", "learners.averaging",
                          *(argv if argv is not None else sys.argv[1:])])
    write, kind = ((committee_policy, "committee") if args.committee
                   else (average_policy, "averaged"))
    try:
        path = write(args.run_dir, args.last_fraction, args.out, command=command)
    except (ValueError, FileNotFoundError) as e:
        sys.exit(f"error: {e}")
    steps = load_policy(path)[1][kind]["env_steps"]
    verb = "averaged" if kind == "averaged" else "committee of"
    print(f"{verb} {len(steps)} policies ({steps[0]:,} to {steps[-1]:,} env steps) -> {path}")
    return path


if __name__ == "__main__":
    main()
