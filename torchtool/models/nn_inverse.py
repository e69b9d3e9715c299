"""Nearest-neighbour inverse models, batched over agents (spec §2.3–§2.4, §2.9).

* Model 1 (motor -> S_Hand) and model 2 (S_Hand -> S_Stick), explauto's NonParametric: the stored sample whose
  outcome is nearest to the query gives its input ("motor" part), with Gaussian exploration noise in explore mode.
* Models 3 and 4 (S_Hand or S_Stick -> S_Block), explauto's ContextNonParametric: replay the trajectory of the
  nearest good context for a new context, or the best stored trajectory around a known context.

A model that has no sample, or has not yet seen two different outcomes ("not bootstrapped"), returns a uniformly
random input from its declared box; the caller supplies those uniform vectors from the agent's stream.
"""

from __future__ import annotations

import torch

from torchtool import spaces
from torchtool.config import AgentConfig, KnownContextChoice
from torchtool.interest import ContextQuery
from torchtool.memory import ContextMemory, SampleMemory, filled
from torchtool.models import neighbours


def motor_inverse(
    samples: SampleMemory,
    hand_goal: torch.Tensor,
    explore: torch.Tensor,
    noise: torch.Tensor,
    random_motor: torch.Tensor,
    config: AgentConfig,
    draw: torch.Tensor,
) -> torch.Tensor:
    """Model 1's inverse: the motor command (A, 9) for an S_Hand goal (A, 6) (spec §2.3).

    Args:
        samples: the shared sample memory.
        hand_goal: (A, 6) the goal in S_Hand.
        explore: (A,) bool, explore mode: add ``exploration_noise * noise`` to the nearest sample's command.
        noise: (A, 9) standard-normal draws.
        random_motor: (A, 9) uniform commands in [-1, 1]^9 for a model that cannot infer yet.
        config: the agent configuration (tie rule, noise std).
        draw: (A,) float64 tie-break draw.
    """
    sq_dist = neighbours.squared_distances(filled(samples.hand, samples.count), hand_goal)
    index, _ = neighbours.nearest(sq_dist, samples.count, config.tie_rule, draw)
    motor = neighbours.gather_points(samples.motor, index)
    motor = torch.where(explore[:, None], motor + config.exploration_noise * noise, motor)
    ready = (samples.count > 0) & samples.hand_bootstrapped
    motor = torch.where(ready[:, None], motor, random_motor)
    return motor.clamp(-spaces.MOTOR_BOUND, spaces.MOTOR_BOUND)


def stick_inverse(
    samples: SampleMemory,
    stick_goal: torch.Tensor,
    random_hand: torch.Tensor,
    config: AgentConfig,
    draw: torch.Tensor,
) -> torch.Tensor:
    """Model 2's inverse, always in exploit mode: the S_Hand trajectory (A, 6) for an S_Stick goal (A, 6).

    ``random_hand`` (A, 6), uniform in [-1.5, 1.5]^6, is returned while model 2 cannot infer (spec §2.3, §2.9).
    """
    sq_dist = neighbours.squared_distances(filled(samples.stick, samples.count), stick_goal)
    index, _ = neighbours.nearest(sq_dist, samples.count, config.tie_rule, draw)
    hand = neighbours.gather_points(samples.hand, index)
    ready = (samples.count > 0) & samples.stick_bootstrapped
    hand = torch.where(ready[:, None], hand, random_hand)
    return hand.clamp(-spaces.SENSORY_BOUND, spaces.SENSORY_BOUND)


def contextual_inverse(
    memory: ContextMemory,
    query: ContextQuery,
    trajectories: torch.Tensor,
    random_trajectory: torch.Tensor,
    config: AgentConfig,
    draw_cap: torch.Tensor,
    draw_pick: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Model 3's or 4's inverse for the goal "bring the block at c to the origin" (spec §2.4, steps 1–3).

    Args:
        memory: the model's memory.
        query: the model's :class:`~torchtool.interest.ContextQuery` for the current context.
        trajectories: (A, 6, N) the sample memory's buffer of the model's input space (S_Hand for model 3,
            S_Stick for model 4).
        random_trajectory: (A, 6) uniform in [-1.5, 1.5]^6, returned while the model cannot infer or when the
            context is new and no good context exists.
        config: the agent configuration.
        draw_cap: (A,) float64 tie-break draw for the capped set of known-context neighbours.
        draw_pick: (A,) float64 tie-break draw for the chosen sample.

    Returns:
        ``(trajectory, context_was_new)``: (A, 6) the trajectory to pass down the chain, and (A,) bool the model's
        ``context_was_new`` flag after this call (unchanged where the model cannot infer).
    """
    sq_dist = query.sq_dist
    radius = config.known_context_radius
    if sq_dist.shape[1]:
        nearest_sq = sq_dist.amin(dim=1)
    else:
        nearest_sq = torch.full_like(query.good_distance, float("inf"))
    new = nearest_sq > radius * radius  # no stored context within the radius
    # New context: the trajectory of the sample at the nearest good context, if any (no noise; spec §2.4 step 2).
    good_sample = memory.good_sample.gather(1, query.good_slot.clamp(min=0)[:, None])[:, 0]
    new_trajectory = torch.where(
        (memory.good_count > 0)[:, None], neighbours.gather_points(trajectories, good_sample), random_trajectory
    )
    # Known context: the best-scored stored sample around c (spec §2.4 step 3, §5 row 12).
    if config.known_context_choice is KnownContextChoice.PENALISED_NEAREST:
        cap = config.known_context_cap
        candidates = neighbours.within(sq_dist, radius, strict=False, cap=cap, tie_rule=config.tie_rule, draw=draw_cap)
        score = filled(memory.competence, memory.count) - sq_dist.sqrt() / config.block_normaliser
    else:
        candidates = neighbours.within(sq_dist, radius, strict=False, cap=None, tie_rule=config.tie_rule, draw=draw_cap)
        score = filled(memory.competence, memory.count)
    score = torch.where(candidates, score, float("-inf"))
    best = candidates & (score == score.amax(dim=1, keepdim=True)) if score.shape[1] else candidates
    # Ties on the score go to the nearest; exact ties on distance too follow the tie rule.
    best_sq = torch.where(best, sq_dist, float("inf"))
    best = best & (best_sq == best_sq.amin(dim=1, keepdim=True)) if best_sq.shape[1] else best
    slot = neighbours.pick_one(best, config.tie_rule, draw_pick)
    known_sample = memory.sample.gather(1, slot.clamp(min=0)[:, None])[:, 0]
    known_trajectory = neighbours.gather_points(trajectories, known_sample)
    trajectory = torch.where(new[:, None], new_trajectory, known_trajectory)
    ready = (memory.count > 0) & memory.bootstrapped
    trajectory = torch.where(ready[:, None], trajectory, random_trajectory)
    was_new = torch.where(ready, new, memory.context_was_new)
    return trajectory.clamp(-spaces.SENSORY_BOUND, spaces.SENSORY_BOUND), was_new
