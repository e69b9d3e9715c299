"""The tasks of the Gymnasium environment: what one movement is rewarded for and when an episode succeeds.

Every task reads only the movement's :class:`~torchtool.env.Outcome`; rewards are float32, computed elementwise
(no reductions across agents), so an environment's reward never depends on the batch it is stepped in.

* ``toy_to_origin`` — reward ``-|toy|``, minus the Euclidean distance of the toy's final position (where it stays,
  ``Outcome.final_toy``) to the origin, the arm's base. Success: the movement moved the toy (a coordinate by more
  than ``moved_tolerance``) and left it within :data:`ORIGIN_RADIUS` of the origin. (The reset box holds the target
  disk: without the first condition about 3 % of phase-1 starts succeeded by leaving the toy alone.)
* ``capture`` — reward 1 on success, else 0. Success: the toy was captured by the stick's magnet during the movement
  and moved (``|dy| > moved_tolerance``, the sensory vector's displacement; docs/model.md "Bootstrap, phase 1,
  phase 2"). For the phase-2 problems, which the hand cannot reach, this is exactly the learner's phase-2 success.
* ``capture_shaped`` — the same success, with a dense reward for optimisers: 1 on success; else, if the stick was
  grasped, ``-min(d_magnet, 2)`` with ``d_magnet`` the smallest distance over the movement from the magnet to the
  toy's start; if not, ``-2 - d_handle`` with ``d_handle`` the smallest distance from the hand to the stick's handle
  at rest. Grasping the stick therefore always pays, and bringing the magnet to the toy pays more.
"""

from __future__ import annotations

import enum

import torch

from torchtool import spaces
from torchtool.config import EnvConfig
from torchtool.env import Outcome

ORIGIN_RADIUS = 0.1
"""``toy_to_origin`` succeeds when a movement leaves the toy strictly within this distance of the origin: the
world's touching scale (the stick's grasp radius and the magnet's capture radius are 0.1, docs/model.md "World")."""


def _distance(x: torch.Tensor, y: torch.Tensor, point_x: float | torch.Tensor, point_y: float | torch.Tensor):
    """Elementwise Euclidean distance (not ``hypot``, whose vectorised and scalar paths can round differently)."""
    delta_x, delta_y = x - point_x, y - point_y
    return torch.sqrt(delta_x * delta_x + delta_y * delta_y)


class Task(enum.Enum):
    """What a movement is rewarded for; an episode terminates on the task's success."""

    TOY_TO_ORIGIN = "toy_to_origin"
    CAPTURE = "capture"
    CAPTURE_SHAPED = "capture_shaped"

    def success(self, outcome: Outcome, config: EnvConfig) -> torch.Tensor:
        """(A,) bool: the movement achieved the task."""
        if self is Task.TOY_TO_ORIGIN:
            moved = ((outcome.final_toy - outcome.context).abs() > config.sensory.moved_tolerance).any(dim=1)
            return moved & (_distance(outcome.final_toy[:, 0], outcome.final_toy[:, 1], 0.0, 0.0) < ORIGIN_RADIUS)
        moved = outcome.sensory[:, spaces.DISPLACEMENT][:, 1].abs() > config.sensory.moved_tolerance
        return outcome.toy_captured_by_magnet & moved

    def reward(self, outcome: Outcome, config: EnvConfig) -> torch.Tensor:
        """(A,) float32 reward of each movement."""
        success = self.success(outcome, config)
        if self is Task.TOY_TO_ORIGIN:
            reward = -_distance(outcome.final_toy[:, 0], outcome.final_toy[:, 1], 0.0, 0.0)
        elif self is Task.CAPTURE:
            reward = success.to(outcome.sensory.dtype)
        else:
            handle_x, handle_y = config.stick.handle_rest
            to_handle = _distance(outcome.hand_x, outcome.hand_y, handle_x, handle_y).amin(dim=1)
            start_x, start_y = outcome.context[:, 0:1], outcome.context[:, 1:2]
            to_toy = _distance(outcome.magnet_x, outcome.magnet_y, start_x, start_y).amin(dim=1)
            shaped = torch.where(outcome.stick_grasped, -to_toy.clamp(max=2.0), -2.0 - to_handle)
            reward = torch.where(success, torch.ones_like(shaped), shaped)
        return reward.to(torch.float32)
