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
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING

import torch

from torchtool import spaces
from torchtool.config import Config, ModelingSchedule, SocialConfig, SocialSetting, Strategy
from torchtool.demonstrator import Demonstration, find
from torchtool.interest import point_competence
from torchtool.rng import Purpose, RandomStreams, int64_seed

if TYPE_CHECKING:  # the agent imports this module for the hint
    from torchtool.agent import AgentState

SETTINGS: tuple[SocialSetting, ...] = tuple(SocialSetting)
"""Settings in the order of their per-agent integer code."""
SCHEDULES: tuple[ModelingSchedule, ...] = tuple(ModelingSchedule)
"""Modeling schedules in the order of their per-agent integer code."""


@dataclass(frozen=True, eq=False)
class SocialSettings:
    """The phase-2 social setting of each of A agents: one :class:`SocialConfig` per agent, as tensors.

    Attributes:
        setting: (A,) int64 codes into :data:`SETTINGS`.
        hint_strength: (A,) float64 h of the hint in [0, 1] (0 for the agents not in the hint setting).
        schedule: (A,) int64 codes into :data:`SCHEDULES`.
        demonstrator_starts: (A,) int64 the random starts of the experimenter's search (positive; modeling only).
        demonstrator_seed: (A,) int64 the seed of those starts (modeling only).

    Raises:
        ValueError: for a field that is not an (A,) tensor of its dtype, an unknown setting or schedule code, a hint
            strength outside [0, 1] (NaN included) or positive outside the hint setting, or no demonstrator start.
    """

    setting: torch.Tensor
    hint_strength: torch.Tensor
    schedule: torch.Tensor
    demonstrator_starts: torch.Tensor
    demonstrator_seed: torch.Tensor

    def __post_init__(self) -> None:
        shape = None
        for item in fields(self):
            value = getattr(self, item.name)
            dtype = torch.float64 if item.name == "hint_strength" else torch.int64
            if not isinstance(value, torch.Tensor) or value.dim() != 1 or value.dtype != dtype:
                got = f"{tuple(value.shape)} {value.dtype}" if isinstance(value, torch.Tensor) else type(value).__name__
                raise ValueError(f"social.{item.name}: expected an (A,) {dtype} tensor, got {got}")
            if shape is not None and value.shape != shape:
                raise ValueError(
                    f"social.{item.name}: expected {shape[0]} agents, as social.setting, got {value.numel()}"
                )
            shape = value.shape
        for name, codes in (("setting", SETTINGS), ("schedule", SCHEDULES)):
            value = getattr(self, name)
            if bool(((value < 0) | (value >= len(codes))).any()):
                unknown = sorted(set(value.tolist()) - set(range(len(codes))))
                allowed = ", ".join(f"{i} ({c.value})" for i, c in enumerate(codes))
                raise ValueError(f"social.{name}: unknown codes {unknown}; allowed: {allowed}")
        h = self.hint_strength
        if not bool(((h >= 0.0) & (h <= 1.0)).all()):  # NaN fails both
            raise ValueError(f"social.hint_strength: expected probabilities in [0, 1], got {h.tolist()}")
        if bool(((h != 0.0) & (self.setting != SETTINGS.index(SocialSetting.HINT))).any()):
            raise ValueError("social.hint_strength: expected 0 for the agents not in the hint setting")
        if bool((self.demonstrator_starts < 1).any()):
            raise ValueError(
                f"social.demonstrator_starts: expected positive counts, got {self.demonstrator_starts.tolist()}"
            )

    def __eq__(self, other: object) -> bool:
        """Equal when every field holds the same values (the generated ``==`` of tensors fails beyond one agent)."""
        if not isinstance(other, SocialSettings):
            return NotImplemented
        return all(
            torch.equal(getattr(self, f.name), getattr(other, f.name).to(getattr(self, f.name).device))
            for f in fields(self)
        )

    __hash__ = None  # equal by value, and tensors are mutable

    @staticmethod
    def of(configs: Sequence[SocialConfig], device: torch.device | str = "cpu") -> SocialSettings:
        """One setting per agent, from one :class:`SocialConfig` each."""
        configs = list(configs)  # read twice below: a generator would be empty the second time
        for config in configs:
            if not isinstance(config, SocialConfig):
                raise ValueError(f"social: expected a SocialConfig per agent, got {type(config).__name__}")

        def per_agent(values: list, dtype: torch.dtype) -> torch.Tensor:
            return torch.tensor(values, dtype=dtype, device=device)

        return SocialSettings(
            setting=per_agent([SETTINGS.index(c.setting) for c in configs], torch.int64),
            hint_strength=per_agent(
                [c.hint_strength if c.setting is SocialSetting.HINT else 0.0 for c in configs], torch.float64
            ),
            schedule=per_agent([SCHEDULES.index(c.modeling_schedule) for c in configs], torch.int64),
            demonstrator_starts=per_agent([c.demonstrator_starts for c in configs], torch.int64),
            demonstrator_seed=per_agent([int64_seed(c.demonstrator_seed) for c in configs], torch.int64),
        )

    def copy(self) -> SocialSettings:
        """The same settings in tensors of their own."""
        return SocialSettings(**{f.name: getattr(self, f.name).clone() for f in fields(self)})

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

    def demonstrators(self, mask: torch.Tensor) -> list[tuple[int, int]]:
        """The distinct (demonstrator starts, seed) of the agents ``mask`` (A,) bool, sorted: one search each."""
        if not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool or tuple(mask.shape) != (self.num_agents,):
            got = f"{tuple(mask.shape)} {mask.dtype}" if isinstance(mask, torch.Tensor) else type(mask).__name__
            raise ValueError(f"mask: expected a ({self.num_agents},) torch.bool mask of the agents, got {got}")
        mask = mask.to(self.demonstrator_starts.device)
        starts, seeds = self.demonstrator_starts[mask].tolist(), self.demonstrator_seed[mask].tolist()
        return sorted(set(zip(starts, seeds, strict=True)))

    @property
    def hints(self) -> bool:
        """Whether any agent has a positive hint strength."""
        return bool((self.hint_strength > 0).any())


def find_demonstrations(social: SocialSettings, config: Config, dtype: torch.dtype) -> None:
    """Search now every demonstration that phase 2 will show these agents (cached by :func:`~demonstrator.find`).

    So a problem that no demonstration can solve stops a run before its phase 1, not after it.

    Raises:
        torchtool.demonstrator.DemonstrationError: naming the problem's position, the starts and the seed.
    """
    for index, problem in enumerate(config.protocol.problems):
        for starts, seed in social.demonstrators(social.demonstrates_before(index)):
            _demonstration(config, problem.position, dtype, starts, seed)


def _demonstration(
    config: Config, position: tuple[float, float], dtype: torch.dtype, starts: int, seed: int
) -> Demonstration:
    """The experimenter's demonstration at ``position`` (:func:`torchtool.demonstrator.find`, cached)."""
    return find(config.env, tuple(float(v) for v in position), dtype, starts, seed, config.agent.moved_tolerance)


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


def demonstrate_(
    state: AgentState,
    config: Config,
    position: tuple[float, float],
    mask: torch.Tensor,
    social: SocialSettings,
) -> torch.Tensor:
    """Show the masked agents the experimenter's retrieval of the toy at ``position``; returns what each saw.

    Each agent sees the demonstration of its own ``demonstrator_starts`` and ``demonstrator_seed`` (``social``): it
    depends only on those, the environment, the dtype and the position, never on the agent or its batch; one search
    is made (and cached, :func:`torchtool.demonstrator.find`) per distinct (starts, seed) among the masked agents.

    What changes, per masked agent (docs/model.md "Social scaffolding"): one demonstrated row (S_Hand, S_Stick, no
    motor command) at the end of the sample memory (model 2), and one sample of model 4's memory (context, point
    competence, that row's slot, and a good context, since the toy moved). Model 1, model 3, the interest models,
    the forward models and the toy's position are unchanged.

    Args:
        state: the agents.
        config: the configuration (its environment and tolerance; the demonstrator's settings come from ``social``).
        position: the toy position (x, y) of the problem.
        mask: (A,) bool the agents shown the demonstration.
        social: the agents' social settings.

    Returns:
        (A, 17) the sensory vector of the demonstration each masked agent saw (NaN for the others).

    Raises:
        torchtool.demonstrator.DemonstrationError: if an agent's search finds no demonstration.
    """
    device = state.context.device
    starts = social.demonstrator_starts.to(device)
    seeds = social.demonstrator_seed.to(device)
    sensory = torch.full((state.num_agents, spaces.SENSORY_DIM), float("nan"), dtype=state.dtype, device=device)
    for count, seed in social.demonstrators(mask):
        shown = _demonstration(config, position, state.dtype, count, seed)
        sensory[mask & (starts == count) & (seeds == seed)] = shown.sensory.to(device)
    slot = state.samples.demonstrate_(sensory, mask)
    outcome = spaces.toy(sensory)
    competence = point_competence(outcome, config.agent.toy_normaliser, config.agent.moved_tolerance)
    moved = spaces.path_flags(sensory, config.agent.moved_tolerance).toy_moved
    state.stick_toy.append_(outcome, competence, slot, moved, mask)
    return sensory
