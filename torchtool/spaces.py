"""The named sensory spaces and the 17-D sensory vector's layout (model.md §1.8), the only place that knows columns.

The sensory vector s (A, 17) is laid out as

=======  ===============================================  ======================
s index  content                                          space
=======  ===============================================  ======================
0, 1     context: toy (x, y) before the movement          S_Block (and context)
2..4     hand x at the three sample times                 S_Hand
5..7     hand y at the three sample times                 S_Hand
8..10    magnet x at the three sample times               S_Stick
11..13   magnet y at the three sample times               S_Stick
14       min distance effector-to-final-toy (§1.7.6)      S_Block
15, 16   toy displacement (dx, dy) = final - initial      S_Block
=======  ===============================================  ======================

Every dimension is declared in [-1.5, 1.5]; the motor space is [-1, 1]^9 (model.md §1.8).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import torch

MOTOR_DIM = 9
"""Motor command size (model.md §1.1)."""
SENSORY_DIM = 17
"""Sensory vector size (model.md §1.8)."""
NUM_SAMPLES = 3
"""Trajectory samples per coordinate (model.md §1.7 step 1)."""

CONTEXT = slice(0, 2)
HAND = slice(2, 8)
HAND_X = slice(2, 5)
HAND_Y = slice(5, 8)
STICK = slice(8, 14)
MAGNET_X = slice(8, 11)
MAGNET_Y = slice(11, 14)
MIN_DISTANCE = 14
DISPLACEMENT = slice(15, 17)
TOY_COLUMNS = (0, 1, 14, 15, 16)
"""S_Block = (context x, context y, min distance, dx, dy) (model.md §1.8)."""

MOTOR_BOUND = 1.0
"""Motor dims are declared in [-1, 1] (model.md §1.8)."""
SENSORY_BOUND = 1.5
"""Every sensory dim is declared in [-1.5, 1.5] (model.md §1.8)."""


class Space(enum.Enum):
    """The goal spaces of Active Space Babbling (model.md §1.8, §2.6)."""

    HAND = 0
    """The paper's S_Hand."""
    STICK = 1
    """The paper's S_Stick."""
    TOY = 2
    """The paper's S_Block: where the toy goes."""

    @property
    def dim(self) -> int:
        """Dimension of the space: 6, 6 and 5."""
        return 5 if self is Space.TOY else 6

    @property
    def diameter(self) -> float:
        """Diagonal of the declared box [-1.5, 1.5]^dim: 3*sqrt(6) or 3*sqrt(5) (model.md §2.1, Eq. 2)."""
        return 2 * SENSORY_BOUND * math.sqrt(self.dim)


def hand(sensory: torch.Tensor) -> torch.Tensor:
    """S_Hand (..., 6): hand x then hand y at the three sample times."""
    return sensory[..., HAND]


def stick(sensory: torch.Tensor) -> torch.Tensor:
    """S_Stick (..., 6): magnet x then magnet y at the three sample times."""
    return sensory[..., STICK]


def toy(sensory: torch.Tensor) -> torch.Tensor:
    """S_Block (..., 5): context x, context y, min distance, dx, dy."""
    min_distance = sensory[..., MIN_DISTANCE : MIN_DISTANCE + 1]
    return torch.cat([sensory[..., CONTEXT], min_distance, sensory[..., DISPLACEMENT]], dim=-1)


def context(sensory: torch.Tensor) -> torch.Tensor:
    """The context (..., 2): the toy position before the movement."""
    return sensory[..., CONTEXT]


def displacement(sensory: torch.Tensor) -> torch.Tensor:
    """The toy displacement (..., 2)."""
    return sensory[..., DISPLACEMENT]


def assemble(
    context: torch.Tensor,
    hand_samples: torch.Tensor,
    magnet_samples: torch.Tensor,
    min_distance: torch.Tensor,
    displacement: torch.Tensor,
) -> torch.Tensor:
    """Build s (A, 17) from context (A, 2), hand and magnet samples (A, 6), min distance (A,) and dx, dy (A, 2)."""
    return torch.cat([context, hand_samples, magnet_samples, min_distance[:, None], displacement], dim=-1)


@dataclass(frozen=True)
class PathFlags:
    """The original agent's heuristic reading of a sensory vector (model.md §1.7 step 5, §2.10).

    All fields are (A,) bool. Only y coordinates are tested, and the magnet only at the first and last samples.
    """

    tool_moved: torch.Tensor
    """|magnet y(first sample) - magnet y(last sample)| > tolerance: the stick moved (the original's label
    ``tool_moved``)."""
    tool_touched_toy: torch.Tensor
    """tool_moved and |magnet y(last) - final toy y| < tolerance, the final toy y being c_y + dy: the stick touched
    the toy (the original's label ``tool_touched_obj``)."""
    toy_moved: torch.Tensor
    """|dy| > tolerance; also the phase-2 success criterion (model.md §3.3)."""
    moved_by_hand: torch.Tensor
    """toy_moved and not tool_touched_toy."""
    tool_path: torch.Tensor
    """tool_touched_toy or (tool_moved and not moved_by_hand): routes the sample to model 4 (model.md §2.10) and is the
    phase-2 "tool" outcome label (model.md §3.3)."""


def path_flags(sensory: torch.Tensor, tolerance: float = 1e-4, *, final_toy_y: torch.Tensor | None = None) -> PathFlags:
    """Compute :class:`PathFlags` from s (A, 17), as the original agent does (model.md §1.7.5, §2.10).

    The agent rebuilds the final toy y as c_y + dy (model.md §2.10); the environment passes its sampled value as
    ``final_toy_y`` (model.md §1.7.5). The two differ only by rounding.
    """
    magnet_y = sensory[..., MAGNET_Y]
    if final_toy_y is None:
        final_toy_y = sensory[..., CONTEXT][..., 1] + sensory[..., DISPLACEMENT][..., 1]
    tool_moved = (magnet_y[..., 0] - magnet_y[..., -1]).abs() > tolerance
    tool_touched = tool_moved & ((magnet_y[..., -1] - final_toy_y).abs() < tolerance)
    toy_moved = sensory[..., DISPLACEMENT][..., 1].abs() > tolerance
    moved_by_hand = toy_moved & ~tool_touched
    tool_path = tool_touched | (tool_moved & ~moved_by_hand)
    return PathFlags(tool_moved, tool_touched, toy_moved, moved_by_hand, tool_path)
