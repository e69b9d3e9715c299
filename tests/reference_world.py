"""One movement of the playground as a plain loop over its steps, written from docs/model.md §1 alone.

The batched :func:`torchtool.env.rollout` computes the grasps of all steps at once, as masks; this is the per-step
reading of the same rules (§1.2-§1.7), one movement at a time in float64 numpy, for the tests to compare with. It
reads the constants from an :class:`~torchtool.config.EnvConfig`, so that it follows a changed geometry too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from torchtool.config import EnvConfig

FREE, BY_HAND, BY_MAGNET = 0, 1, 2
"""The toy's grasp states (§1.5)."""


@dataclass
class Movement:
    """What one movement did, step by step (T = the DMP's recorded steps)."""

    sensory: np.ndarray
    """(17,) the sensory vector (§1.8)."""
    record: np.ndarray
    """(T, 6) per step: hand x, hand y, magnet x, magnet y, toy x, toy y (§1.6)."""
    toy_mode: np.ndarray
    """(T,) the toy's grasp state after each step."""
    stick_held: np.ndarray
    """(T,) bool, the stick held after each step."""
    tool_path: bool
    """The tool-path flag (§1.7.5)."""
    final_toy: np.ndarray
    """(2,) the toy after the last step, not clipped (§1.7.7)."""
    events: set[str]
    """Rare rules met: ``"switch"`` (the magnet's toy goes to the hand), ``"tie"`` (hand and magnet rules both hold
    for a free toy at one step: the hand wins), ``"rest capture"`` (the resting magnet captures the toy)."""


def joints(motor: np.ndarray, config: EnvConfig) -> np.ndarray:
    """(T, J) the DMP outputs of one command (9,), before the arm's clipping (§1.1-§1.2), by the recursion."""
    dmp = config.dmp
    centres, widths = (np.asarray(v) for v in dmp.basis())
    weights = motor[: dmp.num_joints * dmp.num_basis].reshape(dmp.num_joints, dmp.num_basis) * dmp.weight_scale
    goal = motor[dmp.num_joints * dmp.num_basis :] * dmp.goal_scale
    front = goal - dmp.start if dmp.goal_scaled_forcing else np.ones_like(goal)
    if dmp.zero_goal_front_term:
        front = np.where(goal == dmp.start, 1.0, front)
    y, dy, x = np.full(dmp.num_joints, dmp.start), np.zeros(dmp.num_joints), 1.0
    rows = []
    for _ in range(dmp.num_steps):
        x = x - dmp.alpha_x * x * dmp.dt
        psi = np.exp(-widths * (x - centres) ** 2)
        forcing = x * front * (weights @ psi) / psi.sum()
        ddy = dmp.alpha_y * (dmp.beta_y * (goal - y) - dy) + forcing
        dy = dy + ddy * dmp.dt
        y = y + dy * dmp.dt
        rows.append(y.copy())
    return np.array(rows)


def _wrap(angle: float) -> float:
    return ((angle + 1) % 2) - 1


def _within(a: np.ndarray, b: np.ndarray, radius: float) -> bool:
    return float(((a - b) ** 2).sum()) < radius**2


def movement(motor: np.ndarray, context: np.ndarray, config: EnvConfig) -> Movement:
    """One movement of the command ``motor`` (9,) with the toy at ``context`` (2,), step by step (§1.6)."""
    arm, stick, toy, sensory = config.arm, config.stick, config.toy, config.sensory
    q = np.clip(joints(np.clip(motor, -1.0, 1.0), config), -arm.joint_limit, arm.joint_limit)
    handle_rest = np.asarray(stick.handle_rest)
    magnet = np.asarray(stick.magnet_rest)
    held, mode, position = False, FREE, np.asarray(context, dtype=np.float64).copy()
    record, modes, helds, events = [], [], [], set()
    for step in range(config.dmp.num_steps):
        angles = arm.angle_shift + np.cumsum(q[step])  # §1.3
        hand = np.array(
            [
                sum(length * math.cos(math.pi * a) for length, a in zip(arm.link_lengths, angles, strict=True)),
                sum(length * math.sin(math.pi * a) for length, a in zip(arm.link_lengths, angles, strict=True)),
            ]
        )
        if not held and _within(hand, handle_rest, stick.grasp_radius):  # §1.4
            held = True
        if held:
            theta = math.pi * _wrap(angles[-1])  # the hand angle (§1.3); no handle noise here
            magnet = hand + stick.length * np.array([math.cos(theta), math.sin(theta)])
        at_rest = abs(magnet[0] - toy.rest_magnet_x) < toy.rest_magnet_tolerance  # §1.5, rule 1: the hand
        hand_rule = mode == BY_HAND or (at_rest and _within(hand, position, toy.hand_grasp_radius))
        magnet_rule = mode == FREE and _within(magnet, position, toy.magnet_capture_radius)
        if hand_rule:
            events |= {"switch"} if mode == BY_MAGNET else set()
            events |= {"tie"} if magnet_rule else set()
            mode, position = BY_HAND, hand.copy()
        elif mode == BY_MAGNET or magnet_rule:  # rule 2: the magnet
            events |= {"rest capture"} if mode == FREE and not held else set()
            mode, position = BY_MAGNET, magnet.copy()
        record.append([*hand, *magnet, *position])
        modes.append(mode)
        helds.append(held)
    record = np.array(record)
    samples = np.clip(record[list(sensory.sample_rows)].T, -sensory.clip, sensory.clip)  # (6, 3) by variable (§1.7.2)
    end = samples[4:, -1]  # the toy's last clipped sample (§1.7.4)
    displacement = end - context
    tolerance = sensory.moved_tolerance  # §1.7.5: y only
    tool_moved = abs(samples[3, -1] - samples[3, 0]) > tolerance
    touched = tool_moved and abs(samples[3, -1] - end[1]) < tolerance
    by_hand = abs(displacement[1]) > tolerance and not touched
    tool_path = touched or (tool_moved and not by_hand)
    effector = record[:, 2:4] if tool_path else record[:, 0:2]
    min_distance = float(np.sqrt(((effector - end) ** 2).sum(axis=1)).min())  # §1.7.6
    vector = np.concatenate([context, samples[:4].reshape(-1), [min_distance], displacement])
    return Movement(vector, record, np.array(modes), np.array(helds), tool_path, position, events)
