"""The playground as Gymnasium environments, single and vectorised (an optional extra: ``pip install -e '.[gym]'``).

Importing this module registers, for :func:`gymnasium.make` and :func:`gymnasium.make_vec`:

==============================  ===================================================================
id                              environment
==============================  ===================================================================
``torchtool/ToolUse-v0``        :class:`ToolUseEnv`, default task ``capture`` (any keyword may be set)
``torchtool/Capture-v0``        task ``capture``: 1 when the stick's magnet captures and moves the toy
``torchtool/CaptureShaped-v0``  task ``capture_shaped``: the same success, with a dense reward
``torchtool/ToyToOrigin-v0``    task ``toy_to_origin``: minus the toy's final distance to the origin
==============================  ===================================================================

``make_vec`` builds :class:`ToolUseVectorEnv` (one batched rollout per step) by default, or Gymnasium's own
``SyncVectorEnv`` of single environments with ``vectorization_mode="sync"``; the two give identical results.
The rules are in :mod:`torchtool.gym.task`, :mod:`torchtool.gym.start` and :mod:`torchtool.gym.observation`.
"""

from __future__ import annotations

import gymnasium

from torchtool.gym.env import ToolUseEnv
from torchtool.gym.episodes import MAX_MOVEMENTS
from torchtool.gym.observation import Observation
from torchtool.gym.start import Start
from torchtool.gym.task import ORIGIN_RADIUS, Task
from torchtool.gym.vector import ToolUseVectorEnv

ENVIRONMENT_IDS = {
    "torchtool/ToolUse-v0": {},
    "torchtool/Capture-v0": {"task": Task.CAPTURE.value},
    "torchtool/CaptureShaped-v0": {"task": Task.CAPTURE_SHAPED.value},
    "torchtool/ToyToOrigin-v0": {"task": Task.TOY_TO_ORIGIN.value},
}
"""The registered ids and the keyword arguments each fixes."""

for _id, _kwargs in ENVIRONMENT_IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id,
            entry_point="torchtool.gym.env:ToolUseEnv",
            vector_entry_point="torchtool.gym.vector:ToolUseVectorEnv",
            max_episode_steps=MAX_MOVEMENTS,  # truncation by gymnasium's TimeLimit, so that env.spec tells it
            kwargs={"max_movements": None, **_kwargs},
        )

__all__ = ["ENVIRONMENT_IDS", "ORIGIN_RADIUS", "Observation", "Start", "Task", "ToolUseEnv", "ToolUseVectorEnv"]
