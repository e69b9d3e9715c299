"""Forward kinematics of the planar 3-link arm (model.md §1.3).

Joint values q are in units of pi, already clipped to [-1, 1]. The cumulative absolute angles are
``a_j = 0.5 + sum_{k<=j} q_k``; the hand is at ``sum_j L_j (cos(pi a_j), sin(pi a_j))`` and the hand angle, the
orientation of the last link used to orient a held stick, is ``((a_3 + 1) mod 2) - 1`` (units of pi, in [-1, 1)).
At rest (q = 0) the arm is vertical and the hand is at (0, 1). The hand's position is smooth in q; its wrapped
angle jumps where a_3 crosses an odd integer.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from torchtool.config import ArmConfig


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Wrap an angle in units of pi to [-1, 1): ``((a + 1) mod 2) - 1`` (model.md §1.3, §1.4)."""
    return torch.remainder(angle + 1.0, 2.0) - 1.0


def absolute_angles(joints: torch.Tensor, config: ArmConfig) -> torch.Tensor:
    """Cumulative absolute link angles (..., 3), units of pi, from joint values (..., 3)."""
    return config.angle_shift + torch.cumsum(joints, dim=-1)


def link_points(joints: torch.Tensor, config: ArmConfig) -> torch.Tensor:
    """The base, the two elbows and the hand: (..., 4, 2) positions for joint values (..., 3)."""
    angles = math.pi * absolute_angles(joints, config)  # (..., 3)
    lengths = torch.tensor(config.link_lengths, dtype=joints.dtype, device=joints.device)
    links = torch.stack([torch.cos(angles), torch.sin(angles)], dim=-1) * lengths[:, None]  # (..., 3, 2)
    base = torch.zeros_like(links[..., :1, :])
    return torch.cat([base, torch.cumsum(links, dim=-2)], dim=-2)


class ArmPose(NamedTuple):
    """The hand over a movement, each field (...,) for joint values (..., 3)."""

    hand_x: torch.Tensor
    hand_y: torch.Tensor
    last_angle: torch.Tensor
    """The last link's cumulative angle a_3, units of pi, not wrapped (the hand angle is its wrap)."""
    direction_x: torch.Tensor
    """cos(pi * a_3): the unit vector along the last link, which a held stick extends (model.md §1.4)."""
    direction_y: torch.Tensor
    """sin(pi * a_3)."""


def arm_pose(joints: torch.Tensor, config: ArmConfig) -> ArmPose:
    """Hand position, hand angle and last-link direction for joint values (..., 3), as separate planes.

    Works on one coordinate plane at a time (no stacking), which is what makes a batch of movements fast; a
    (A, T, 3) view of a joint-major (A, 3, T) tensor gives contiguous planes.
    """
    length_1, length_2, length_3 = config.link_lengths
    absolute_1 = config.angle_shift + joints[..., 0]
    absolute_2 = absolute_1 + joints[..., 1]
    absolute_3 = absolute_2 + joints[..., 2]
    hand_x = torch.zeros_like(absolute_1)
    hand_y = torch.zeros_like(absolute_1)
    for length, absolute in ((length_1, absolute_1), (length_2, absolute_2)):
        hand_x.add_(torch.cos(math.pi * absolute), alpha=length)
        hand_y.add_(torch.sin(math.pi * absolute), alpha=length)
    direction_x = torch.cos(math.pi * absolute_3)
    direction_y = torch.sin(math.pi * absolute_3)
    hand_x.add_(direction_x, alpha=length_3)
    hand_y.add_(direction_y, alpha=length_3)
    return ArmPose(hand_x, hand_y, absolute_3, direction_x, direction_y)


def hand_pose(joints: torch.Tensor, config: ArmConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """Hand position and hand angle for joint values (..., 3).

    Returns:
        ``(hand, angle)``: hand position (..., 2) and hand angle (...,) in units of pi, wrapped to [-1, 1).
    """
    pose = arm_pose(joints, config)
    return torch.stack([pose.hand_x, pose.hand_y], dim=-1), wrap_angle(pose.last_angle)
