"""The kernels' results do not depend on their number of threads: the suite runs them on one (conftest.py), the
library's users on all the cores."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import torch

from torchtool.config import Config
from torchtool.models.neighbours import SERIAL_WORK, _threads_for, use_backend
from torchtool.protocol import condition_seeds, run

HERE = Path(__file__).resolve().parent


def history() -> dict[str, np.ndarray]:
    """A short mixed-condition protocol on the CPU kernels, with the number of threads the kernels ran on."""
    config = Config.for_profile("icdl2016", phase1_iterations=30, experience=(15, 30), attempts=3)
    seeds, labels = condition_seeds(4, ["GC", "MC", "GI", "MI", "RANDOM"], 2)
    with use_backend("kernels"):
        result = run(config, seeds, labels, dtype=torch.float64)
    arrays = {
        name: getattr(result.phase1, name).numpy()
        for name in ("motor", "sensory", "space", "controller", "model_interest", "p_hand")
    }
    arrays["chosen"] = np.stack([level.chosen.numpy() for level in result.phase2])
    arrays["threads"] = np.array(numba.get_num_threads())
    arrays["threads_small_large"] = np.array([_threads_inside(SERIAL_WORK - 1), _threads_inside(SERIAL_WORK)])
    return arrays


def _threads_inside(work: int) -> int:
    """The number of threads a kernel call over ``work`` stored items (two agents) would run on."""
    count, rows = torch.tensor([work // 2, work - work // 2]), torch.arange(2)
    with _threads_for(count, rows):
        inside = numba.get_num_threads()
    assert numba.get_num_threads() == int(numba.config.NUMBA_NUM_THREADS)  # restored
    return inside


def test_one_and_two_threads_give_the_same_histories(tmp_path):
    here = history()
    threads = 2 if int(here["threads"]) == 1 else 1  # the other of one and several
    path = tmp_path / "other.npz"
    code = (
        f"import sys; sys.path.insert(0, {str(HERE)!r}); import numpy as np, test_threads; "
        "np.savez(sys.argv[1], **test_threads.history())"
    )
    env = {**os.environ, "NUMBA_NUM_THREADS": str(threads)}
    subprocess.run([sys.executable, "-c", code, str(path)], cwd=HERE.parent, env=env, check=True, timeout=300)
    with np.load(path) as loaded:
        other = dict(loaded)
    assert int(other["threads"]) == threads
    assert here["threads_small_large"].tolist() == [1, 1] and other["threads_small_large"].tolist() == [1, 2]
    for name in here:
        if not name.startswith("threads"):
            np.testing.assert_array_equal(here[name], other[name], err_msg=name)
