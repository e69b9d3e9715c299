from __future__ import annotations

import os
from pathlib import Path

# One thread for numba's parallel kernels (torchtool/models/_kernels.py), here and in the scripts the tests start:
# the tests' batches are a few agents, where a kernel call is dominated by its OpenMP threads' spin-waiting
# (about 10x the CPU time on a loaded 2-core machine), and the results do not depend on the number of threads
# (test_threads.py checks that against a two-thread run). Set before anything imports numba; a value given in the
# environment is kept.
os.environ.setdefault("NUMBA_NUM_THREADS", "1")
# Likewise one thread for torch's operators: the test files run in parallel, one per core (pytest-xdist, see
# pyproject.toml), and a few agents' tensors gain nothing from more threads.
os.environ.setdefault("OMP_NUM_THREADS", "1")

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

MAX_WORKERS = 4
"""The most test processes ``-n auto`` starts: each imports torch and compiles or loads the numba kernels, so more
workers than this cost memory and start-up time without shortening the longest test files."""

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"


def shared_dir() -> Path:
    """The shared reference folder: $TORCHTOOL_SHARED, else ../shared next to the checkout."""
    return Path(os.environ.get("TORCHTOOL_SHARED", ROOT.parent / "shared"))


@pytest.fixture(scope="session")
def golden_subset() -> dict[str, np.ndarray]:
    return dict(np.load(DATA / "golden_subset.npz", allow_pickle=False))


@pytest.fixture(scope="session")
def golden_full() -> dict[str, np.ndarray]:
    path = shared_dir() / "reference" / "golden" / "golden_env.npz"
    if not path.exists():
        pytest.skip(f"full golden set not present at {path}")
    return dict(np.load(path, allow_pickle=False))


def pytest_xdist_auto_num_workers(config) -> int:
    """``-n auto``: one worker per usable core, at most :data:`MAX_WORKERS`."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(MAX_WORKERS, usable))
