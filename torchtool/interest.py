"""Competence, learning progress and interest (paper Eq. 1–6; model.md §2.4–§2.5).

* :func:`point_competence` — the negative, normalised cost of a toy outcome (Eq. 1, model.md §2.4 comp_pt).
* :class:`GoalInterest` — the interest model of models 1 and 2: Eq. 3 progress against the nearest previous goal,
  smoothed by Eq. 4 and made absolute by Eq. 5.
* :class:`ContextInterest` — the interest model of models 3 and 4 (model.md §2.5), with the original's per-update
  absolute change from the minimum competence of the identical goals, or the paper's signed Eq. 3; smoothed by Eq. 4
  and made absolute by Eq. 5 in both.
The local measures of the method choice, competence_for_context and interest_pt (Eq. 6; model.md §2.4), are searches
in a contextual model's memory: :func:`torchtool.models.neighbours.context_measures`.
"""

from __future__ import annotations

import torch

from torchtool import state_part as role
from torchtool.config import AgentConfig, ContextualProgress
from torchtool.memory import allocate, append_
from torchtool.models import neighbours
from torchtool.models.neighbours import SENTINEL
from torchtool.state_part import StatePart, state_part


def point_competence(outcome: torch.Tensor, normaliser: float, tolerance: float) -> torch.Tensor:
    """Competence of S_Block outcomes (A, 5) = (c_x, c_y, d, dx, dy), ignoring the goal (model.md §2.4, §2.5).

    ``-(||c + dx dy|| + [|dy| <= tolerance] d) / normaliser``: the distance of the toy's final position to the
    origin, plus the effector's min distance when the toy did not move (Eq. 1; model.md §5 row 14).
    """
    final = outcome[:, 0:2] + outcome[:, 3:5]
    not_moved = outcome[:, 4].abs() <= tolerance
    cost = torch.linalg.vector_norm(final, dim=1) + torch.where(not_moved, outcome[:, 2], 0.0)
    return -cost / normaliser


def space_interest(model_interest: torch.Tensor) -> torch.Tensor:
    """Space interests (..., 3) from the four models' interests (..., 4) (model.md §2.6).

    I_Hand = I(model 1), I_Stick = I(model 2), I_Block = I(model 3) + I(model 4).
    """
    return torch.stack(
        [model_interest[..., 0], model_interest[..., 1], model_interest[..., 2] + model_interest[..., 3]], dim=-1
    )


def _check_shapes(owner: str, count: torch.Tensor, **tensors: tuple[torch.Tensor, tuple[int | None, ...]]) -> None:
    """Raise a ValueError naming the argument whose shape is not (A, *trailing).

    A is the model's agents; a None in ``trailing`` is any size.
    """
    num = count.shape[0]
    for name, (value, trailing) in tensors.items():
        expected = (num, *trailing)
        shape = tuple(value.shape)
        if len(shape) != len(expected) or any(e is not None and e != n for e, n in zip(expected, shape, strict=True)):
            shown = "(" + ", ".join("N" if e is None else str(e) for e in expected) + ("," * (len(expected) == 1)) + ")"
            raise ValueError(f"{owner}: {name} must be {shown} (A = {num} agents), got {shape}")
    mask = tensors["mask"][0]
    if mask.dtype != torch.bool:
        raise ValueError(f"{owner}: mask must be a bool tensor, got {mask.dtype}")


def _smooth_(progress: torch.Tensor, interest: torch.Tensor, step: torch.Tensor, mask: torch.Tensor, window: int):
    """Eq. 4–5 in place: P <- P + (p - P) / n and I = |P|, for the masked agents."""
    updated = progress + (step - progress) / window
    progress.copy_(torch.where(mask, updated, progress))
    interest.copy_(progress.abs())


@state_part
class GoalInterest(StatePart):
    """Interest model of model 1 or 2 (explauto MiscRandomInterest, mode "sg", progress "local"; model.md §2.5).

    Attributes:
        goals: (A, 6, N) the goals it was updated with.
        sample: (A, N) int64 the sample-memory slot of each goal's movement (whose S_Hand or S_Stick is the reached
            outcome).
        count: (A,) int64.
        progress: (A,) the running progress P (Eq. 4).
        interest: (A,) |P| (Eq. 5).
    """

    goals: torch.Tensor = role.buffer(count="count", fill=SENTINEL)
    sample: torch.Tensor = role.buffer(count="count", fill=-1)
    count: torch.Tensor = role.count()
    progress: torch.Tensor = role.small()
    interest: torch.Tensor = role.small()

    @staticmethod
    def empty(num_agents: int, capacity: int, dtype: torch.dtype, device: torch.device | str) -> GoalInterest:
        """A fresh interest model: no goal, zero progress."""
        return GoalInterest(
            goals=allocate(num_agents, 6, capacity, dtype, SENTINEL, device),
            sample=allocate(num_agents, None, capacity, torch.int64, -1, device),
            count=torch.zeros(num_agents, dtype=torch.int64, device=device),
            progress=torch.zeros(num_agents, dtype=dtype, device=device),
            interest=torch.zeros(num_agents, dtype=dtype, device=device),
        )

    def update_(
        self,
        goal: torch.Tensor,
        reached: torch.Tensor,
        sample: torch.Tensor,
        outcomes: torch.Tensor,
        mask: torch.Tensor,
        config: AgentConfig,
        draw: torch.Tensor,
    ) -> None:
        """Eq. 3–5 for the masked agents, then store the goal.

        Args:
            goal: (A, 6) the goal.
            reached: (A, 6) the outcome in this model's space.
            sample: (A,) int64 the movement's slot in the sample memory.
            outcomes: (A, 6, N) the sample memory's buffer of this space (S_Hand or S_Stick), for the outcome
                reached at the nearest previous goal.
            mask: (A,) bool, the agents to update.
            config: the agent configuration.
            draw: (A,) float64 tie-break draw for the nearest previous goal.
        """
        num = self.count.shape[0]
        six = (num, 6)
        if not (  # the quick test of every iteration; the message names what is wrong
            goal.shape == six
            and reached.shape == six
            and sample.shape == (num,)
            and mask.shape == (num,)
            and mask.dtype == torch.bool
            and outcomes.shape[:2] == six
            and outcomes.dim() == 3
        ):
            _check_shapes(
                "GoalInterest.update_",
                self.count,
                goal=(goal, (6,)),
                reached=(reached, (6,)),
                sample=(sample, ()),
                mask=(mask, ()),
                outcomes=(outcomes, (6, None)),
            )
        normaliser = config.im_hand_normaliser
        competence = -torch.linalg.vector_norm(goal - reached, dim=1) / normaliser
        rows = torch.nonzero(mask).flatten()
        nearest, _ = neighbours.nearest(self.goals, self.count, goal, rows, config.tie_rule, draw)
        previous_slot = neighbours.gather_rows(self.sample, nearest)
        previous_reached = neighbours.gather_rows(outcomes, previous_slot, rows, goal)  # the goal for the others
        # Eq. 3: D(g, r_j) - D(g, r), with r_j reached for the nearest previous goal g_j.
        step = competence + torch.linalg.vector_norm(goal - previous_reached, dim=1) / normaliser
        step = torch.where(self.count > 0, step, 0.0)
        _smooth_(self.progress, self.interest, step, mask, config.im_window)
        append_((self.goals, self.sample), (goal, sample), self.count, mask)


@state_part
class ContextInterest(StatePart):
    """Interest model of model 3 or 4 (explauto ContextRandomInterest; model.md §2.5).

    The goal is always (c, 0, -c) for the current context c, so only contexts are stored; the 5-D distance between
    two goals is sqrt(2) times the distance between their contexts.

    Attributes:
        goals: (A, 2, N) the goal contexts.
        competence: (A, N) the competence of each update (normalised by the S_Block diagonal).
        count: (A,) int64.
        progress: (A,) the running progress P (Eq. 4).
        interest: (A,) |P| (Eq. 5).
    """

    goals: torch.Tensor = role.buffer(count="count", fill=SENTINEL)
    competence: torch.Tensor = role.buffer(count="count", fill=0.0)
    count: torch.Tensor = role.count()
    progress: torch.Tensor = role.small()
    interest: torch.Tensor = role.small()

    @staticmethod
    def empty(num_agents: int, capacity: int, dtype: torch.dtype, device: torch.device | str) -> ContextInterest:
        """A fresh interest model: no goal, zero progress."""
        return ContextInterest(
            goals=allocate(num_agents, 2, capacity, dtype, SENTINEL, device),
            competence=allocate(num_agents, None, capacity, dtype, 0.0, device),
            count=torch.zeros(num_agents, dtype=torch.int64, device=device),
            progress=torch.zeros(num_agents, dtype=dtype, device=device),
            interest=torch.zeros(num_agents, dtype=dtype, device=device),
        )

    def update_(
        self,
        outcome: torch.Tensor,
        mask: torch.Tensor,
        config: AgentConfig,
        draw_nearest: torch.Tensor,
        draw_identical: torch.Tensor,
    ) -> None:
        """Progress and interest for the masked agents, then store the goal.

        Args:
            outcome: (A, 5) the S_Block outcome reached; its first two dims are the context, hence the goal.
            mask: (A,) bool, the agents to update.
            config: the agent configuration.
            draw_nearest: (A,) float64 tie-break draw for the nearest previous goal.
            draw_identical: (A,) float64 tie-break draw for the capped set of goals identical to it.
        """
        num = self.count.shape[0]
        if not (outcome.shape == (num, 5) and mask.shape == (num,) and mask.dtype == torch.bool):
            _check_shapes("ContextInterest.update_", self.count, outcome=(outcome, (5,)), mask=(mask, ()))
        context = outcome[:, 0:2]
        competence = point_competence(outcome, config.im_toy_normaliser, config.moved_tolerance)
        rows = torch.nonzero(mask & (self.count > 0)).flatten()
        nearest, _ = neighbours.nearest(self.goals, self.count, context, rows, config.tie_rule, draw_nearest, 2.0)
        if config.contextual_progress is ContextualProgress.SIGNED_EQ3:
            step = competence - neighbours.gather_rows(self.competence, nearest)  # Eq. 3
        else:
            # c_old: the minimum competence among the (<= cap) goals identical to the nearest goal (model.md §2.5).
            oldest_min = neighbours.identical_min(
                self.goals,
                self.competence,
                self.count,
                nearest,
                rows,
                config.im_identical_goal_radius,
                config.im_identical_goal_cap,
                config.tie_rule,
                draw_identical,
            )
            step = (competence - oldest_min).abs()
        step = torch.where(self.count > 0, step, 0.0)
        _smooth_(self.progress, self.interest, step, mask, config.im_window)
        append_((self.goals, self.competence), (context, competence), self.count, mask)
