"""Environment stepping throughput: one environment against the batched path.

    python -m studies.bench_env [--num-envs 1024] [--steps 200]

Prints environment-steps per second for a single ``gymnasium`` environment and for the
batched numpy path (``safenav.make_vec``) at ``--num-envs`` rows, for Nav2D and AUV2D,
with their ratio, measured side by side in one run. The batched figure includes the
same-step autoresets (scene generation) that happen during the run. Pin to one core
with ``taskset -c 0`` to measure single-core throughput.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import safenav


def single_steps_per_s(env_id: str, steps: int, seed: int = 0) -> float:
    env = gym.make(env_id)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (steps, *env.action_space.shape)).astype(np.float32)
    t0 = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def batched_steps_per_s(env_id: str, num_envs: int, steps: int, seed: int = 0) -> float:
    vec = safenav.make_vec(env_id, num_envs)
    vec.reset(seed=seed)
    rng = np.random.default_rng(seed)
    shape = (num_envs, *vec.single_action_space.shape)
    actions = rng.uniform(-1, 1, (steps, *shape)).astype(np.float32)
    t0 = time.perf_counter()
    for a in actions:
        vec.step(a)
    return num_envs * steps / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=200, help="batched steps per measurement")
    ap.add_argument("--single-steps", type=int, default=3000)
    args = ap.parse_args(argv)
    print(f"{'env':<22}{'single steps/s':>16}{'batched steps/s':>18}{'ratio':>9}"
          f"   (batched at {args.num_envs} envs)")
    for env_id in ("safenav/Nav2D-v0", "safenav/AUV2D-v0"):
        single = single_steps_per_s(env_id, args.single_steps)
        batched = batched_steps_per_s(env_id, args.num_envs, args.steps)
        print(f"{env_id:<22}{single:>16,.0f}{batched:>18,.0f}{batched / single:>8.1f}x")


if __name__ == "__main__":
    main()
