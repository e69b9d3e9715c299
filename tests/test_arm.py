"""Arm kinematics against hand-computed poses."""

from __future__ import annotations

import math

import torch

from torchtool.config import ArmConfig
from torchtool.env import arm

CONFIG = ArmConfig()


def _pose(q):
    hand, angle = arm.hand_pose(torch.tensor([q], dtype=torch.float64), CONFIG)
    return hand[0].tolist(), float(angle[0])


def test_rest_pose_points_up():
    hand, angle = _pose([0.0, 0.0, 0.0])
    assert math.isclose(hand[0], 0.0, abs_tol=1e-15) and math.isclose(hand[1], 1.0)
    assert angle == 0.5


def test_straight_arm_rotated_by_the_first_joint():
    hand, angle = _pose([0.5, 0.0, 0.0])  # a quarter turn to the left: pointing along -x
    assert math.isclose(hand[0], -1.0) and math.isclose(hand[1], 0.0, abs_tol=1e-15)
    assert angle == -1.0  # 1.0 wraps to -1
    hand, _ = _pose([-0.25, 0.0, 0.0])
    assert math.isclose(hand[0], math.cos(math.pi / 4)) and math.isclose(hand[1], math.sin(math.pi / 4))


def test_bent_elbow():
    hand, angle = _pose([0.0, 0.5, 0.0])  # first link up (0, 0.5), the rest to the left: (-0.5, 0.5)
    assert math.isclose(hand[0], -0.5) and math.isclose(hand[1], 0.5)
    assert angle == -1.0
    hand, angle = _pose([0.0, 0.0, -0.5])  # the last link points right: (0.2, 0.8)
    assert math.isclose(hand[0], 0.2) and math.isclose(hand[1], 0.8)
    assert angle == 0.0


def test_link_points_end_at_the_hand():
    q = torch.rand(10, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 2 - 1
    points = arm.link_points(q, CONFIG)
    hand, _ = arm.hand_pose(q, CONFIG)
    assert points.shape == (10, 4, 2)
    torch.testing.assert_close(points[:, -1], hand)
    torch.testing.assert_close(points[:, 0], torch.zeros(10, 2, dtype=torch.float64))
    lengths = (points[:, 1:] - points[:, :-1]).norm(dim=-1)
    torch.testing.assert_close(lengths, torch.tensor([CONFIG.link_lengths] * 10, dtype=torch.float64))


def test_wrap_angle():
    got = arm.wrap_angle(torch.tensor([0.5, 1.0, -1.0, 1.5, -1.5, 3.25], dtype=torch.float64))
    torch.testing.assert_close(got, torch.tensor([0.5, -1.0, -1.0, -0.5, 0.5, -0.75], dtype=torch.float64))
