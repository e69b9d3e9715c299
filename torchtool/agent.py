"""The agent: its state and one iteration of the loop, for A agents in lockstep (model.md §2.12).

:func:`step` reads top to bottom in the order the data flows::

    interest -> choose goal space -> goal -> choose strategy (hand / tool) -> inverse chain -> motor (A, 9)
    -> playground rollout -> sensory outcome (A, 17) -> credit outcome to a model -> update interest

Every random number of an iteration comes from the agent's own counter-based stream (:class:`Draws`), so an agent's
history depends only on its seed, its condition and the configuration, never on the other agents of its batch.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass

import torch

from torchtool import spaces
from torchtool.choice import choose_space, choose_strategy, uses_forward_models
from torchtool.config import (
    AgentConfig,
    Config,
    ForwardModelConfig,
    InterestSource,
    Model,
    NoisePlacement,
    ProgressUpdate,
    Routing,
    Strategy,
)
from torchtool.env import rollout
from torchtool.interest import ContextInterest, GoalInterest, point_competence, space_interest
from torchtool.memory import ContextMemory, SampleMemory
from torchtool.models.forward_mlp import (
    ForwardModel,
    ForwardModels,
    Head,
    Observation,
    head_inputs,
    head_outputs,
    local_interest,
    observe_,
    smooth_,
)
from torchtool.models.neighbours import context_measures
from torchtool.models.nn_inverse import contextual_inverse, motor_inverse, stick_inverse
from torchtool.rng import Purpose, RandomStreams
from torchtool.social import apply_hint
from torchtool.spaces import Space

NO_MODEL = -1
"""Routing label of a movement that goes to model 3 without moving the block (model.md §2.5 "none")."""


class Tie(enum.IntEnum):
    """The tie-break draw of each nearest-neighbour query of an iteration (see :mod:`torchtool.models.neighbours`)."""

    MOTOR = 0
    STICK = 1
    HAND_TOY_GOOD = 2
    TOOL_TOY_GOOD = 3
    HAND_TOY_INTEREST = 4
    TOOL_TOY_INTEREST = 5
    INVERSE_CAP = 6
    INVERSE_PICK = 7
    IM_NEAREST = 8
    IM_IDENTICAL = 9


_UNIFORM_LAYOUT = (
    ("space", 3),
    ("goal", 6),
    ("strategy", 3),
    ("random_motor", 9),
    ("random_hand", 6),
    ("random_trajectory", 6),
    ("ties", len(Tie)),
)
_NORMAL_LAYOUT = (("motor_noise", 9), ("trajectory_noise", 6))


@dataclass(frozen=True)
class Draws:
    """Every random number one agent may use in one iteration, (A, k) float64 each.

    ``space`` and ``strategy`` are (epsilon test, uniform pick, proportional pick) triples (model.md §2.6, §2.8);
    ``goal`` a uniform S_Hand / S_Stick goal; ``random_*`` the uniform fallbacks of the inverse models; the
    ``*_noise`` standard normals for exploration; ``ties`` one tie-break draw per :class:`Tie`.
    """

    space: torch.Tensor
    goal: torch.Tensor
    strategy: torch.Tensor
    random_motor: torch.Tensor
    random_hand: torch.Tensor
    random_trajectory: torch.Tensor
    ties: torch.Tensor
    motor_noise: torch.Tensor
    trajectory_noise: torch.Tensor

    @staticmethod
    def at(streams: RandomStreams, counter: torch.Tensor) -> Draws:
        """The draws of each agent at its counter (A,)."""
        parts = {}
        for purpose, layout, draw in (
            (Purpose.STEP_UNIFORM, _UNIFORM_LAYOUT, streams.uniform),
            (Purpose.STEP_NORMAL, _NORMAL_LAYOUT, streams.normal),
        ):
            values = draw(counter, purpose, sum(n for _, n in layout))
            start = 0
            for name, num in layout:
                parts[name] = values[:, start : start + num]
                start += num
        return Draws(**parts)

    def tie(self, which: Tie) -> torch.Tensor:
        """The (A,) draw of one query."""
        return self.ties[:, int(which)]


def is_buffer(part: object, name: str) -> bool:
    """Whether field ``name`` of a state part is an append-only buffer rather than small state.

    Buffers are rolled back by truncation and trimmed to their filled head in checkpoints; small state is copied by
    a snapshot.
    """
    if isinstance(part, ForwardModel):
        return name in ForwardModel.APPEND_ONLY
    value = getattr(part, name)
    return value.dim() >= 2 and name != "last_outcome"


def _box(uniform: torch.Tensor, bound: float, dtype: torch.dtype) -> torch.Tensor:
    """Uniform draws in [0, 1) mapped to [-bound, bound)."""
    return (bound * (2.0 * uniform - 1.0)).to(dtype)


@dataclass
class Snapshot:
    """The small part of an :class:`AgentState`: fill counts, flags, progress.

    The buffers are append-only, so this is enough to roll them back to an earlier iteration with
    :meth:`AgentState.restore_`.
    """

    tensors: dict[str, torch.Tensor]


@dataclass
class AgentState:
    """A agents: memories, interest models, the block's position, conditions and seeds.

    Attributes:
        samples: every movement (models 1 and 2).
        hand_toy: model 3's memory (the hand strategy).
        tool_toy: model 4's memory (the tool strategy).
        hand_interest: model 1's interest model (S_Hand goals).
        stick_interest: model 2's interest model (S_Stick goals).
        hand_toy_interest: model 3's interest model.
        tool_toy_interest: model 4's interest model.
        context: (A, 2) the block's current position.
        condition: (A,) int64 codes into :data:`torchtool.choice.CONDITIONS`.
        seeds: (A,) int64 the agents' seeds.
        forward: the optional forward models (None when off; model.md §9).
    """

    samples: SampleMemory
    hand_toy: ContextMemory
    tool_toy: ContextMemory
    hand_interest: GoalInterest
    stick_interest: GoalInterest
    hand_toy_interest: ContextInterest
    tool_toy_interest: ContextInterest
    context: torch.Tensor
    condition: torch.Tensor
    seeds: torch.Tensor
    forward: ForwardModels | None = None

    @staticmethod
    def empty(
        condition: torch.Tensor,
        seeds: torch.Tensor,
        capacity: int,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
        forward: ForwardModelConfig | None = None,
    ) -> AgentState:
        """Fresh agents with empty memories for ``capacity`` movements; the block at the origin.

        With ``forward`` enabled, fresh forward models too (initial weights from the agents' seeds).
        """
        num = int(condition.shape[0])
        seeds = seeds.to(device=device, dtype=torch.int64)
        models = None
        if forward is not None and forward.enabled:
            models = ForwardModels.empty(RandomStreams(seeds), capacity, forward, dtype, device)
        return AgentState(
            samples=SampleMemory.empty(num, capacity, dtype, device),
            hand_toy=ContextMemory.empty(num, capacity, dtype, device),
            tool_toy=ContextMemory.empty(num, capacity, dtype, device),
            hand_interest=GoalInterest.empty(num, capacity, dtype, device),
            stick_interest=GoalInterest.empty(num, capacity, dtype, device),
            hand_toy_interest=ContextInterest.empty(num, capacity, dtype, device),
            tool_toy_interest=ContextInterest.empty(num, capacity, dtype, device),
            context=torch.zeros(num, 2, dtype=dtype, device=device),
            condition=condition.to(device=device, dtype=torch.int64),
            seeds=seeds,
            forward=models,
        )

    @property
    def num_agents(self) -> int:
        """A."""
        return int(self.condition.shape[0])

    @property
    def dtype(self) -> torch.dtype:
        """The floating dtype of the memories."""
        return self.context.dtype

    @property
    def streams(self) -> RandomStreams:
        """The agents' random streams."""
        return RandomStreams(self.seeds)

    def space_interest(self) -> torch.Tensor:
        """(A, 3) I_Hand = I(model 1), I_Stick = I(model 2), I_Block = I(model 3) + I(model 4) (model.md §2.6)."""
        return space_interest(self.model_interest())

    def model_interest(self) -> torch.Tensor:
        """(A, 4) the interest of models 1 to 4."""
        return torch.stack([im.interest for im in self._interests()], dim=1)

    def _interests(self) -> tuple[GoalInterest | ContextInterest, ...]:
        return (self.hand_interest, self.stick_interest, self.hand_toy_interest, self.tool_toy_interest)

    def parts(self) -> dict[str, SampleMemory | ContextMemory | GoalInterest | ContextInterest | ForwardModel]:
        """The memories, interest models and forward models (if on), each a dataclass of tensors.

        Keyed by dotted attribute path, in declaration order.
        """
        parts = {
            "samples": self.samples,
            "hand_toy": self.hand_toy,
            "tool_toy": self.tool_toy,
            "hand_interest": self.hand_interest,
            "stick_interest": self.stick_interest,
            "hand_toy_interest": self.hand_toy_interest,
            "tool_toy_interest": self.tool_toy_interest,
        }
        if self.forward is not None:
            parts.update({f"forward.{name}": model for name, model in self.forward.by_name().items()})
        return parts

    def _small_tensors(self) -> dict[str, torch.Tensor]:
        small = {}
        for owner, part in self.parts().items():
            for item in dataclasses.fields(part):
                if not is_buffer(part, item.name):
                    small[f"{owner}.{item.name}"] = getattr(part, item.name)
        small["context"] = self.context
        return small

    def resolve(self, path: str) -> object:
        """The object at a dotted attribute path of :meth:`parts` or :meth:`snapshot` ("" is the state itself)."""
        target = self
        for name in filter(None, path.split(".")):
            target = getattr(target, name)
        return target

    def select(self, index: slice) -> AgentState:
        """A view of the agents ``index`` (a slice): every tensor is a view of this state's."""
        view = dataclasses.replace(
            self, context=self.context[index], condition=self.condition[index], seeds=self.seeds[index]
        )
        for name, part in self.parts().items():
            if not name.startswith("forward."):
                fields = {f.name: getattr(part, f.name)[index] for f in dataclasses.fields(part)}
                setattr(view, name, type(part)(**fields))
        if self.forward is not None:
            view.forward = self.forward.select(index)
        return view

    def snapshot(self) -> Snapshot:
        """Copy the small state; buffers are append-only, so this plus the counts is the whole state."""
        return Snapshot({name: value.clone() for name, value in self._small_tensors().items()})

    def restore_(self, snapshot: Snapshot) -> None:
        """Roll back to a :meth:`snapshot` taken earlier on this state, in place (later items are forgotten)."""
        saved = snapshot.tensors
        self.samples.truncate_(saved["samples.count"])
        self.hand_toy.truncate_(saved["hand_toy.count"], saved["hand_toy.good_count"])
        self.tool_toy.truncate_(saved["tool_toy.count"], saved["tool_toy.good_count"])
        parts = self.parts()
        for name in ("hand_interest", "stick_interest", "hand_toy_interest", "tool_toy_interest"):
            parts[name].truncate_(saved[f"{name}.count"])
        if self.forward is not None:
            for name, model in self.forward.by_name().items():
                model.truncate_(saved[f"forward.{name}.count"])
        for name, value in self._small_tensors().items():
            value.copy_(saved[name])

    def clear_(self) -> None:
        """Forget everything, in place: empty memories, fresh interest models (model.md §3.3, REPLAY_LOG)."""
        forward = self.forward.config if self.forward is not None else None
        fresh = AgentState.empty(self.condition, self.seeds, 1, self.dtype, self.context.device, forward)
        zeros = torch.zeros_like(self.samples.count)
        self.samples.truncate_(zeros)
        self.hand_toy.truncate_(zeros, zeros)
        self.tool_toy.truncate_(zeros, zeros)
        for im in self._interests():
            im.truncate_(zeros)
        if self.forward is not None:
            for model in self.forward.by_name().values():
                model.truncate_(zeros)
        for name, value in self._small_tensors().items():
            value.copy_(fresh._small_tensors()[name])


@dataclass(frozen=True)
class StepRecord:
    """What happened in one iteration, per agent.

    Attributes:
        space: (A,) int64 the goal space (:class:`~torchtool.spaces.Space` value).
        controller: (A,) int64 the model that infers from the goal (:class:`~torchtool.config.Model` value).
        goal: (A, 6) the goal; for S_Block (c_x, c_y, 0, -c_x, -c_y, NaN).
        motor: (A, 9) the executed motor command.
        sensory: (A, 17) the sensory outcome.
        label: (A,) int64 the routing label: model 4, model 3 (the block moved) or :data:`NO_MODEL` (model.md §2.5).
        tool_outcome: (A,) bool the original's outcome label "tool" (tool_path; model.md §3.3).
        stick_grasped: (A,) bool the stick was grasped.
        block_moved: (A,) bool |dy| > tolerance: a phase-2 success (model.md §3.3).
        space_interest: (A, 3) the space interests after the update.
        model_interest: (A, 4) the model interests after the update.
        measure: (A, 2) the measures of models 3 and 4 that the strategy choice used (NaN if not S_Block or RANDOM).
        p_hand: (A,) float64 the probability that the rule chose the hand (NaN if not S_Block).
        context_was_new: (A,) bool the chosen contextual model saw a new context (False if not S_Block).
        forward_interest: (A, 4) the forward models' interests after the update ((A, 0) when they are off).
        forward_error: (A, 4) their prequential errors of this movement (NaN where not received; (A, 0) when off).
        forward_progress: (A, 4) their per-sample progress P_t (NaN where not received; (A, 0) when off).
    """

    space: torch.Tensor
    controller: torch.Tensor
    goal: torch.Tensor
    motor: torch.Tensor
    sensory: torch.Tensor
    label: torch.Tensor
    tool_outcome: torch.Tensor
    stick_grasped: torch.Tensor
    block_moved: torch.Tensor
    space_interest: torch.Tensor
    model_interest: torch.Tensor
    measure: torch.Tensor
    p_hand: torch.Tensor
    context_was_new: torch.Tensor
    forward_interest: torch.Tensor
    forward_error: torch.Tensor
    forward_progress: torch.Tensor


def learn_sensorimotor_(
    state: AgentState,
    motor: torch.Tensor,
    sensory: torch.Tensor,
    stick_grasped: torch.Tensor,
    active: torch.Tensor,
    config: Config,
    counter: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, dict[Head, Observation]]:
    """Store a movement in the sensorimotor models, routed by outcome (model.md §2.10), and train the forward models.

    Models 1 and 2 always get it; model 4 if the routing rule says the tool was used, else model 3. The forward
    models (if on) measure their prequential error and train first, while the memories still hold only the earlier
    movements (their nn-delta search looks at those); they draw at ``counter`` (A,), required when they are on.

    Returns:
        ``(slot, label, observations)``: (A,) the movement's sample-memory slot, (A,) int64 the routing label, and
        what the movement did to each forward model (empty when they are off).
    """
    agent = config.agent
    flags = spaces.path_flags(sensory, agent.moved_tolerance)
    by_tool = flags.tool_path if agent.routing is Routing.TOOL_PATH else stick_grasped
    observations = {}
    if state.forward is not None:
        if counter is None:
            raise ValueError("counter: the forward models need the movement's draw counter")
        observations = _learn_forward_(state, motor, sensory, active & ~by_tool, active & by_tool, counter, config)
    slot = state.samples.append_(motor, sensory, active)
    outcome = spaces.block(sensory)  # (A, 5)
    competence = point_competence(outcome, agent.block_normaliser, agent.moved_tolerance)
    state.hand_toy.append_(outcome, competence, slot, flags.block_moved, active & ~by_tool)
    state.tool_toy.append_(outcome, competence, slot, flags.block_moved, active & by_tool)
    label = torch.where(by_tool, int(Model.STICK_TO_TOY), torch.where(flags.block_moved, int(Model.HAND_TO_TOY), -1))
    return slot, label, observations


def _learn_forward_(
    state: AgentState,
    motor: torch.Tensor,
    sensory: torch.Tensor,
    to_hand_toy: torch.Tensor,
    to_tool_toy: torch.Tensor,
    counter: torch.Tensor,
    config: Config,
) -> dict[Head, Observation]:
    """Each forward model measures and learns the movement if it receives it (model.md §9)."""
    forward = state.forward
    per_model = ForwardModels.draws_per_model(forward.config)
    draws = state.streams.uniform(counter, Purpose.FORWARD_MODEL, per_model * len(Head))
    received = {
        Head.MOTOR_TO_HAND: to_hand_toy | to_tool_toy,
        Head.HAND_TO_STICK: to_hand_toy | to_tool_toy,
        Head.HAND_TO_TOY: to_hand_toy,
        Head.STICK_TO_TOY: to_tool_toy,
    }
    stored = {  # the inputs received before this movement, searched by nn-delta
        Head.MOTOR_TO_HAND: (state.samples.motor, state.samples.count),
        Head.HAND_TO_STICK: (state.samples.hand, state.samples.count),
        Head.HAND_TO_TOY: (forward.hand_toy.inputs, forward.hand_toy.count),
        Head.STICK_TO_TOY: (forward.tool_toy.inputs, forward.tool_toy.count),
    }
    observations = {}
    for head, model in forward.by_head().items():
        observations[head] = observe_(
            model,
            head,
            head_inputs(head, motor, sensory),
            head_outputs(head, sensory),
            received[head],
            *stored[head],
            draws[:, int(head) * per_model : (int(head) + 1) * per_model],
            forward.config,
            config.agent.tie_rule,
        )
        if forward.config.update is ProgressUpdate.EVERY_SAMPLE:
            smooth_(model, observations[head].step_progress, received[head], forward.config)
    return observations


def step(
    state: AgentState,
    config: Config,
    counter: torch.Tensor,
    *,
    forced_space: Space | None = None,
    active: torch.Tensor | None = None,
    hint: torch.Tensor | None = None,
) -> StepRecord:
    """One iteration for every agent (model.md §2.12 steps 2–7; the caller does the resets of step 1).

    Args:
        state: the agents, updated in place.
        config: the configuration.
        counter: (A,) int64 each agent's draw counter for this iteration.
        forced_space: explore this space instead of choosing one (phase 2 forces S_Block; model.md §3.3).
        active: (A,) bool the agents that act; the others are left unchanged. Default: all.
        hint: (A,) float64 the hint strength h of each agent (phase 2's hint setting,
            :func:`torchtool.social.apply_hint`): the toy strategy is the tool with probability h, else the
            condition's rule. None: no hint (control).

    Returns:
        The :class:`StepRecord`.
    """
    agent = config.agent
    num, dtype, device = state.num_agents, state.dtype, state.context.device
    active = torch.ones(num, dtype=torch.bool, device=device) if active is None else active
    draws = Draws.at(state.streams, counter)
    context = state.context

    # 1. Choose a goal space (Active Space Babbling, model.md §2.6).
    if forced_space is None:
        space = choose_space(_driving_space_interest(state, agent), agent.space_epsilon, draws.space)
    else:
        space = torch.full((num,), forced_space.value, dtype=torch.int64, device=device)
    on_hand, on_stick, on_toy = (space == s.value for s in (Space.HAND, Space.STICK, Space.BLOCK))

    # 2. The goal (model.md §2.7): uniform in the box for S_Hand / S_Stick; "bring the block at c to the origin".
    random_goal = _box(draws.goal, spaces.SENSORY_BOUND, dtype)  # (A, 6)
    toy_goal = torch.cat([context, torch.zeros_like(context[:, :1]), -context], dim=1)  # (A, 5)

    # 3. For the toy, choose the strategy by the agent's condition (model.md §2.8).
    strategy = torch.zeros(num, dtype=torch.int64, device=device)
    p_hand = torch.full((num,), float("nan"), dtype=torch.float64, device=device)
    measure = torch.full((num, 2), float("nan"), dtype=torch.float64, device=device)
    toy_rows = torch.nonzero(on_toy & active).flatten()
    if toy_rows.numel():
        hand_measures = context_measures(
            state.hand_toy, context, toy_rows, agent, draws.tie(Tie.HAND_TOY_GOOD), draws.tie(Tie.HAND_TOY_INTEREST)
        )
        tool_measures = context_measures(
            state.tool_toy, context, toy_rows, agent, draws.tie(Tie.TOOL_TOY_GOOD), draws.tie(Tie.TOOL_TOY_INTEREST)
        )
        competence = torch.stack([hand_measures.competence, tool_measures.competence], dim=1)
        interest = torch.stack([hand_measures.interest, tool_measures.interest], dim=1)
        forward_interest = torch.full_like(interest, float("nan"), dtype=torch.float64)
        forward_rows = toy_rows[uses_forward_models(state.condition[toy_rows])]
        if forward_rows.numel():  # GFI, MFI: the local prediction progress of models 3 and 4
            forward_interest = torch.stack(
                [
                    local_interest(m, context, forward_rows, agent.forward)
                    for m in (state.forward.hand_toy, state.forward.tool_toy)
                ],
                dim=1,
            )
        chosen, chosen_p, chosen_measure = choose_strategy(
            state.condition, competence, interest, forward_interest, agent.strategy_epsilon, draws.strategy
        )
        if hint is not None:  # the hint setting: a mixture of "take the tool" with the rule (docs/model.md)
            chosen, chosen_p = apply_hint(chosen, chosen_p, hint, state.streams, counter, on_toy & active)
        strategy = torch.where(on_toy, chosen, strategy)
        p_hand = torch.where(on_toy, chosen_p, p_hand)
        measure = torch.where(on_toy[:, None], chosen_measure, measure)
    by_hand_toy = on_toy & (strategy == Strategy.HAND)
    by_tool_toy = on_toy & (strategy == Strategy.TOOL)
    controller = torch.where(on_toy, int(Model.HAND_TO_TOY) + strategy, space)

    # 4. The inference chain down to a motor command, and where the exploration noise enters (model.md §2.9).
    random_trajectory = _box(draws.random_trajectory, spaces.SENSORY_BOUND, dtype)
    toy_trajectory = random_trajectory
    chain_new = torch.zeros(num, dtype=torch.bool, device=device)
    for uses, memory, trajectories, measures in (
        (by_hand_toy & active, state.hand_toy, state.samples.hand, hand_measures if toy_rows.numel() else None),
        (by_tool_toy & active, state.tool_toy, state.samples.stick, tool_measures if toy_rows.numel() else None),
    ):
        rows = torch.nonzero(uses).flatten()
        if rows.numel() == 0:
            continue
        trajectory, was_new = contextual_inverse(
            memory,
            context,
            measures.good_slot,
            rows,
            trajectories,
            random_trajectory,
            agent,
            draws.tie(Tie.INVERSE_CAP),
            draws.tie(Tie.INVERSE_PICK),
        )
        toy_trajectory = torch.where(uses[:, None], trajectory, toy_trajectory)
        memory.context_was_new = torch.where(uses, was_new, memory.context_was_new)
        chain_new |= uses & was_new
    if agent.noise_placement is NoisePlacement.MOTOR_IF_KNOWN:
        explore = ~chain_new
    else:  # the contextual model explores around its output
        noisy = toy_trajectory + agent.exploration_noise * draws.trajectory_noise.to(dtype)
        toy_trajectory = noisy.clamp(-spaces.SENSORY_BOUND, spaces.SENSORY_BOUND)
        explore = ~on_toy if agent.noise_placement is NoisePlacement.CONTEXTUAL_OUTPUT else torch.ones_like(on_toy)
    hand_goal = torch.where(on_hand[:, None], random_goal, toy_trajectory)
    stick_rows = torch.nonzero((on_stick | by_tool_toy) & active).flatten()
    if stick_rows.numel():
        stick_goal = torch.where(on_stick[:, None], random_goal, toy_trajectory)
        hand_from_stick = stick_inverse(
            state.samples,
            stick_goal,
            stick_rows,
            _box(draws.random_hand, spaces.SENSORY_BOUND, dtype),
            agent,
            draws.tie(Tie.STICK),
        )
        hand_goal = torch.where((on_stick | by_tool_toy)[:, None], hand_from_stick, hand_goal)
    motor = motor_inverse(
        state.samples,
        hand_goal,
        torch.nonzero(active).flatten(),
        explore,
        draws.motor_noise.to(dtype),
        _box(draws.random_motor, spaces.MOTOR_BOUND, dtype),
        agent,
        draws.tie(Tie.MOTOR),
    )

    # 5. Execute (model.md §1).
    outcome = rollout(motor, context, config.env)
    sensory = outcome.sensory

    # 6. Credit the outcome to the sensorimotor models, then the controller's interest model (model.md §2.10, §2.5).
    slot, label, observations = learn_sensorimotor_(
        state, motor, sensory, outcome.stick_grasped, active, config, counter
    )
    gate = active & ((controller <= int(Model.HAND_TO_STICK)) | (label == controller) | (label == NO_MODEL))
    if bool((gate & on_hand).any()):
        state.hand_interest.update_(
            random_goal,
            spaces.hand(sensory),
            slot,
            state.samples.hand,
            gate & on_hand,
            agent,
            draws.tie(Tie.IM_NEAREST),
        )
    if bool((gate & on_stick).any()):
        state.stick_interest.update_(
            random_goal,
            spaces.stick(sensory),
            slot,
            state.samples.stick,
            gate & on_stick,
            agent,
            draws.tie(Tie.IM_NEAREST),
        )
    for uses, im in ((by_hand_toy, state.hand_toy_interest), (by_tool_toy, state.tool_toy_interest)):
        if bool((gate & uses).any()):
            im.update_(
                spaces.block(sensory), gate & uses, agent, draws.tie(Tie.IM_NEAREST), draws.tie(Tie.IM_IDENTICAL)
            )

    if state.forward is not None and agent.forward.update is ProgressUpdate.CONTROLLER:
        for head, model in state.forward.by_head().items():  # the same gating as the interest models (model.md §2.5)
            chosen_model = gate & (controller == int(head)) & observations[head].received
            smooth_(model, observations[head].step_progress, chosen_model, agent.forward)

    # 7. The block stays where the movement left it; the arm and the stick return to rest (model.md §1.7 step 7).
    state.context = torch.where(active[:, None], outcome.final_block.to(dtype), context)

    goal = torch.where(
        on_toy[:, None], torch.cat([toy_goal, torch.full_like(context[:, :1], float("nan"))], 1), random_goal
    )
    flags = spaces.path_flags(sensory, agent.moved_tolerance)
    return StepRecord(
        space=space,
        controller=controller,
        goal=goal,
        motor=motor,
        sensory=sensory,
        label=label,
        tool_outcome=flags.tool_path,
        stick_grasped=outcome.stick_grasped,
        block_moved=flags.block_moved,
        space_interest=state.space_interest(),
        model_interest=state.model_interest(),
        measure=measure,
        p_hand=p_hand,
        context_was_new=on_toy & chain_new,
        forward_interest=_forward_interest(state),
        forward_error=_observed(observations, "error", state),
        forward_progress=_observed(observations, "step_progress", state),
    )


def _driving_space_interest(state: AgentState, agent: AgentConfig) -> torch.Tensor:
    """(A, 3) the interests that Active Space Babbling reads: the paper's, or the forward models' (model.md §2.6)."""
    if agent.forward.space_interest is InterestSource.FORWARD_MODEL:
        return state.forward.space_interest()
    return state.space_interest()


def _forward_interest(state: AgentState) -> torch.Tensor:
    """(A, 4) the forward models' interests, or (A, 0) when they are off."""
    if state.forward is None:
        return state.context.new_empty((state.num_agents, 0))
    return state.forward.interest()


def _observed(observations: dict[Head, Observation], name: str, state: AgentState) -> torch.Tensor:
    """(A, 4) one field of the forward models' observations (NaN where not received), or (A, 0) when off."""
    if not observations:
        return state.context.new_empty((state.num_agents, 0))
    return torch.stack([getattr(observations[head], name) for head in Head], dim=1)


def babble_(state: AgentState, config: Config, counter: torch.Tensor, active: torch.Tensor | None = None) -> None:
    """One bootstrap movement: a uniformly random command, sensorimotor models only (model.md §2.11)."""
    num = state.num_agents
    active = torch.ones(num, dtype=torch.bool, device=state.context.device) if active is None else active
    uniform = state.streams.uniform(counter, Purpose.BOOTSTRAP_MOTOR, spaces.MOTOR_DIM)
    motor = _box(uniform, spaces.MOTOR_BOUND, state.dtype)
    outcome = rollout(motor, state.context, config.env)
    learn_sensorimotor_(state, motor, outcome.sensory, outcome.stick_grasped, active, config, counter)
    state.context = torch.where(active[:, None], outcome.final_block.to(state.dtype), state.context)
