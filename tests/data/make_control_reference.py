"""Record phase-2 results of a small protocol run, as the code before the social settings gave them.

    PYTHONPATH=<checkout of commit b3b34f9> python tests/data/make_control_reference.py

Writes control_reference.npz next to this file: for both profiles, 5 conditions x 2 agents (root seed 3), phase 1 of
200 iterations, phase 2 at 100 and 200 with 10 attempts, the phase-2 records and the phase-1 motor commands.
``tests/test_social.py`` checks that the control setting reproduces them bit for bit. It was made at commit b3b34f9,
the last commit before the social settings, with one line changed there: phase 2's draw counters keyed by the
experience N, as they are now (docs/model.md §3.5), instead of the level's index in ``experience``. In b3b34f9's
``torchtool/protocol.py``, function ``phase2``::

    base = PHASE2_COUNTER + protocol.experience[level_index] * _LEVEL_STRIDE   # was: level_index * _LEVEL_STRIDE

To rebuild it, make that change on that commit and run this script there. (Unchanged, b3b34f9 rebuilds the earlier file,
with index-keyed counters, bit for bit.)
"""

import dataclasses
from pathlib import Path

import numpy as np
import torch

from torchtool.config import Config, NoisePlacement
from torchtool.protocol import condition_seeds, run

FIELDS = ("success", "attempts", "chosen", "tool_outcome", "p_hand", "measure")


def reference_run(profile: str):
    config = Config.for_profile(profile, phase1_iterations=200, experience=(100, 200), attempts=10)
    if profile == "paper":  # the paper profile as it was at b3b34f9: noise at the contextual output only
        agent = dataclasses.replace(config.agent, noise_placement=NoisePlacement.CONTEXTUAL_OUTPUT)
        config = dataclasses.replace(config, agent=agent)
    seeds, labels = condition_seeds(3, ["GC", "MC", "GI", "MI", "RANDOM"], 2)
    return config, seeds, labels


def main() -> None:
    torch.set_num_threads(1)
    arrays = {}
    for profile in ("paper", "icdl2016"):
        config, seeds, labels = reference_run(profile)
        result = run(config, seeds, labels)
        arrays[f"{profile}.phase1.motor"] = result.phase1.motor.numpy()
        for index, level in enumerate(result.phase2):
            for name in FIELDS:
                arrays[f"{profile}.{index}.{name}"] = getattr(level, name).numpy()
    np.savez_compressed(Path(__file__).with_name("control_reference.npz"), **arrays)


if __name__ == "__main__":
    main()
