"""Social scaffolding in phase 2: Chen & Siegler's hint and modeling conditions (docs/model.md "Social scaffolding").

The paper models only the control condition and proposes the two others in its Discussion (§IV). Here a phase-2
social setting is a per-agent property, orthogonal to the condition, so one batch can mix settings:

* :func:`apply_hint` — the hint: a mixture of "take the tool" at weight h with the condition's rule. With one extra
  uniform draw u per attempt (purpose :attr:`~torchtool.rng.Purpose.SOCIAL_HINT`), the tool is taken when u < h,
  otherwise the rule decides as in the control setting. So P(hand) = (1 − h) · P_rule(hand) exactly, for greedy,
  matching and random rules alike; h = 0 is the control setting (the rule's draws are untouched) and h = 1 always
  takes the tool.
* :func:`demonstrate_` — the modeling demonstration: the experimenter's movement (:mod:`torchtool.demonstrator`) is
  shown to the agent, which stores its (S_Hand -> S_Stick) in model 2 (a row of the sample memory without a motor
  command, which model 1 never returns) and its (S_Stick -> S_Block, in the toy's context) in model 4.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import torch

from torchtool import spaces
from torchtool.config import Config, ModelingSchedule, SocialConfig, SocialSetting, Strategy
from torchtool.demonstrator import find
from torchtool.interest import point_competence
from torchtool.rng import Purpose, RandomStreams

if TYPE_CHECKING:  # the agent imports this module for the hint
    from torchtool.agent import AgentState

SETTINGS: tuple[SocialSetting, ...] = tuple(SocialSetting)
"""Settings in the order of their per-agent integer code."""
SCHEDULES: tuple[ModelingSchedule, ...] = tuple(ModelingSchedule)
"""Modeling schedules in the order of their per-agent integer code."""


@dataclass(frozen=True)
class SocialSettings:
    """The phase-2 social setting of each of A agents.

    Attributes:
        setting: (A,) int64 codes into :data:`SETTINGS`.
        hint_strength: (A,) float64 h of the hint (0 for the agents not in the hint setting).
        schedule: (A,) int64 codes into :data:`SCHEDULES`.
    """

    setting: torch.Tensor
    hint_strength: torch.Tensor
    schedule: torch.Tensor

    @staticmethod
    def of(configs: Sequence[SocialConfig], device: torch.device | str = "cpu") -> SocialSettings:
        """One setting per agent, from one :class:`SocialConfig` each."""
        for config in configs:
            if not isinstance(config, SocialConfig):
                raise ValueError(f"social: expected a SocialConfig per agent, got {type(config).__name__}")
        hint = [c.hint_strength if c.setting is SocialSetting.HINT else 0.0 for c in configs]
        return SocialSettings(
            setting=torch.tensor([SETTINGS.index(c.setting) for c in configs], dtype=torch.int64, device=device),
            hint_strength=torch.tensor(hint, dtype=torch.float64, device=device),
            schedule=torch.tensor(
                [SCHEDULES.index(c.modeling_schedule) for c in configs], dtype=torch.int64, device=device
            ),
        )

    @staticmethod
    def uniform(config: SocialConfig, num_agents: int, device: torch.device | str = "cpu") -> SocialSettings:
        """Every agent in the same setting."""
        return SocialSettings.of([config] * num_agents, device)

    @property
    def num_agents(self) -> int:
        """A."""
        return int(self.setting.shape[0])

    def names(self) -> list[str]:
        """The setting name of each agent."""
        return [SETTINGS[int(code)].value for code in self.setting]

    def is_(self, setting: SocialSetting) -> torch.Tensor:
        """(A,) bool: the agents in ``setting``."""
        return self.setting == SETTINGS.index(setting)

    def demonstrates_before(self, problem: int) -> torch.Tensor:
        """(A,) bool: the agents shown a demonstration before problem ``problem`` (0-based)."""
        each = self.schedule == SCHEDULES.index(ModelingSchedule.EACH)
        return self.is_(SocialSetting.MODELING) & (each | (problem == 0))

    @property
    def hints(self) -> bool:
        """Whether any agent has a positive hint strength."""
        return bool((self.hint_strength > 0).any())


def apply_hint(
    strategy: torch.Tensor,
    p_hand: torch.Tensor,
    strength: torch.Tensor,
    streams: RandomStreams,
    counter: torch.Tensor,
    on_toy: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The hint's mixture on the toy strategy: take the tool with probability h, else the rule's choice.

    Args:
        strategy: (A,) int64 the rule's choice (hand = 0, tool = 1).
        p_hand: (A,) float64 the rule's probability of the hand.
        strength: (A,) float64 h in [0, 1].
        streams: the agents' streams.
        counter: (A,) int64 the attempt's draw counter (the hint's draw has purpose ``SOCIAL_HINT``).
        on_toy: (A,) bool the agents choosing a toy strategy (the others are returned unchanged).

    Returns:
        ``(strategy, p_hand)`` under the mixture: P(hand) = (1 - h) P_rule(hand).
    """
    draw = streams.uniform(counter, Purpose.SOCIAL_HINT, 1)[:, 0]
    take_tool = on_toy & (draw < strength)
    strategy = torch.where(take_tool, int(Strategy.TOOL), strategy)
    p_hand = torch.where(on_toy, (1.0 - strength) * p_hand, p_hand)
    return strategy, p_hand


def demonstrate_(state: AgentState, config: Config, position: tuple[float, float], mask: torch.Tensor) -> torch.Tensor:
    """Show the masked agents the experimenter's retrieval of the toy at ``position``; returns its sensory (17,).

    What changes, per masked agent (docs/model.md "Social scaffolding"): one demonstrated row (S_Hand, S_Stick, no
    motor command) at the end of the sample memory (model 2), and one sample of model 4's memory (context, point
    competence, that row's slot, and a good context, since the toy moved). Model 1, model 3, the interest models,
    the forward models and the toy's position are unchanged.
    """
    social = config.protocol.social
    shown = find(
        config.env,
        tuple(float(v) for v in position),
        state.dtype,
        social.demonstrator_starts,
        social.demonstrator_seed,
        config.agent.moved_tolerance,
    )
    num = state.num_agents
    sensory = shown.sensory.to(device=state.context.device).expand(num, spaces.SENSORY_DIM)
    slot = state.samples.demonstrate_(sensory, mask)
    outcome = spaces.toy(sensory)
    competence = point_competence(outcome, config.agent.toy_normaliser, config.agent.moved_tolerance)
    moved = spaces.path_flags(sensory, config.agent.moved_tolerance).toy_moved
    state.stick_toy.append_(outcome, competence, slot, moved, mask)
    return shown.sensory
