"""Training pool workers end with their parent (learners.training.exit_with_parent)."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from learners.training import exit_with_parent

ROOT = Path(__file__).resolve().parents[2]

PARENT = r"""
import concurrent.futures as cf, multiprocessing as mp, os, sys, time
from learners.training import exit_with_parent
if __name__ == "__main__":
    ctx = mp.get_context(sys.argv[1])
    with cf.ProcessPoolExecutor(1, mp_context=ctx, initializer=exit_with_parent) as ex:
        print(ex.submit(os.getpid).result(), flush=True)
        ex.submit(time.sleep, 120).result()
"""


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"  # a zombie has exited (its reaper may be slow)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("method", ["spawn", "fork"])
def test_pool_worker_exits_when_its_parent_is_killed(method):
    parent = subprocess.Popen([sys.executable, "-c", PARENT, method], cwd=ROOT,
                              stdout=subprocess.PIPE, text=True)
    pid = None
    try:
        pid = int(parent.stdout.readline())
        assert _running(pid)
        parent.kill()  # SIGKILL: no clean-up in the parent at all
        parent.wait(timeout=30)
        deadline = time.monotonic() + 30
        while _running(pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not _running(pid), "the pool worker outlived its killed parent"
    finally:
        parent.kill()
        if pid is not None and _running(pid):
            os.kill(pid, signal.SIGKILL)


def test_exit_with_parent_is_a_no_op_in_the_main_process():
    exit_with_parent()  # no multiprocessing parent: returns, starts nothing
    assert all(t.name != "exit-with-parent" for t in threading.enumerate())
