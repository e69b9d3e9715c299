"""The kernels' results do not depend on their number of threads: the suite runs them on one (conftest.py), the
library's users on all the cores; and each call takes the compilation its size and the threads call for."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest
import torch

from torchtool.config import Config
from torchtool.models import _kernels, neighbours
from torchtool.models.neighbours import SERIAL_WORK, use_backend, use_serial_work
from torchtool.protocol import condition_seeds, run

HERE = Path(__file__).resolve().parent


KERNELS = ("nearest", "context_measures", "contextual_choice", "identical_min", "stored_exactly")
"""The kernels a protocol run calls under the ``kernels`` backend (no k-d trees)."""


def history(parallel: bool = False) -> dict[str, np.ndarray]:
    """A short mixed-condition protocol on the CPU kernels, with the number of threads the kernels ran on.

    ``parallel``: every kernel call goes through the kernels' parallel compilation (``SERIAL_WORK`` = 0), where
    otherwise calls this small take the one-thread one.
    """
    config = Config.for_profile("icdl2016", phase1_iterations=30, experience=(15, 30), attempts=3)
    seeds, labels = condition_seeds(4, ["GC", "MC", "GI", "MI", "RANDOM"], 2)
    with use_backend("kernels"), use_serial_work(0 if parallel else neighbours.SERIAL_WORK):
        result = run(config, seeds, labels, dtype=torch.float64)
    arrays = {
        name: getattr(result.phase1, name).numpy()
        for name in ("motor", "sensory", "space", "controller", "model_interest", "p_hand")
    }
    arrays["chosen"] = np.stack([level.chosen.numpy() for level in result.phase2])
    arrays["repeated"] = np.stack([level.repeated.numpy() for level in result.phase2])
    arrays["threads"] = np.array(numba.get_num_threads())
    arrays["threads_parallel_compiled"] = np.array([bool(getattr(_kernels, k).parallel.signatures) for k in KERNELS])
    arrays["threads_small_large"] = np.array([_is_parallel(SERIAL_WORK - 1), _is_parallel(SERIAL_WORK)])
    return arrays


def _is_parallel(work: int) -> bool:
    """Whether a kernel call over ``work`` stored items takes the parallel compilation."""
    chosen = neighbours._compiled_for(_kernels.nearest, work)
    assert chosen in (_kernels.nearest.serial, _kernels.nearest.parallel)
    return chosen is _kernels.nearest.parallel


def test_the_compilation_follows_the_threads_and_the_work_size(monkeypatch):
    """One thread: always the one-thread compilation; several: the parallel one from SERIAL_WORK stored items on."""
    monkeypatch.setattr(numba, "get_num_threads", lambda: 1)
    assert [_is_parallel(0), _is_parallel(SERIAL_WORK), _is_parallel(10**9)] == [False, False, False]
    monkeypatch.setattr(numba, "get_num_threads", lambda: 2)
    assert [_is_parallel(0), _is_parallel(SERIAL_WORK - 1), _is_parallel(SERIAL_WORK)] == [False, False, True]
    with use_serial_work(0):
        assert [_is_parallel(0), _is_parallel(SERIAL_WORK - 1)] == [True, True]
    assert neighbours.SERIAL_WORK == SERIAL_WORK and not _is_parallel(SERIAL_WORK - 1)  # the value comes back


@pytest.mark.parametrize("work", [-1, 2.5, None, True])
def test_serial_work_rejects_what_is_not_a_count(work):
    with pytest.raises(ValueError, match="serial work: expected a non-negative number of stored items"):
        with use_serial_work(work):
            pass


@pytest.mark.slow  # numba compiles every parallel kernel afresh in a new checkout; the test above checks the choice
def test_one_and_two_threads_give_the_same_histories(tmp_path):
    """This process's kernels on one thread against another's on two, every call through the parallel kernels."""
    here = history()
    if int(here["threads"]) != 1:
        pytest.skip("NUMBA_NUM_THREADS gives this process several threads; the comparison needs one (conftest.py)")
    path = tmp_path / "other.npz"
    code = (
        f"import sys; sys.path.insert(0, {str(HERE)!r}); import numpy as np, test_threads; "
        "np.savez(sys.argv[1], **test_threads.history(parallel=True))"
    )
    env = {**os.environ, "NUMBA_NUM_THREADS": "2"}
    subprocess.run([sys.executable, "-c", code, str(path)], cwd=HERE.parent, env=env, check=True, timeout=300)
    with np.load(path) as loaded:
        other = dict(loaded)
    assert int(other["threads"]) == 2 and other["threads_parallel_compiled"].all()
    assert here["threads_small_large"].tolist() == [False, False]  # one thread: always the one-thread compilation
    assert other["threads_small_large"].tolist() == [False, True]  # two: parallel from SERIAL_WORK items on
    assert not here["threads_parallel_compiled"].any()  # small calls on one thread never compile the parallel kernels
    for name in here:
        if not name.startswith("threads"):
            np.testing.assert_array_equal(here[name], other[name], err_msg=name)
