"""Competence, learning progress and interest (paper Eq. 1–6; spec §2.4–§2.5).

* :func:`point_competence` — the negative, normalised cost of a toy outcome (Eq. 1, spec §2.4 comp_pt).
* :class:`GoalInterest` — the interest model of models 1 and 2: Eq. 3 progress against the nearest previous goal,
  smoothed by Eq. 4 and made absolute by Eq. 5.
* :class:`ContextInterest` — the interest model of models 3 and 4 (spec §2.5), with the original's per-update absolute
  progress or the paper's signed Eq. 3.
* :func:`competence_for_context` and :func:`interest_pt` — the local measures of the method choice (Eq. 6; spec §2.4),
  from a :class:`ContextQuery`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from torchtool.config import AgentConfig, ContextualProgress, TieRule
from torchtool.memory import ContextMemory, allocate, append_, filled, truncate_
from torchtool.models import neighbours
from torchtool.models.neighbours import SENTINEL


def point_competence(outcome: torch.Tensor, normaliser: float, tolerance: float) -> torch.Tensor:
    """Competence of S_Block outcomes (A, 5) = (c_x, c_y, d, dx, dy), ignoring the goal (spec §2.4, §2.5).

    ``-(||c + dx dy|| + [|dy| <= tolerance] d) / normaliser``: the distance of the block's final position to the
    origin, plus the effector's min distance when the block did not move (Eq. 1; spec §5 row 14).
    """
    final = outcome[:, 0:2] + outcome[:, 3:5]
    not_moved = outcome[:, 4].abs() <= tolerance
    cost = torch.linalg.vector_norm(final, dim=1) + torch.where(not_moved, outcome[:, 2], 0.0)
    return -cost / normaliser


def _smooth_(progress: torch.Tensor, interest: torch.Tensor, step: torch.Tensor, mask: torch.Tensor, window: int):
    """Eq. 4–5 in place: P <- P + (p - P) / n and I = |P|, for the masked agents."""
    updated = progress + (step - progress) / window
    progress.copy_(torch.where(mask, updated, progress))
    interest.copy_(progress.abs())


@dataclass
class GoalInterest:
    """Interest model of model 1 or 2 (explauto MiscRandomInterest, mode "sg", progress "local"; spec §2.5).

    Attributes:
        goals: (A, 6, N) the goals it was updated with.
        sample: (A, N) int64 the sample-memory slot of each goal's movement (whose S_Hand or S_Stick is the reached
            outcome).
        count: (A,) int64.
        progress: (A,) the running progress P (Eq. 4).
        interest: (A,) |P| (Eq. 5).
    """

    goals: torch.Tensor
    sample: torch.Tensor
    count: torch.Tensor
    progress: torch.Tensor
    interest: torch.Tensor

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
            goal: (A, 6) the goal. reached: (A, 6) the outcome in this model's space.
            sample: (A,) int64 the movement's slot in the sample memory.
            outcomes: (A, 6, N) the sample memory's buffer of this space (S_Hand or S_Stick), for the outcome
                reached at the nearest previous goal.
            mask: (A,) bool, the agents to update.
            config: the agent configuration.
            draw: (A,) float64 tie-break draw for the nearest previous goal.
        """
        normaliser = config.im_hand_normaliser
        competence = -torch.linalg.vector_norm(goal - reached, dim=1) / normaliser
        sq_dist = neighbours.squared_distances(filled(self.goals, self.count), goal)
        nearest, _ = neighbours.nearest(sq_dist, self.count, config.tie_rule, draw)
        previous_slot = self.sample.gather(1, nearest.clamp(min=0)[:, None])[:, 0]
        previous_reached = neighbours.gather_points(outcomes, previous_slot)
        # Eq. 3: D(g, r_j) - D(g, r), with r_j reached for the nearest previous goal g_j.
        step = competence + torch.linalg.vector_norm(goal - previous_reached, dim=1) / normaliser
        step = torch.where(self.count > 0, step, 0.0)
        _smooth_(self.progress, self.interest, step, mask, config.im_window)
        append_((self.goals, self.sample), (goal, sample), self.count, mask)

    def truncate_(self, new_count: torch.Tensor) -> None:
        """Forget the goals beyond ``new_count`` (progress and interest are restored by the caller)."""
        truncate_((self.goals, self.sample), (SENTINEL, -1), self.count, new_count)


@dataclass
class ContextInterest:
    """Interest model of model 3 or 4 (explauto ContextRandomInterest; spec §2.5).

    The goal is always (c, 0, -c) for the current context c, so only contexts are stored; the 5-D distance between
    two goals is sqrt(2) times the distance between their contexts.

    Attributes:
        goals: (A, 2, N) the goal contexts.
        competence: (A, N) the competence of each update (normalised by the S_Block diagonal).
        count: (A,) int64.
        progress: (A,) the running progress P (Eq. 4).
        interest: (A,) |P| (Eq. 5).
    """

    goals: torch.Tensor
    competence: torch.Tensor
    count: torch.Tensor
    progress: torch.Tensor
    interest: torch.Tensor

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
        context = outcome[:, 0:2]
        competence = point_competence(outcome, config.im_block_normaliser, config.moved_tolerance)
        goals = filled(self.goals, self.count)  # (A, 2, n)
        stored = filled(self.competence, self.count)  # (A, n)
        if goals.shape[-1] == 0:
            step = torch.zeros_like(competence)
        else:
            sq_dist = neighbours.squared_distances(goals, context, scale=2.0)  # 5-D goal distances
            nearest, _ = neighbours.nearest(sq_dist, self.count, config.tie_rule, draw_nearest)
            if config.contextual_progress is ContextualProgress.SIGNED_EQ3:
                step = competence - stored.gather(1, nearest.clamp(min=0)[:, None])[:, 0]  # Eq. 3
            else:
                # c_old: the minimum competence among the (<= cap) nearest goals within the radius of the nearest.
                around = neighbours.squared_distances(goals, neighbours.gather_points(goals, nearest), scale=2.0)
                identical = neighbours.within(
                    around,
                    config.im_identical_goal_radius,
                    strict=True,
                    cap=config.im_identical_goal_cap,
                    tie_rule=config.tie_rule,
                    draw=draw_identical,
                )
                step = (competence - torch.where(identical, stored, float("inf")).amin(dim=1)).abs()
        step = torch.where(self.count > 0, step, 0.0)
        _smooth_(self.progress, self.interest, step, mask, config.im_window)
        append_((self.goals, self.competence), (context, competence), self.count, mask)

    def truncate_(self, new_count: torch.Tensor) -> None:
        """Forget the goals beyond ``new_count`` (progress and interest are restored by the caller)."""
        truncate_((self.goals, self.competence), (SENTINEL, 0.0), self.count, new_count)


@dataclass(frozen=True)
class ContextQuery:
    """A contextual model's view of the current context c, shared by its measures and its inverse (spec §2.4).

    Attributes:
        sq_dist: (A, n) squared distances from c to the model's stored contexts (n = filled head).
        good_slot: (A,) int64 the good-context slot nearest to c (-1 if none).
        good_distance: (A,) its distance to c (+inf if none).
    """

    sq_dist: torch.Tensor
    good_slot: torch.Tensor
    good_distance: torch.Tensor


def query_context(memory: ContextMemory, context: torch.Tensor, tie_rule: TieRule, draw: torch.Tensor) -> ContextQuery:
    """Distances from each agent's context (A, 2) to its model's contexts, and the nearest good context."""
    sq_dist = neighbours.squared_distances(filled(memory.context, memory.count), context)
    good_sq = neighbours.squared_distances(filled(memory.good_context, memory.good_count), context)
    good_slot, good_sq_min = neighbours.nearest(good_sq, memory.good_count, tie_rule, draw)
    return ContextQuery(sq_dist, good_slot, good_sq_min.sqrt())


def competence_for_context(memory: ContextMemory, query: ContextQuery, config: AgentConfig) -> torch.Tensor:
    """The GC / MC measure (A,): how close c is to a context where the model moved the block (spec §2.4).

    -inf for an empty model; -distance to the nearest good context / normaliser if there is one; else -1.
    """
    value = torch.where(
        memory.good_count > 0,
        -query.good_distance / config.block_normaliser,
        torch.full_like(query.good_distance, config.competence_no_grasp),
    )
    return torch.where(memory.count > 0, value, float("-inf"))


def interest_pt(memory: ContextMemory, query: ContextQuery, config: AgentConfig, draw: torch.Tensor) -> torch.Tensor:
    """The GI / MI measure (A,), the paper's Eq. 6 local interest at context c (spec §2.4).

    With at least ``interest_min_samples`` stored samples strictly within ``interest_radius`` of c (at most
    ``interest_cap``, the nearest), sorted by time: |mean(second half) - mean(first half)| of their point
    competences, split at floor(n/2). Otherwise ("new" context): 1 / (distance to the nearest good context), with
    ``interest_new_value_at_zero`` at distance 0 and ``interest_empty_value`` without a good context. An empty model
    has ``interest_empty_value``.
    """
    same = neighbours.within(
        query.sq_dist,
        config.interest_radius,
        strict=True,
        cap=config.interest_cap,
        tie_rule=config.tie_rule,
        draw=draw,
    )  # (A, n), in time order
    num_same = same.sum(dim=1)
    half = num_same // 2
    rank = torch.cumsum(same, dim=1)  # 1-based rank among the selected, by time
    first = same & (rank <= half[:, None])
    second = same & (rank > half[:, None])
    competence = filled(memory.competence, memory.count)
    dtype = competence.dtype
    mean_first = torch.where(first, competence, 0.0).sum(dim=1) / half.clamp(min=1).to(dtype)
    mean_second = torch.where(second, competence, 0.0).sum(dim=1) / (num_same - half).clamp(min=1).to(dtype)
    derivative = (mean_second - mean_first).abs()
    distance = query.good_distance / config.interest_distance_normaliser
    inverse = torch.where(distance == 0, config.interest_new_value_at_zero, 1.0 / distance)
    new_value = torch.where(memory.good_count > 0, inverse, config.interest_empty_value)
    value = torch.where(num_same >= config.interest_min_samples, derivative, new_value)
    return torch.where(memory.count > 0, value, config.interest_empty_value)
