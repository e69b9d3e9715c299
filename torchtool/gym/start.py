"""Where the toy is at a reset: drawn in the reset box as in phase 1, or placed at a phase-2 problem."""

from __future__ import annotations

import enum

import torch

from torchtool.config import PAPER_PROBLEMS, EnvConfig
from torchtool.env import reset_context
from torchtool.rng import RandomStreams


class Start(enum.Enum):
    """The toy's position at a reset (docs/model.md "Bootstrap, phase 1, phase 2")."""

    PHASE1 = "phase1"
    """Uniform in the reset box (``config.toy.reset_low``..``reset_high``), drawn from the environment's own stream
    as phase 1's resets are (:func:`torchtool.env.reset_context`)."""
    A = "A"
    """Problem A, (-0.1, 1.2): out of the hand's reach, within the stick's."""
    B = "B"
    """Problem B, (0.0, 1.25)."""
    C = "C"
    """Problem C, (0.1, 1.2)."""

    def positions(
        self, streams: RandomStreams, counter: torch.Tensor, config: EnvConfig, dtype: torch.dtype
    ) -> torch.Tensor:
        """The toy's positions (A, 2) at a reset; ``counter`` (A,) is each environment's reset index."""
        if self is Start.PHASE1:
            return reset_context(streams, counter, config, dtype)
        (position,) = [p.position for p in PAPER_PROBLEMS if p.name == self.value]
        return torch.tensor(position, dtype=dtype, device="cpu").expand(streams.num_agents, 2).clone()
