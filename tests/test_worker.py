"""A worker process of a parallel run: its share of the cores, and its end with its parent's."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import numba
import pytest
import torch
from processes import running

from torchtool import worker

ROOT = Path(__file__).resolve().parents[1]


def test_use_threads_sets_torch_and_numba_threads():
    before = torch.get_num_threads(), numba.get_num_threads()
    try:
        worker.use_threads(1)
        assert torch.get_num_threads() == 1 and numba.get_num_threads() == 1
        worker.use_threads(10**6)  # numba: at most its NUMBA_NUM_THREADS
        assert numba.get_num_threads() == numba.config.NUMBA_NUM_THREADS
    finally:
        torch.set_num_threads(before[0])
        numba.set_num_threads(before[1])


def test_use_threads_refuses_fewer_than_one():
    with pytest.raises(ValueError, match="threads: expected a positive count, got 0"):
        worker.use_threads(0)


def test_cores_counts_what_this_process_may_use():
    expected = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    assert worker.cores() == expected >= 1


# A parent that starts a worker (which watches it, says so on the shared stdout, then sleeps), reports the worker's
# pid, and waits.
PARENT = """
import subprocess, sys, time
child = subprocess.Popen([sys.executable, "-c", CHILD])
print(child.pid, flush=True)
time.sleep(600)
"""
CHILD = """
import time
from torchtool import worker
worker.exit_with_parent(poll_seconds=0.05)
print("watching", flush=True)
time.sleep(600)
"""


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX process semantics")
def test_a_worker_ends_soon_after_its_parent_is_killed():
    parent = subprocess.Popen(
        [sys.executable, "-c", f"CHILD = {CHILD!r}\n{PARENT}"], cwd=ROOT, stdout=subprocess.PIPE, text=True
    )
    child = int(parent.stdout.readline())
    try:
        assert parent.stdout.readline().strip() == "watching"
        time.sleep(0.3)  # several of the watch's polls
        assert running(child)  # the watch does not end a worker whose parent is there
        parent.kill()  # SIGKILL: the parent cannot stop its worker itself
        parent.wait()
        deadline = time.monotonic() + 20
        while running(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not running(child), "the worker outlived its parent"
    finally:
        if running(child):
            os.kill(child, 9)
        parent.kill()


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX process semantics")
def test_a_worker_whose_parent_died_before_it_started_ends_at_once():
    # The parent's id as the parent gave it (its own), not the one read when the worker starts (already another).
    code = "from torchtool import worker; worker.exit_with_parent(parent=-5); import time; time.sleep(60)"
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, timeout=60, capture_output=True, text=True)
    assert (done.returncode, done.stderr) == (1, "") and time.monotonic() - started < 50  # ended, not failed


@pytest.mark.parametrize(
    ("cores", "tasks", "asked", "expected"),
    [
        (2, 2, None, (2, 1)),  # the default run's two profiles on two cores
        (8, 2, None, (2, 4)),  # at most the tasks; the cores shared among them
        (2, 1, None, (1, 2)),
        (2, 5, 1, (1, 2)),  # one process asked: every core
        (3, 5, 2, (2, 1)),  # threads round down
        (1, 4, None, (1, 1)),
        (4, 0, None, (1, 4)),  # no task still gets one process
    ],
)
def test_share_divides_the_cores_among_at_most_the_tasks(monkeypatch, cores, tasks, asked, expected):
    monkeypatch.setattr(worker, "cores", lambda: cores)
    assert worker.share(tasks, asked) == expected
