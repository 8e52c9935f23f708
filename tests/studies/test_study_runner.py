"""The runner: identical rows on every backend (a real local Ray instance), and a study
killed with SIGKILL mid-run resumes to exactly the rows of an uninterrupted run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from studies.runner import TIMING_COLUMNS, run_study
from studies.spec import parse_study

ROOT = Path(__file__).resolve().parents[2]

TINY = """
[study]
name = "tiny"
envs = ["safenav/Nav2D-v0", "safenav/AUV2D-v0"]
methods = ["nominal"]
episodes = {episodes}
record = 2

[env_options."safenav/AUV2D-v0"]
max_steps = 150

[[variants]]
name = "default"

[[variants]]
name = "still"
env_options = {{ current_max = 0.0 }}
envs = ["safenav/AUV2D-v0"]
"""


def _study(episodes: int):
    return parse_study(TINY.format(episodes=episodes), where="tiny.toml")


def _comparable(df: pd.DataFrame) -> pd.DataFrame:
    return df.drop(columns=list(TIMING_COLUMNS)).reset_index(drop=True)


@pytest.fixture(scope="module")
def serial_rows(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    return run_study(_study(4), out, workers=1, progress=False, log=lambda *_: None), out


def test_serial_run_writes_results(serial_rows):
    rows, out = serial_rows
    assert len(rows) == 3 * 4  # (Nav2D default, AUV2D default, AUV2D noisy) x 4 episodes
    assert list(rows[["env", "variant"]].drop_duplicates().itertuples(index=False)) == [
        ("safenav/Nav2D-v0", "default"), ("safenav/AUV2D-v0", "default"),
        ("safenav/AUV2D-v0", "still")]
    resolved = json.loads((out / "resolved.json").read_text())
    assert resolved["git"]["commit"]
    assert resolved["env_configs"]["safenav/AUV2D-v0"]["still"]["current_max"] == 0.0
    assert resolved["env_configs"]["safenav/AUV2D-v0"]["default"]["current_max"] == 0.2
    on_disk = pd.read_csv(out / "episodes.csv")
    assert len(on_disk) == len(rows)
    trajs = sorted((out / "trajectories").glob("*.npz"))
    assert len(trajs) == 3 * 2
    with np.load(trajs[0]) as z:
        meta = json.loads(str(z["meta"]))
        row = rows[(rows.env == meta["env"]) & (rows.variant == meta["variant"])
                   & (rows.seed == meta["seed"])].iloc[0]
        assert len(z["actions"]) == row.steps
        assert z["obstacles"].shape[1] == 3


def test_variant_changes_rows(serial_rows):
    rows, _ = serial_rows
    auv = rows[rows.env == "safenav/AUV2D-v0"]
    a = auv[auv.variant == "default"].reset_index(drop=True)
    b = auv[auv.variant == "still"].reset_index(drop=True)
    assert (a.seed == b.seed).all()
    assert not np.allclose(a.path_length, b.path_length)  # no current: other paths


def test_local_pool_matches_serial(serial_rows, tmp_path):
    rows = run_study(_study(4), tmp_path, workers=2, progress=False, log=lambda *_: None)
    pd.testing.assert_frame_equal(_comparable(rows), _comparable(serial_rows[0]))


def test_ray_matches_serial(serial_rows, tmp_path):
    pytest.importorskip("ray")
    rows = run_study(_study(4), tmp_path, backend="ray", workers=2, progress=False,
                     log=lambda *_: None)
    pd.testing.assert_frame_equal(_comparable(rows), _comparable(serial_rows[0]))


def test_resume_after_sigkill(tmp_path):
    episodes = 20
    study_file = tmp_path / "tiny.toml"
    text = TINY.format(episodes=episodes).split("[[variants]]")[0]  # one variant: 2 runs
    study_file.write_text(text)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "studies.runner", str(study_file), "--out", str(out),
           "--workers", "2", "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    journal = out / "episodes.jsonl"
    deadline = time.monotonic() + 120
    try:
        while time.monotonic() < deadline:
            if journal.exists() and journal.read_bytes().count(b"\n") >= 25:
                break
            assert proc.poll() is None, proc.stdout.read().decode()
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        try:  # the pool's workers are ours too
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.stdout.close()
    done_before = journal.read_bytes().count(b"\n")
    total = 2 * episodes
    assert 25 <= done_before < total, "the study was not interrupted mid-run"

    resumed = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{done_before} of {total} episodes already done" in resumed.stdout
    lines = journal.read_text().splitlines()
    assert len(lines) == total  # nothing computed twice
    keys = [(r["run_hash"], r["seed"], r["repeat"]) for r in map(json.loads, lines)]
    assert len(set(keys)) == total

    fresh = run_study(parse_study(text), tmp_path / "fresh", workers=1, progress=False,
                      log=lambda *_: None)
    killed = pd.read_csv(out / "episodes.csv")
    fresh_csv = pd.read_csv(tmp_path / "fresh" / "episodes.csv")
    pd.testing.assert_frame_equal(_comparable(killed), _comparable(fresh_csv))
    assert len(fresh) == total


_WORKER_ENV = """
import json, os, sys
sys.path.insert(0, {root!r})
from studies.runner import _local_pool

def environ_at_start(_):
    with open(f"/proc/{{os.getpid()}}/environ", "rb") as f:
        pairs = dict(e.split(b"=", 1) for e in f.read().split(b"\\0") if b"=" in e)
    return {{k.decode(): pairs.get(k, b"").decode() for k in (b"OPENBLAS_NUM_THREADS",
                                                          b"OMP_NUM_THREADS")}}

if __name__ == "__main__":
    import studies.runner as r
    r._evaluate_task = environ_at_start
    print(json.dumps(list(_local_pool([0, 1], 2))))
"""


@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs /proc (Linux)")
def test_local_pool_workers_start_with_one_blas_thread(tmp_path):
    # A fresh interpreter without the thread variables: the workers must *start* with them
    # (numpy reads them at import, before any pool initializer runs).
    script = tmp_path / "pool_env.py"
    script.write_text(_WORKER_ENV.format(root=str(ROOT)))
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run([sys.executable, str(script)], env=env, capture_output=True,
                         text=True, timeout=120, check=True).stdout
    rows = json.loads(out.strip().splitlines()[-1])
    assert rows == [{"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}] * 2
