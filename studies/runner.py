"""Run a study: every (run, episode seed, repeat) through ``safenav.run_episode``, resumably.

    python -m studies.runner STUDY.toml [--out DIR] [--backend local|ray] [--workers N]
                             [--address ADDR] [--profile NAME] [--episodes N] [--fresh]

Layout of ``DIR`` (default ``results/<study name>/``):

- ``study.toml`` — the study file as given; ``resolved.json`` — every run fully resolved
  (environment options, controller options, checkpoint and its sha256, run hash), the
  evaluation seeds, the git revision and the package versions;
- ``episodes.jsonl`` — the journal, one line per finished episode (:mod:`studies.store`);
- ``episodes.csv`` — the consolidated rows of this study, sorted canonically (study order
  of environments, methods and variants, then run seed, episode seed, repeat);
- ``trajectories/*.npz`` — recorded episodes (states, actions, h, scene) of the first
  ``record`` episode seeds of every run.

Backends give identical rows (every column but the wall-clock ``*_step_ms`` timings): an
episode depends only on its run and its seed, because ``run_episode`` reseeds both the
environment and the controller. ``local`` runs ``--workers`` processes (``forkserver``
start method, one thread each; ``--workers 1`` runs in this process); ``ray`` runs one task
per episode on a Ray cluster: ``--address`` of an existing one (whose nodes must have this
package installed and see the checkpoint paths), or a local instance with ``--workers``
CPUs. Only the driver writes files.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import sys
import time
from collections.abc import Iterable, Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from studies.spec import RunSpec, Study, load_study
from studies.store import Journal, atomic_write, atomic_write_text, git_revision, package_versions

__all__ = ["KEY_COLUMNS", "TIMING_COLUMNS", "evaluate", "run_study"]

KEY_COLUMNS = ("env", "method", "variant", "run_seed", "repeat")
TIMING_COLUMNS = ("mean_step_ms", "median_step_ms", "p90_step_ms")
"""Wall-clock columns: the only ones that differ between two runs of the same study."""

_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


# -- the worker side ---------------------------------------------------------------------------
_CACHE: collections.OrderedDict = collections.OrderedDict()


def _built(spec: RunSpec):
    """(env, controller) of ``spec``, kept for the next episodes of the same run."""
    from studies import methods

    key = spec.run_hash
    if key not in _CACHE:
        _CACHE[key] = methods.build(spec)
        while len(_CACHE) > 2:
            env, _ = _CACHE.popitem(last=False)[1]
            env.close()
    _CACHE.move_to_end(key)
    return _CACHE[key]


def _scene_arrays(env) -> dict[str, np.ndarray]:
    scene = env.unwrapped.scene
    if not hasattr(scene, "obstacles"):
        return {}
    return {"obstacles": np.asarray(scene.obstacles, float),
            "bounds": np.asarray(scene.bounds, float), "start": np.asarray(scene.start, float),
            "goal": np.asarray(scene.goal, float), "robot_radius": np.float64(scene.robot_radius),
            "safety_margin": np.float64(scene.safety_margin),
            "goal_tolerance": np.float64(scene.goal_tolerance)}


def evaluate(spec: dict[str, Any], seed: int, repeat: int = 0, record: bool = False):
    """One episode of the run ``spec`` (a :meth:`RunSpec.to_dict`): (journal record, trajectory).

    The trajectory is None unless ``record``; otherwise a dict of arrays (states, actions,
    h, and the scene's obstacles, bounds, start and goal for navigation tasks).
    """
    import safenav
    from studies.methods import Reseeded

    run = RunSpec(**spec)
    env, ctrl = _built(run)
    if repeat:
        ctrl = Reseeded(ctrl, repeat)
    ep = safenav.run_episode(ctrl, env, int(seed), record=record)
    rec = {"env": run.env_id, "method": run.method, "variant": run.variant,
           "run_seed": run.seed, "repeat": int(repeat), "run_hash": run.run_hash, **ep.row}
    traj = None
    if record:
        traj = {"states": ep.states, "actions": ep.actions, "h": ep.h, **_scene_arrays(env)}
    return rec, traj


def _limit_worker_threads() -> None:
    """One BLAS / OpenMP thread per worker: each worker is meant to take one core.

    The variables must be in the environment the workers *start* from. numpy's OpenBLAS
    reads them once, when numpy is imported, and a forkserver child has numpy imported
    (from the server) before any pool initializer runs, so setting them there came too late
    and each worker ran two OpenBLAS threads. A variable the user has set is left as it is.
    """
    for var in _THREAD_VARS:
        os.environ.setdefault(var, "1")


def _init_worker() -> None:
    # The thread variables are already in the worker's environment (_limit_worker_threads).
    if "torch" in sys.modules:  # imported later, torch reads OMP_NUM_THREADS itself
        sys.modules["torch"].set_num_threads(1)


def _evaluate_task(task):
    return evaluate(*task)


# -- backends ------------------------------------------------------------------------------------
def _serial(tasks: list[tuple]) -> Iterator[tuple]:
    for t in tasks:
        yield _evaluate_task(t)


def _local_pool(tasks: list[tuple], workers: int) -> Iterator[tuple]:
    import concurrent.futures as cf
    import multiprocessing as mp

    _limit_worker_threads()  # before the forkserver (or a spawned worker) starts
    method = "forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn"
    ctx = mp.get_context(method)
    window = 4 * workers
    with cf.ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker) as pool:
        it = iter(tasks)
        pending = set()
        try:
            for t in it:
                pending.add(pool.submit(_evaluate_task, t))
                if len(pending) >= window:
                    break
            while pending:
                done, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                for f in done:
                    yield f.result()
                    nxt = next(it, None)
                    if nxt is not None:
                        pending.add(pool.submit(_evaluate_task, nxt))
        except BaseException:
            for f in pending:
                f.cancel()
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _ray(tasks: list[tuple], workers: int, address: str | None) -> Iterator[tuple]:
    try:
        import ray
    except ImportError:
        raise RuntimeError("--backend ray needs ray: pip install 'safenav[ray]'") from None
    started = False
    if not ray.is_initialized():
        env_vars = {v: "1" for v in _THREAD_VARS}
        if address:
            ray.init(address=address, runtime_env={"env_vars": env_vars}, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False,
                     runtime_env={"env_vars": env_vars})
        started = True
    remote = ray.remote(num_cpus=1, max_retries=0)(_evaluate_task)
    window = 4 * max(1, int(ray.cluster_resources().get("CPU", workers)))
    it = iter(tasks)
    pending = []
    try:
        for t in it:
            pending.append(remote.remote(t))
            if len(pending) >= window:
                break
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield ray.get(done[0])
            nxt = next(it, None)
            if nxt is not None:
                pending.append(remote.remote(nxt))
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()


def execute(tasks: list[tuple], backend: str = "local", workers: int = 2,
            address: str | None = None) -> Iterator[tuple]:
    """Yield (record, trajectory) of each task as it finishes, on the chosen backend."""
    if backend == "local":
        if workers <= 1 or len(tasks) <= 1:
            return _serial(tasks)
        return _local_pool(tasks, min(workers, len(tasks)))
    if backend == "ray":
        return _ray(tasks, workers, address)
    raise ValueError(f"unknown backend {backend!r}; use 'local' or 'ray'")


# -- the driver ----------------------------------------------------------------------------------
def _traj_name(rec: dict[str, Any]) -> str:
    env = rec["env"].split("/")[-1]
    return (f"{env}__{rec['method']}__{rec['variant']}__s{rec['run_seed']}__"
            f"ep{rec['seed']}__r{rec['repeat']}.npz")


def _write_trajectory(out: Path, rec: dict[str, Any], traj: dict[str, np.ndarray]) -> None:
    meta = {k: rec[k] for k in ("env", "method", "variant", "run_seed", "seed", "repeat",
                                "outcome", "run_hash")}
    with atomic_write(out / "trajectories" / _traj_name(rec), "wb") as f:
        np.savez_compressed(f, meta=np.array(json.dumps(meta)), **traj)


def consolidate(study: Study, records: Iterable[dict[str, Any]]) -> pd.DataFrame:
    """This study's rows from journal records, in canonical order (stale runs left out)."""
    import safenav

    order = {r.run_hash: i for i, r in enumerate(study.runs)}
    seeds = set(study.episode_seeds)
    keep = [r for r in records if r["run_hash"] in order and r["seed"] in seeds
            and r.get("repeat", 0) < study.repeats]
    cols = [*KEY_COLUMNS, *safenav.COLUMNS, "run_hash"]
    df = pd.DataFrame(keep, columns=cols)
    if df.empty:
        return df
    df["_run"] = df["run_hash"].map(order)
    df = df.sort_values(["_run", "seed", "repeat"], kind="stable").drop(columns="_run")
    return df.reset_index(drop=True)


def resolved_config(study: Study, backend: str, workers: int, command: str) -> dict[str, Any]:
    """What resolved.json holds: the study, each env's full config per variant, provenance."""
    import safenav
    from studies.spec import coerce_env_options

    envs: dict[str, dict[str, Any]] = {}
    for r in study.runs:
        cfg = safenav.env_class(r.env_id).default_config
        opts = coerce_env_options(r.env_id, r.env_options)
        envs.setdefault(r.env_id, {})[r.variant] = dataclasses.asdict(
            dataclasses.replace(cfg, **opts))
    return {"study": study.to_dict(), "env_configs": envs, "git": git_revision(),
            "versions": package_versions(), "backend": backend, "workers": workers,
            "command": command, "written": datetime.now(UTC).isoformat(timespec="seconds")}


def run_study(study: Study, out: str | Path | None = None, *, backend: str = "local",
              workers: int = 2, address: str | None = None, fresh: bool = False,
              progress: bool = True, command: str | None = None,
              log=print) -> pd.DataFrame:
    """Run (or resume) ``study`` into ``out``; return its consolidated episode rows."""
    out = Path(out) if out is not None else Path("results") / study.name
    out.mkdir(parents=True, exist_ok=True)
    command = command or " ".join([Path(sys.executable).name, "-m", "studies.runner",
                                   *sys.argv[1:]])
    if fresh:
        for name in ("episodes.jsonl", "episodes.csv"):
            (out / name).unlink(missing_ok=True)
    atomic_write_text(out / "study.toml", study.source)
    atomic_write_text(out / "resolved.json", json.dumps(
        resolved_config(study, backend, workers, command), indent=2, default=str))
    for label, why in study.skipped:
        log(f"skipped {label}: {why}")
    t0 = time.perf_counter()
    with Journal(out / "episodes.jsonl") as journal:
        if journal.dropped_torn:
            log(f"{journal.path}: dropped a torn last line left by an interrupted run")
        done = journal.done()
        record_seeds = set(study.episode_seeds[:study.record])
        tasks = []
        for run in study.runs:
            d = run.to_dict()
            for s in study.episode_seeds:
                for k in range(study.repeats):
                    if (run.run_hash, s, k) not in done:
                        tasks.append((d, s, k, s in record_seeds and k == 0))
        total = study.n_episodes
        if total - len(tasks):
            log(f"resuming {study.name}: {total - len(tasks)} of {total} episodes already "
                f"done, {len(tasks)} to run")
        bar = None
        if progress and tasks:
            from tqdm.auto import tqdm

            bar = tqdm(total=total, initial=total - len(tasks), desc=study.name, unit="ep",
                       mininterval=0.5, dynamic_ncols=True)
        try:
            for rec, traj in execute(tasks, backend, workers, address):
                if traj is not None:
                    _write_trajectory(out, rec, traj)
                journal.append(rec)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(f"{rec['env'].split('/')[-1]} {rec['method']}",
                                        refresh=False)
        finally:
            if bar is not None:
                bar.close()
        rows = consolidate(study, journal.records)
        other = len(journal.records) - len(rows)
        if other:
            log(f"{journal.path}: {other} rows of other runs or seeds (variants that "
                f"--variant left out, or an earlier version of the study) are kept in the "
                f"journal but left out of episodes.csv and the tables; run the study "
                f"without --variant to tabulate every variant")
    with atomic_write(out / "episodes.csv") as f:
        rows.to_csv(f, index=False)
    if tasks:
        log(f"{study.name}: ran {len(tasks)} episodes in {time.perf_counter() - t0:.1f} s "
            f"({backend}, {workers} workers) -> {out}")
    return rows


def study_overrides(args) -> dict:
    """Study-field overrides from the common ``--episodes/--methods/--envs`` options."""
    overrides: dict = {}
    if args.episodes is not None:
        overrides["episodes"] = args.episodes
    if args.methods:
        overrides["methods"] = args.methods.split(",")
    if args.envs:
        overrides["envs"] = args.envs.split(",")
    return overrides


def add_backend_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--out", type=Path, default=None, help="results folder "
                    "(default results/<study name>)")
    ap.add_argument("--backend", choices=("local", "ray"), default="local")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                    help="local processes, or CPUs of a local Ray instance")
    ap.add_argument("--address", default=None, help="Ray: address of an existing cluster")
    ap.add_argument("--fresh", action="store_true", help="discard earlier rows in --out")
    ap.add_argument("--no-progress", action="store_true")


def main(argv: list[str] | None = None) -> pd.DataFrame:
    from studies.tables import display_table, summarize, to_markdown

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", type=Path, help="study TOML file")
    ap.add_argument("--profile", default=None, help="apply [profiles.NAME] of the study")
    ap.add_argument("--episodes", type=int, default=None, help="override study.episodes")
    ap.add_argument("--skip-unavailable", action="store_true",
                    help="drop runs whose controller or checkpoint does not exist yet")
    add_backend_args(ap)
    args = ap.parse_args(argv)
    overrides = {} if args.episodes is None else {"episodes": args.episodes}
    study = load_study(args.study, profile=args.profile, overrides=overrides,
                       skip_unavailable=args.skip_unavailable)
    rows = run_study(study, args.out, backend=args.backend, workers=args.workers,
                     address=args.address, fresh=args.fresh, progress=not args.no_progress)
    by = ["env", "method"] + (["variant"] if len(study.variants) > 1 else [])
    if not rows.empty:
        print(to_markdown(display_table(summarize(rows, by=by), by=by)))
    return rows


if __name__ == "__main__":
    main()
